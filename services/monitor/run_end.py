"""The monitor's main loop: the dashboard or stats log lines, and the end of finite runs with
their summary (``--summary-json``, ``--exit-at-end``).

A mixin of Monitor (service.py), which owns ``s``, ``svc``, ``lock``, ``cameras``,
``tracker_counts``, ``end_seen_ns`` and ``summary_written``, and answers ``start`` and
``snapshot``.
"""

from __future__ import annotations

import json
import sys
import time

from services.monitor.stats import CameraStats


class RunEnd:
    """The monitor's main loop and end-of-run summary (a mixin of Monitor)."""

    def run(self) -> int:
        """Serve until stopped, or, with ``--exit-at-end``, until every finite run is summarised."""
        self.start()
        dashboard = self.s.dashboard if self.s.dashboard is not None else sys.stdout.isatty()
        last_print = 0.0
        while not self.svc.stop_event.wait(0.2):
            period = 1.0 if dashboard else self.s.stats_log_s
            if period and time.monotonic() - last_print >= period:
                last_print = time.monotonic()
                self._print(dashboard)
            if self._finite_runs_done():
                self.write_summary()
                if self.s.exit_at_end:
                    return 0
        return 0

    def _finite_runs_done(self) -> bool:
        if self.summary_written:
            return False
        with self.lock:
            finite = [c for c in self.cameras.values() if c.end_of_stream_seq is not None]
            if not finite or len(finite) < len(self.cameras):
                return False
            now = time.time_ns()
            # Over once the last frame's tracks are in and every object's end event too.
            return all(
                self._run_over(c) or now - self.end_seen_ns[c.camera_id] > self.s.end_timeout_s * 1e9 for c in finite
            )

    def _run_over(self, cam: CameraStats) -> bool:
        """The last frame is tracked (we saw its tracks, or the tracker says so: a monitor that
        restarted late) and every object that got a ``new`` event got its ``end``."""
        told = self.tracker_counts.get(cam.camera_id, {}).get("tracked", -1)
        tracked = cam.finished() or told >= cam.end_of_stream_seq + 1
        return tracked and cam.events.get("new", 0) <= cam.events.get("end", 0)

    def write_summary(self) -> dict:
        """Print each camera's end-of-run summary, write it to ``--summary-json`` if set, return it."""
        self.summary_written = True
        snap = self.snapshot()
        summary = {
            "cameras": {
                cid: {
                    k: c[k]
                    for k in (
                        "frames_in",
                        "frames_detected",
                        "frames_tracked",
                        "lost",
                        "unique",
                        "latency_ms",
                        "inference_ms",
                        "events",
                    )
                }
                for cid, c in snap["cameras"].items()
            }
        }
        for cid, c in summary["cameras"].items():
            print(
                f"summary {cid}: frames in {c['frames_in']}, detected {c['frames_detected']},"
                f" tracked {c['frames_tracked']}, lost {c['lost']}, unique {c['unique']},"
                f" e2e p50/p95/p99 ms {c['latency_ms'].get('tracks', {})}",
                flush=True,
            )
        if self.s.summary_json:
            with open(self.s.summary_json, "w") as f:
                json.dump(summary, f, indent=2)
        return summary

    def _print(self, dashboard: bool) -> None:
        from services.monitor.table import stats_table

        text = stats_table(self.snapshot())
        if dashboard:
            sys.stdout.write("\x1b[H\x1b[2J" + text + "\n")
            sys.stdout.flush()
        else:
            self.svc.log.info("stats\n%s", text)
