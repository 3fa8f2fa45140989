"""The monitor's main loop: the dashboard or stats log lines, and the end of finite runs with
their summary (``--summary-json``, ``--exit-at-end``).

A part of the monitor (service.py builds it), handed the maps it reads in its constructor: the
cameras' stats, the tracker's own counts, when each end of stream was seen, the services and
their Statuses, and the stats snapshot.

Objects are counted per fused object: an object seen by several cameras has one ``new`` and
one ``end`` in all (the tracker's fusion rewrites the rest to updates), and they may be on two
cameras (a handover). So a run is over when every camera's last frame is tracked and, over all
cameras together, every ``new`` has its ``end``; the summary's ``objects`` says so.
"""

from __future__ import annotations

import json
import sys
import threading
import time
from collections.abc import Callable, Mapping

from services.monitor.run_summary import StateProblems, build_summary, object_events, summary_lines
from services.monitor.settings import MonitorSettings
from services.monitor.stats import CameraStats, Services
from shared.service import Service


class RunEnd:
    """The monitor's main loop and end-of-run summary."""

    def __init__(
        self,
        s: MonitorSettings,
        svc: Service,
        lock: threading.Lock,
        cameras: Mapping[str, CameraStats],
        tracker_counts: Mapping[str, dict],
        end_seen_ns: Mapping[str, int],
        services: Services,
        snapshot: Callable[[], dict],
    ):
        """``lock`` guards ``cameras`` and ``services``; ``snapshot()`` is the stats document."""
        self.s = s
        self.svc = svc
        self.lock = lock
        self.cameras = cameras
        self.tracker_counts = tracker_counts
        self.end_seen_ns = end_seen_ns
        self.services = services
        self.snapshot = snapshot
        self.summary_written = False
        self.state_problems = StateProblems()

    def run(self, start: Callable[[], None]) -> int:
        """``start()`` the monitor, then serve until stopped, or, with ``--exit-at-end``, until
        every finite run is summarised."""
        start()
        dashboard = self.s.dashboard if self.s.dashboard is not None else sys.stdout.isatty()
        last_print = 0.0
        while not self.svc.stop_event.wait(0.2):
            period = 1.0 if dashboard else self.s.stats_log_s
            if period and time.monotonic() - last_print >= period:
                last_print = time.monotonic()
                self._print(dashboard)
            self._note_state_problems()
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

    def _note_state_problems(self) -> list[str]:
        """What the services' Statuses said went wrong with their state, so far in this run."""
        with self.lock:
            statuses = [st.last_status for st in self.services.by_key.values() if st.last_status is not None]
        return self.state_problems.note(statuses)

    def _tracked(self, cam: CameraStats) -> bool:
        """The last frame is tracked: we saw its tracks, or the tracker says so (a monitor that
        restarted late)."""
        told = self.tracker_counts.get(cam.camera_id, {}).get("tracked", -1)
        return cam.finished() or (cam.end_of_stream_seq is not None and told >= cam.end_of_stream_seq + 1)

    def write_summary(self) -> dict:
        """Print each camera's end-of-run summary, write it to ``--summary-json`` if set, return it."""
        self.summary_written = True
        snap = self.snapshot()
        problems = self._note_state_problems()
        with self.lock:
            objects = object_events(self.cameras.values())
        summary = build_summary(snap, objects, problems)
        for line in summary_lines(summary):
            print(line, flush=True)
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
