"""A ``visionmesh up`` run once its children are planned: the launcher's own Zenoh session, the
supervision loop, the status line, and the shutdown.

One object per run, so that each step is a method of a few lines: start the consumers and wait
for them, start the cameras, then poll until a finite run ends, a child fails for good or a
signal comes; at the end, stop every child within STOP_TIMEOUT_S.
"""

from __future__ import annotations

import json
import signal
import sys
import time
from collections.abc import Callable

import zenoh

from services.up.status_line import StatusDisplay
from services.up.supervisor import Child, Supervisor
from shared import messages as m
from shared.keys import Keys

STOP_TIMEOUT_S = 3.5
"""SIGTERM to SIGKILL for the children: ``up`` itself is gone within 5 s of a signal, also on
a loaded machine (tests/up/test_shutdown.py)."""
FINITE_END_S = 3.0
"""Without a monitor, a finite run ends this long after its last camera."""
SUMMARY_WAIT_S = 120.0
"""With a monitor, a finite run waits this long for its summary after the last camera."""
READY_TIMEOUT_S = 60.0


class StopFlag:
    """Set by SIGINT/SIGTERM; a second signal hurries the shutdown (SIGKILL at once). The
    handler only counts: taking a lock in a signal handler (``threading.Event.set``)
    deadlocks when a second signal lands inside the first."""

    def __init__(self):
        self.signum = 0
        self.signals = 0
        signal.signal(signal.SIGTERM, self._on_signal)
        signal.signal(signal.SIGINT, self._on_signal)

    def _on_signal(self, signum, _frame) -> None:
        self.signum = self.signum or signum
        self.signals += 1

    def is_set(self) -> bool:
        return bool(self.signum)

    def hurried(self) -> bool:
        return self.signals > 1

    def wait(self, timeout_s: float) -> bool:
        """Sleep (a signal cuts it short); True once stopping."""
        if not self.signum:
            time.sleep(timeout_s)
        return bool(self.signum)


class Run:
    """The supervision of ``children`` from the launcher's session ``session``."""

    def __init__(
        self,
        session: zenoh.Session,
        keys: Keys,
        sup: Supervisor,
        stop: StopFlag,
        display: StatusDisplay | None,
        verdict: Callable[[list[str]], int],
    ):
        self.session = session
        self.keys = keys
        self.sup = sup
        self.stop = stop
        self.display = display
        self.verdict = verdict
        """``verdict(camera_ids) -> int``: a finite run's exit code from its summary."""
        self.camera_ids = [n for n, c in sup.children.items() if c.argv[3] == "camera"]
        self.waiting: dict[str, str] = {}
        self.starting: dict[str, str] = {}
        self.camera_done_at: float | None = None
        self.cameras_done: set[str] = set()
        self._status_sub = session.declare_subscriber(keys.status("*", "*"), self._on_status)
        self._stats = session.declare_querier(keys.monitor_stats(), timeout=0.5)  # asked every second
        self._last_line = 0.0

    def _on_status(self, sample: zenoh.Sample) -> None:
        try:
            st = m.decode(sample.payload.to_bytes(), m.Status, str(sample.encoding))
        except m.DecodeError:
            return
        self.sup.heartbeat(st.instance, st.counters.get("work_done"), st.gauges.get("work_waiting", 0.0), st.state)
        self.starting[st.instance] = st.info.get("starting", "") if st.state == "starting" else ""
        if st.service == "camera":
            self.waiting[st.instance] = st.info.get("waiting", "")

    def run(self) -> int:
        """The whole run: 0 for a good end (or a signal), 1 for a failure, 2 for a usage error."""
        try:
            code = self._start()
            while code is None and not self.stop.wait(0.1):
                code = self.step()
            return code or 0
        finally:
            self._status_sub.undeclare()
            detectors = [n for n in self.sup.children if n.startswith("detector-")]
            self.sup.stop_all(
                STOP_TIMEOUT_S, stages=[[*self.camera_ids, *detectors], ["tracker"]], hurry=self.stop.hurried
            )
            if self.display is not None:
                self.display.close()

    def _start(self) -> int | None:
        """Consumers first, camera last: the monitor counts every frame from the first one."""
        consumers = [name for name in self.sup.children if name not in self.camera_ids]
        self.sup.start(consumers)
        if self._wait_ready(consumers):
            return 2  # a bad flag or model: the child said why in one line; stop here, as it would
        if not self.stop.is_set():
            self.sup.start(self.camera_ids)
        return None

    def _wait_ready(self, instances: list[str]) -> list[str]:
        """Wait for the liveliness tokens of ``instances``; returns those that exited with code 2."""
        deadline = time.monotonic() + READY_TIMEOUT_S
        pending = set(instances)
        while pending and not self.stop.is_set() and time.monotonic() < deadline:
            failed = [n for n in instances if (p := self.sup.children[n].proc) is not None and p.poll() == 2]
            if failed:
                return failed
            for reply in self.session.liveliness().get(self.keys.liveliness("*", "*"), timeout=0.5):
                if reply.ok:
                    pending.discard(self.keys.parse_service(str(reply.ok.key_expr))[1])
            if pending:
                self.stop.wait(0.1)
        if pending and not self.stop.is_set():
            print(
                f"visionmesh up: not ready after {READY_TIMEOUT_S:.0f} s: {', '.join(sorted(pending))}", file=sys.stderr
            )
        return []

    def step(self) -> int | None:
        """One round of supervision: the run's exit code once it is over, else None."""
        finished = self.sup.poll()
        code = self._failed(finished)
        if code is None:
            code = self._finite_end(finished)
        if code is None:
            self._show_status()
        return code

    def _failed(self, finished: list[Child]) -> int | None:
        if any(c.exit_code == 2 for c in finished):
            return 2  # the child said why, in one line
        failed = [c for c in finished if c.gave_up or c.exit_code == 3]
        if failed:
            print(f"visionmesh up: {', '.join(c.name for c in failed)} failed for good; stopping", file=sys.stderr)
            return 1
        return None

    def _finite_end(self, finished: list[Child]) -> int | None:
        """A finite run ends with the monitor's summary, or soon after its last camera."""
        self.cameras_done |= {c.name for c in finished if c.name in self.camera_ids}
        if self.camera_done_at is None and self.camera_ids and self.cameras_done >= set(self.camera_ids):
            self.camera_done_at = time.monotonic()
        if self.camera_done_at is None:
            return None
        since = time.monotonic() - self.camera_done_at
        monitor = self.sup.children.get("monitor")
        if monitor is None:
            return 0 if since > FINITE_END_S else None
        if monitor.proc is None and monitor.exit_code is not None:
            return monitor.exit_code or self.verdict(self.camera_ids)
        if since > SUMMARY_WAIT_S:
            print(f"visionmesh up: the monitor gave no summary within {SUMMARY_WAIT_S:.0f} s", file=sys.stderr)
            return 1
        return None

    def _show_status(self) -> None:
        if self.display is None or time.monotonic() - self._last_line < 1.0:
            return
        self._last_line = time.monotonic()
        self.display.show(self._query_monitor(), self.waiting, self.starting)

    def _query_monitor(self) -> dict:
        try:
            for reply in self._stats.get():
                if reply.ok:
                    return json.loads(reply.ok.payload.to_string())
        except (zenoh.ZError, ValueError):
            pass
        return {}
