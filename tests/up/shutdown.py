"""One ``visionmesh up`` stopped by signals, measured: how long until up and every process it
started are gone. Shared by tests/up/test_shutdown.py (a few runs) and
tests/up/stress_shutdown.py (the 200 runs of issue #26)."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

from shared.procs import ManagedProcess, visionmesh, wait_for

STARTED = re.compile(r"started (\S+) \(pid (\d+)\)")
MOMENTS = ("checks", "consumers", "running")
"""When the signals come: during pre-flight, while the consumers start, once every child runs."""


@contextmanager
def busy_cores(n: int = 2):
    """``n`` processes that spin until stopped (by their PIDs): the cores saturated by another."""
    procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]
    try:
        yield procs
    finally:
        for proc in procs:
            proc.kill()
            proc.wait(10)


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def child_pids(log: str) -> dict[str, int]:
    return {name: int(pid) for name, pid in STARTED.findall(log)}


def stop_once(
    log_dir: Path,
    up_args: list[str],
    moment: str,
    signum: int = signal.SIGTERM,
    gap_s: float | None = 0.05,
) -> tuple[float, list[str]]:
    """Start up, wait for ``moment``, send ``signum`` (twice, ``gap_s`` apart, unless None);
    returns the seconds from the first signal until up and every child's process group are
    gone (or 30 s), and the names of what was still running then."""
    up = ManagedProcess(f"up-{moment}-{signal.Signals(signum).name}", visionmesh("up", *up_args), log_dir)
    try:
        _wait_moment(up, moment)
        first = time.monotonic()
        up.popen.send_signal(signum)
        if gap_s is not None:
            time.sleep(gap_s)
            up.popen.send_signal(signum)
        started = child_pids(up.log())

        def all_gone() -> bool:
            return not up.alive() and not any(_group_alive(pid) for pid in started.values())

        wait_for(all_gone, 30, step=0.02)
        elapsed = time.monotonic() - first
        left = [name for name, pid in started.items() if _group_alive(pid)] + (["up"] if up.alive() else [])
        return elapsed, left
    finally:
        up.stop(5)
        for pid in child_pids(up.log()).values():  # whatever outlived up: by PID, ours only
            if _group_alive(pid):
                os.killpg(pid, signal.SIGKILL)


def _wait_moment(up: ManagedProcess, moment: str) -> None:
    if moment == "checks":
        time.sleep(0.5)  # pre-flight takes seconds: the signal lands in it
        return
    needle = "started monitor" if moment == "consumers" else "started cam0"
    wait_for(lambda: needle in up.log(), 240, step=0.05, what=f"up to reach '{needle}'", procs=[up])
