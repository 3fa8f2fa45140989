"""The monitor's main loop: the dashboard or stats log lines, and the end of finite runs with
their summary (``--summary-json``, ``--exit-at-end``).

A mixin of Monitor (service.py), which owns ``s``, ``svc``, ``lock``, ``cameras``,
``tracker_counts``, ``end_seen_ns`` and ``summary_written``, and answers ``start`` and
``snapshot``.

Objects are counted per fused object: an object seen by several cameras has one ``new`` and
one ``end`` in all (the tracker's fusion rewrites the rest to updates), and they may be on two
cameras (a handover). So a run is over when every camera's last frame is tracked and, over all
cameras together, every ``new`` has its ``end``; the summary's ``objects`` says so.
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
            timed_out = [now - self.end_seen_ns[c.camera_id] > self.s.end_timeout_s * 1e9 for c in finite]
            if all(timed_out):
                return True
            ended = object_events(self.cameras.values())
            return ended["without_end"] <= 0 and all(self._tracked(c) or t for c, t in zip(finite, timed_out))

    def _tracked(self, cam: CameraStats) -> bool:
        """The last frame is tracked: we saw its tracks, or the tracker says so (a monitor that
        restarted late)."""
        told = self.tracker_counts.get(cam.camera_id, {}).get("tracked", -1)
        return cam.finished() or told >= cam.end_of_stream_seq + 1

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
        with self.lock:
            summary["objects"] = object_events(self.cameras.values())
        summary["unique"] = unique_total(summary["cameras"].values())
        for cid, c in summary["cameras"].items():
            print(
                f"summary {cid}: frames in {c['frames_in']}, detected {c['frames_detected']},"
                f" tracked {c['frames_tracked']}, lost {c['lost']}, unique {c['unique']},"
                f" e2e p50/p95/p99 ms {c['latency_ms'].get('tracks', {})}",
                flush=True,
            )
        objects = summary["objects"]
        print(
            f"summary: unique {summary['unique']} across cameras, objects new {objects['new']},"
            f" end {objects['end']}, without an end {objects['without_end']}",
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


def object_events(cameras) -> dict[str, int]:
    """``new`` and ``end`` events of every camera together, and how many objects have no end
    yet: each object (fused across cameras or not) has one of each, wherever they fell."""
    new = sum(c.events.get("new", 0) for c in cameras)
    end = sum(c.events.get("end", 0) for c in cameras)
    return {"new": new, "end": end, "without_end": new - end}


def unique_total(cameras) -> dict[str, int]:
    """Unique objects per label over every camera: the tracker counts a fused object for the
    camera that saw it first only, so the sum counts it once."""
    total: dict[str, int] = {}
    for c in cameras:
        for label, n in c.get("unique", {}).items():
            total[label] = total.get(label, 0) + n
    return dict(sorted(total.items()))
