"""Child-process supervision for ``visionmesh up``: watchdogs on the work, restarts with backoff.

Frigate-style, with liveness measured on the work itself:
- a child that has not sent its first heartbeat within ``startup_grace_s`` (a model that takes
  long to load, an engine build) is killed; before that it is left alone;
- a child whose heartbeats stop for ``stuck_after_s`` is killed;
- a child whose heartbeats go on but whose work does not advance for ``stuck_after_s`` while
  work waits (its Status counter ``work_done`` and gauge ``work_waiting``) is killed too: a
  stuck worker behind a live heartbeat thread;
- a killed or crashed child restarts with backoff; the supervisor says so and gives up on it
  after ``max_restarts`` restarts within ``restart_window_s`` (a fast loop), or after
  ``max_failed_starts`` failed starts in a row, however far apart (a slow loop: a tracker that
  takes 25 s to fail each time). A start has not failed once the child has been up (a
  heartbeat that no longer says ``starting``) for ``stable_after_s``.

Children die with the supervisor, however it dies: each is in its own process group (the
supervisor decides the shutdown order, not the terminal) and, on Linux, has the kernel send it
SIGKILL when the supervisor goes (PR_SET_PDEATHSIG).
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

from shared.procs import spawn
from shared.settings import HANDED_ENV

log = logging.getLogger("visionmesh.up")

FINAL_EXIT_CODES = {2: "a usage error", 3: "it gave up"}
"""Exit codes that would come back the same after a restart: not restarted."""


@dataclass
class Child:
    name: str
    argv: list[str]
    """``python -m services <service> FLAGS...``: its settings as flags, which pre-flight turns
    into ``settings``."""
    restart: bool = True
    """False for children whose clean exit ends the run (a finite camera)."""
    env: dict[str, str] = field(default_factory=dict)
    settings: str = ""
    """Its settings, checked and encoded by pre-flight (shared.settings.hand_over): given, the
    child starts as ``python -m services <service>`` and decodes them instead of the flags."""
    proc: subprocess.Popen | None = None
    restarts: int = 0
    started_at: float = 0.0
    next_start: float = 0.0
    backoff_s: float = 0.5
    exit_code: int | None = None
    last_heartbeat: float | None = None
    work_done: int = -1
    last_progress: float = 0.0
    restart_times: deque = field(default_factory=lambda: deque(maxlen=32))
    up_since: float | None = None
    """When its first heartbeat past ``starting`` came, this start."""
    failed_starts: int = 0
    """Starts in a row that ended before the child had been up for ``stable_after_s``."""
    gave_up: bool = False

    @property
    def command(self) -> list[str]:
        """What is started. Its flags stay on the command line, for ``ps`` and for whoever reads
        a child's instance or endpoints there (bench/common.py, bench/pipeline.py, the fault
        tests), but a child given ``settings`` takes those and parses no flag into them."""
        return self.argv

    @property
    def environment(self) -> dict[str, str]:
        return {**self.env, HANDED_ENV: self.settings} if self.settings else self.env

    @property
    def pid(self) -> int | None:
        return self.proc.pid if self.proc else None


class Supervisor:
    def __init__(
        self,
        children: list[Child],
        max_backoff_s: float = 10.0,
        stuck_after_s: float = 10.0,
        startup_grace_s: float = 120.0,
        max_restarts: int = 5,
        restart_window_s: float = 60.0,
        max_failed_starts: int = 5,
        stable_after_s: float = 30.0,
        output: Callable[[str], None] | None = None,
    ):
        """``output``: given, each child's stdout and stderr come through it, line by line (the
        terminal's status block writes them above itself); else they are the supervisor's own."""
        self.children = {c.name: c for c in children}
        self.max_backoff_s = max_backoff_s
        self.stuck_after_s = stuck_after_s
        self.startup_grace_s = startup_grace_s
        self.max_restarts = max_restarts
        self.restart_window_s = restart_window_s
        self.max_failed_starts = max_failed_starts
        self.stable_after_s = stable_after_s
        self.output = output
        self.stopping = False

    def start(self, names: list[str]) -> None:
        for name in names:
            self._start(self.children[name])

    def _start(self, child: Child) -> None:
        env = {k: v for k, v in os.environ.items() if k != HANDED_ENV}
        if self.output is None:
            child.proc = spawn(child.command, {**env, **child.environment})
        else:
            child.proc = spawn(
                child.command, {**env, **child.environment}, stdout=subprocess.PIPE, stderr=subprocess.STDOUT
            )
            threading.Thread(
                target=_relay, args=(child.proc, self.output), name=f"{child.name}-output", daemon=True
            ).start()
        child.started_at = child.last_progress = time.monotonic()
        child.last_heartbeat = child.up_since = None
        child.work_done = -1
        child.exit_code = None
        log.info("started %s (pid %d)", child.name, child.proc.pid)

    def heartbeat(
        self, name: str, work_done: int | None = None, work_waiting: float = 0.0, state: str = "ready"
    ) -> None:
        """A child's Status arrived; ``work_done`` rises as it works, ``work_waiting`` is its
        backlog, ``state`` its Status state."""
        child = self.children.get(name)
        if child is None or child.proc is None:
            return
        now = time.monotonic()
        child.last_heartbeat = now
        if child.up_since is None and state not in ("starting", "error"):
            child.up_since = now
        if work_done is None or work_done != child.work_done or work_waiting <= 0:
            child.last_progress = now
        if work_done is not None:
            child.work_done = work_done

    def _check_alive(self, child: Child, now: float) -> None:
        """Kill a running child that is stuck; poll() then restarts it like a crashed one."""
        assert child.proc is not None
        if child.last_heartbeat is None:
            if now - child.started_at > self.startup_grace_s:
                log.warning("%s not up after %.0f s (start-up grace): killing it", child.name, self.startup_grace_s)
                child.proc.kill()
        elif now - child.last_heartbeat > self.stuck_after_s:
            log.warning("%s sent no heartbeat for %.0f s: killing it", child.name, self.stuck_after_s)
            child.proc.kill()
        elif now - child.last_progress > self.stuck_after_s:
            log.warning("%s made no progress for %.0f s with work waiting: killing it", child.name, self.stuck_after_s)
            child.proc.kill()

    def poll(self) -> list[Child]:
        """Restart what crashed or hangs; returns the children that are done for good."""
        finished = []
        now = time.monotonic()
        for child in self.children.values():
            if child.proc is None:
                if not self.stopping and child.next_start and now >= child.next_start:
                    child.restarts += 1
                    child.restart_times.append(now)
                    self._start(child)
                continue
            code = child.proc.poll()
            if code is None:
                self._check_alive(child, now)
                continue
            child.exit_code = code
            child.proc = None
            if not self.stopping and self._exited(child, code, now):
                child.next_start = 0.0
                finished.append(child)
        return finished

    def _exited(self, child: Child, code: int, now: float) -> bool:
        """Decide on a child that exited with ``code``: True when it is done for good, else its
        restart is scheduled."""
        if code == 0 and not child.restart:
            log.info("%s finished", child.name)
            return True
        if code in FINAL_EXIT_CODES:  # it would fail the same way again
            log.error("%s exited with %s; not restarting it", child.name, FINAL_EXIT_CODES[code])
            return True
        was_up = child.up_since is not None and now - child.up_since >= self.stable_after_s
        child.failed_starts = 0 if was_up else child.failed_starts + 1
        recent = [t for t in child.restart_times if now - t <= self.restart_window_s]
        if len(recent) >= self.max_restarts:
            log.error(
                "%s failed %d times in %.0f s: giving up on it", child.name, len(recent) + 1, self.restart_window_s
            )
            child.gave_up = True
            return True
        if child.failed_starts >= self.max_failed_starts:
            log.error("%s failed %d starts in a row: giving up on it", child.name, child.failed_starts)
            child.gave_up = True
            return True
        # A child that ran a while earns a fresh backoff; a crash loop waits longer each time.
        if was_up or now - child.started_at > 30:
            child.backoff_s = 0.5
        child.next_start = now + child.backoff_s
        log.warning("%s exited with %s; restarting in %.1f s", child.name, code, child.backoff_s)
        child.backoff_s = min(child.backoff_s * 2, self.max_backoff_s)
        return False

    def running(self) -> list[Child]:
        return [c for c in self.children.values() if c.proc is not None]

    def stop_all(
        self,
        timeout_s: float = 4.0,
        stages: list[list[str]] | None = None,
        hurry: Callable[[], bool] = lambda: False,
    ) -> None:
        """SIGTERM the children stage by stage (the rest last), SIGKILL what outlives the timeout,
        or everything at once as soon as ``hurry()`` (a second Ctrl-C).

        Stages let producers stop before consumers, so the tracker's final events still reach a
        running monitor. A child still stopping when its stage's share of the time is over goes
        on stopping while the next stage does.
        """
        self.stopping = True
        stages = [list(stage) for stage in (stages or [])]
        staged = {name for stage in stages for name in stage}
        stages.append([n for n in self.children if n not in staged])
        deadline = time.monotonic() + timeout_s
        for i, stage in enumerate(stages):
            # Each stage may use its share of what is left, the last one all of it.
            stage_deadline = deadline - (deadline - time.monotonic()) * (len(stages) - 1 - i) / len(stages)
            for child in (self.children[n] for n in stage if n in self.children):
                if child.proc is not None and child.proc.poll() is None:
                    child.proc.send_signal(signal.SIGTERM)
            if not self._wait_exited(stage, stage_deadline, hurry):
                break  # hurried
        self._kill_the_rest()

    def _wait_exited(self, names: list[str], until: float, hurry: Callable[[], bool]) -> bool:
        """Wait until the children ``names`` have exited or ``until``; False when hurried."""
        while time.monotonic() < until:
            if hurry():
                return False
            if all(c.proc is None or c.proc.poll() is not None for c in (self.children[n] for n in names)):
                return True
            time.sleep(0.02)
        return True

    def _kill_the_rest(self) -> None:
        """SIGKILL every child (and its process group) still running; collect every exit code."""
        for child in self.children.values():
            if child.proc is None:
                continue
            if child.proc.poll() is None:
                log.warning("%s did not stop in time: killing it", child.name)
                kill_group(child.proc)
            try:
                child.proc.wait(5.0)
            except subprocess.TimeoutExpired:  # in the kernel (D state): it dies when it leaves
                log.error("%s (pid %d) did not die on SIGKILL", child.name, child.proc.pid)
            child.exit_code = child.proc.returncode
            child.proc = None


def _relay(proc: subprocess.Popen, output: Callable[[str], None]) -> None:
    """Each line ``proc`` writes, to ``output``, until it closes its end."""
    assert proc.stdout is not None
    with proc.stdout:
        for raw in proc.stdout:
            output(raw.decode(errors="replace").rstrip("\n"))


def kill_group(proc: subprocess.Popen) -> None:
    """SIGKILL ``proc`` and what it started: its process group (``spawn`` makes it the leader)."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        proc.kill()
