"""Child-process supervision for ``visionmesh up``: restart with backoff, stop within 5 s.

Frigate-style watchdog: a child that is alive but has stopped sending heartbeats for
``stuck_after_s`` is killed and restarted like a crashed one.
"""
from __future__ import annotations

import logging
import os
import signal
import subprocess
import time
from dataclasses import dataclass, field

log = logging.getLogger("visionmesh.up")


@dataclass
class Child:
    name: str
    argv: list[str]
    restart: bool = True
    """False for children whose clean exit ends the run (a finite camera)."""
    env: dict[str, str] = field(default_factory=dict)
    proc: subprocess.Popen | None = None
    restarts: int = 0
    started_at: float = 0.0
    next_start: float = 0.0
    backoff_s: float = 0.5
    exit_code: int | None = None
    last_heartbeat: float = 0.0

    @property
    def pid(self) -> int | None:
        return self.proc.pid if self.proc else None


class Supervisor:
    def __init__(self, children: list[Child], max_backoff_s: float = 10.0, stuck_after_s: float = 10.0):
        self.children = {c.name: c for c in children}
        self.max_backoff_s = max_backoff_s
        self.stuck_after_s = stuck_after_s
        self.stopping = False

    def start(self, names: list[str]) -> None:
        for name in names:
            self._start(self.children[name])

    def _start(self, child: Child) -> None:
        env = {**os.environ, **child.env}
        # Own process group: the supervisor decides the shutdown order, not the terminal.
        child.proc = subprocess.Popen(child.argv, env=env, start_new_session=True)
        child.started_at = time.monotonic()
        child.last_heartbeat = child.started_at
        child.exit_code = None
        log.info("started %s (pid %d)", child.name, child.proc.pid)

    def heartbeat(self, name: str) -> None:
        child = self.children.get(name)
        if child is not None:
            child.last_heartbeat = time.monotonic()

    def poll(self) -> list[Child]:
        """Restart what crashed or hangs; returns the children that exited cleanly for good."""
        finished = []
        now = time.monotonic()
        for child in self.children.values():
            if child.proc is None:
                if not self.stopping and child.next_start and now >= child.next_start:
                    child.restarts += 1
                    self._start(child)
                continue
            code = child.proc.poll()
            if code is None:
                if now - child.last_heartbeat > self.stuck_after_s:
                    log.warning("%s sent no heartbeat for %.0f s: killing it", child.name, self.stuck_after_s)
                    child.proc.kill()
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
            if code == 2:  # a usage error: it would fail the same way again
                log.error("%s exited with a usage error; not restarting it", child.name)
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
