"""Processes of our own, for the launcher, the tests and the benchmarks: free loopback ports,
``python -m services`` command lines, and a child with its output in a log file that is
stopped by its own PID (SIGTERM, then SIGKILL), never by name."""

from __future__ import annotations

import ctypes
import os
import random
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path


def _ephemeral_ports() -> tuple[int, int]:
    try:
        low, high = Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()
        return int(low), int(high)
    except (OSError, ValueError):
        return 32768, 60999  # Linux's default


def free_port() -> int:
    """A TCP port free on 127.0.0.1 right now, outside the kernel's ephemeral range.

    A port handed out here is bound only later, by the process it is for (``up`` starts the
    camera seconds after it chose the camera's port). Every Zenoh session binds a listener on
    port 0 too, and the kernel picks those from the ephemeral range: a port from that range could
    be taken in between. One from outside it can only collide with another explicit choice.
    """
    low, high = _ephemeral_ports()
    ranges = [(r0, r1) for r0, r1 in ((20000, low - 1), (high + 1, 65535)) if r1 > r0]
    for _ in range(100 if ranges else 0):
        port = random.randint(*random.choice(ranges))
        if port_is_free(port):
            return port
    with socket.socket() as s:  # everything outside taken: any free one
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def port_is_free(port: int, host: str = "127.0.0.1") -> bool:
    """True when a TCP socket can bind ``host:port`` right now: nothing listens there or holds it.
    ``host`` may be bracketed (``[::1]``) as in an endpoint; ``""`` is every interface."""
    host = host.strip("[]")
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
        try:
            s.bind((host, port))
        except (OSError, OverflowError):  # taken, not an address here, or a port past 65535
            return False
        return True


def endpoint_is_free(endpoint: str) -> bool:
    """``port_is_free`` for ``tcp/HOST:PORT`` (or ``HOST:PORT``); False where it names no port."""
    host, _, port = endpoint.split("#", 1)[0].split("?", 1)[0].rpartition("/")[2].rpartition(":")
    return port.isdigit() and port_is_free(int(port), host)


def usable_cpus() -> int:
    """The cores this process may run on (a container's CPU set, not the host's count)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # not on Linux
        return os.cpu_count() or 1


_PR_SET_PDEATHSIG = 1


def _die_with(parent: int):
    def die_with_parent() -> None:  # runs in the child between fork and exec
        try:
            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
        except (OSError, AttributeError):
            return
        if os.getppid() != parent:  # the parent died between fork and prctl: no signal will come
            os._exit(1)

    return die_with_parent


def spawn(argv: list[str], env: dict | None = None, **popen_args) -> subprocess.Popen:
    """Start ``argv`` in a process session of its own (its signals are ours to send, not the
    terminal's) that, on Linux, the kernel kills when this process dies, however it dies.

    The kernel ties that to the thread that forks, so only children started by the main thread
    get it: one started by a worker thread would die with the thread."""
    die = sys.platform == "linux" and threading.current_thread() is threading.main_thread()
    return subprocess.Popen(
        argv, env=env, start_new_session=True, preexec_fn=_die_with(os.getpid()) if die else None, **popen_args
    )


def wait_for(predicate, timeout: float, step: float = 0.05, *, what: str = "", procs: tuple | list = ()):
    """Call ``predicate`` every ``step`` s until it returns something true, and return that.

    Once ``timeout`` passes: None, or with ``what`` (what is awaited, "the router") a RuntimeError.
    ``procs`` (ManagedProcess) are the children the wait depends on: RuntimeError as soon as one
    of them exits. Either error ends with the tails of their logs."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        for proc in procs:
            if not proc.alive():
                raise RuntimeError(
                    f"{proc.name} exited with {proc.popen.returncode} while waiting for {what or 'a condition'}:\n"
                    + proc.log_tail()
                )
        if time.monotonic() >= deadline:
            if what:
                tails = "".join(f"\n--- {p.name}\n{p.log_tail()}" for p in procs)
                raise RuntimeError(f"timed out after {timeout:g} s waiting for {what}{tails}")
            return None
        time.sleep(step)


def retry_port_clash(fn, tries: int = 3):
    """``fn()``, run again when a child lost its free port to another process between the choice
    and the bind (a RuntimeError that says "address already in use", as wait_for's do with the
    child's log)."""
    for attempt in range(tries):
        try:
            return fn()
        except RuntimeError as exc:
            if "address already in use" not in str(exc).lower() or attempt == tries - 1:
                raise
            print("   a port was taken between choosing and binding it; again", file=sys.stderr)


def visionmesh(*args: str) -> list[str]:
    """The argv that runs ``visionmesh ARGS`` with this interpreter."""
    return [sys.executable, "-m", "services", *args]


class ManagedProcess:
    """One child in its own process session, its output in ``<log_dir>/<name>.log``."""

    def __init__(self, name: str, argv: list[str], log_dir: Path, env: dict | None = None, cwd: Path | None = None):
        self.name = name
        self.argv = argv
        log_dir = Path(log_dir)
        self.log_path = log_dir / f"{name}.log"
        n = 1
        while self.log_path.exists():  # a restarted child keeps the earlier log
            n += 1
            self.log_path = log_dir / f"{name}-{n}.log"
        self._log = open(self.log_path, "ab")
        full_env = {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}
        self.popen = spawn(
            argv, full_env, stdout=self._log, stderr=subprocess.STDOUT, cwd=cwd or Path(__file__).resolve().parents[1]
        )

    @property
    def pid(self) -> int:
        return self.popen.pid

    def alive(self) -> bool:
        return self.popen.poll() is None

    def log(self) -> str:
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors="replace")

    def log_tail(self, chars: int = 2000) -> str:
        return self.log()[-chars:]

    def kill9(self) -> None:
        if self.alive():
            os.kill(self.pid, signal.SIGKILL)
            self.popen.wait(5)

    def wait(self, timeout: float) -> int:
        return self.popen.wait(timeout)

    def stop(self, timeout: float = 5.0) -> int | None:
        if self.alive():
            self.popen.send_signal(signal.SIGTERM)
            try:
                self.popen.wait(timeout)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait(5)
        self._log.close()
        return self.popen.returncode


def stop_all(procs: list[ManagedProcess], timeout: float = 5.0) -> None:
    """Stop each of ``procs`` by its PID, the last started first; one that fails to stop does
    not keep the others running (its error is raised after)."""
    failed = None
    for proc in reversed(procs):
        try:
            proc.stop(timeout)
        except Exception as exc:  # noqa: BLE001  the rest must still be stopped
            failed = failed or exc
    if failed is not None:
        raise failed
