"""Child-process supervision for ``visionmesh up``: watchdogs on the work, restarts with backoff.

Frigate-style, with liveness measured on the work itself:
- a child that has not sent its first heartbeat within ``startup_grace_s`` (a model that takes
  long to load, an engine build) is killed; before that it is left alone;
- a child whose heartbeats stop for ``stuck_after_s`` is killed;
- a child whose heartbeats go on but whose work does not advance for ``stuck_after_s`` while
  work waits (its Status counter ``work_done`` and gauge ``work_waiting``) is killed too: a
  stuck worker behind a live heartbeat thread;
- a killed or crashed child restarts with backoff, and after ``max_restarts`` restarts within
  ``restart_window_s`` the supervisor says so and gives up on it.

Children die with the supervisor, however it dies: each is in its own process group (the
supervisor decides the shutdown order, not the terminal) and, on Linux, has the kernel send it
SIGKILL when the supervisor goes (PR_SET_PDEATHSIG).
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import time
from collections import deque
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
    """``python -m services <service> FLAGS...``: its settings as flags (see ``settings``)."""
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
    gave_up: bool = False

    @property
    def command(self) -> list[str]:
        """What is started: the flags are left out once they are in ``settings``."""
        return self.argv[:4] if self.settings else self.argv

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
    ):
        self.children = {c.name: c for c in children}
        self.max_backoff_s = max_backoff_s
        self.stuck_after_s = stuck_after_s
        self.startup_grace_s = startup_grace_s
        self.max_restarts = max_restarts
        self.restart_window_s = restart_window_s
        self.stopping = False

    def start(self, names: list[str]) -> None:
        for name in names:
            self._start(self.children[name])

    def _start(self, child: Child) -> None:
        env = {k: v for k, v in os.environ.items() if k != HANDED_ENV}
        child.proc = spawn(child.command, {**env, **child.environment})
        child.started_at = child.last_progress = time.monotonic()
        child.last_heartbeat = None
        child.work_done = -1
        child.exit_code = None
        log.info("started %s (pid %d)", child.name, child.proc.pid)

    def heartbeat(self, name: str, work_done: int | None = None, work_waiting: float = 0.0) -> None:
        """A child's Status arrived; ``work_done`` rises as it works, ``work_waiting`` is its backlog."""
        child = self.children.get(name)
        if child is None or child.proc is None:
            return
        now = time.monotonic()
        child.last_heartbeat = now
        if work_done is None or work_done != child.work_done or work_waiting <= 0:
            child.last_progress = now
        if work_done is not None:
            child.work_done = work_done

    def _check_alive(self, child: Child, now: float) -> None:
        """Kill a running child that is stuck; poll() then restarts it like a crashed one."""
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
            if self.stopping:
                continue
            if code == 0 and not child.restart:
                log.info("%s finished", child.name)
                child.next_start = 0.0
                finished.append(child)
                continue
            if code in FINAL_EXIT_CODES:  # it would fail the same way again
                log.error("%s exited with %s; not restarting it", child.name, FINAL_EXIT_CODES[code])
                child.next_start = 0.0
                finished.append(child)
                continue
            recent = [t for t in child.restart_times if now - t <= self.restart_window_s]
            if len(recent) >= self.max_restarts:
                log.error(
                    "%s failed %d times in %.0f s: giving up on it", child.name, len(recent) + 1, self.restart_window_s
                )
                child.gave_up = True
                child.next_start = 0.0
                finished.append(child)
                continue
            # A child that ran a while earns a fresh backoff; a crash loop waits longer each time.
            if now - child.started_at > 30:
                child.backoff_s = 0.5
            child.next_start = now + child.backoff_s
            log.warning("%s exited with %s; restarting in %.1f s", child.name, code, child.backoff_s)
            child.backoff_s = min(child.backoff_s * 2, self.max_backoff_s)
        return finished

    def running(self) -> list[Child]:
        return [c for c in self.children.values() if c.proc is not None]

    def stop_all(self, timeout_s: float = 4.0, stages: list[list[str]] | None = None) -> None:
        """SIGTERM the children stage by stage (the rest last), SIGKILL what outlives the timeout.

        Stages let producers stop before consumers, so the tracker's final events still reach a
        running monitor.
        """
        self.stopping = True
        stages = [list(stage) for stage in (stages or [])]
        staged = {name for stage in stages for name in stage}
        stages.append([n for n in self.children if n not in staged])
        deadline = time.monotonic() + timeout_s
        for i, stage in enumerate(stages):
            # Each stage may use its share of what is left, the last one all of it.
            stage_deadline = deadline - (deadline - time.monotonic()) * (len(stages) - 1 - i) / len(stages)
            children = [self.children[n] for n in stage if n in self.children]
            for child in children:
                if child.proc is not None and child.proc.poll() is None:
                    child.proc.send_signal(signal.SIGTERM)
            for child in children:
                if child.proc is None:
                    continue
                try:
                    child.proc.wait(max(0.0, stage_deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    if i < len(stages) - 1:
                        continue  # it may still finish while the next stage stops
                    log.warning("%s did not stop in time: killing it", child.name)
                    child.proc.kill()
                    child.proc.wait()
        for child in self.children.values():
            if child.proc is not None:
                if child.proc.poll() is None:
                    log.warning("%s did not stop in time: killing it", child.name)
                    child.proc.kill()
                child.proc.wait()
                child.exit_code = child.proc.returncode
                child.proc = None
