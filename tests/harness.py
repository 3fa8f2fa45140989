"""Real processes on free loopback ports, stopped by PID: the multi-process test harness."""

from __future__ import annotations

from pathlib import Path

import zenoh

from shared import messages as m
from shared.procs import ManagedProcess, free_port, stop_all, visionmesh, wait_for  # noqa: F401  (the tests' toolkit)
from shared.zsession import closed_config

REPO = Path(__file__).resolve().parents[1]


def client_config(endpoint: str, mode: str = "peer") -> zenoh.Config:
    """The config a service would build from ``-m MODE -e ENDPOINT`` (shared/zsession.py)."""
    return closed_config(connect=[endpoint], mode=mode)


Proc = ManagedProcess


class Mesh:
    """A private router on a free port, the services of one test, and a session to watch them."""

    def __init__(self, tmp: Path, prefix: str = "vm"):
        self.tmp = tmp
        self.prefix = prefix
        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.procs: list[Proc] = []
        self.session = None
        self.router = self.start("router", "router", "-l", self.endpoint, connect=False)
        try:
            self.session = wait_for(self._open_session, 20, 0.2, procs=[self.router], what="a session with the router")
            self.wait_ready("router", "*")
        except BaseException:  # nothing of a failed start is left running
            self.close()
            raise

    def _open_session(self) -> zenoh.Session | None:
        try:
            return zenoh.open(client_config(self.endpoint, "client"))
        except Exception:  # the router is not listening yet
            return None

    def start(self, name: str, *args: str, connect: bool = True, env: dict | None = None) -> Proc:
        argv = visionmesh(*args, "--prefix", self.prefix, "--no-multicast-scouting")
        if connect:
            argv += ["-e", self.endpoint]
        proc = Proc(name, argv, self.tmp, env)
        self.procs.append(proc)
        return proc

    def live_tokens(self, service: str = "*", instance: str = "*") -> list[str]:
        key = f"{self.prefix}/svc/{service}/{instance}"
        return [str(r.ok.key_expr) for r in self.session.liveliness().get(key, timeout=1.0) if r.ok]

    def wait_ready(self, service: str, instance: str, timeout: float = 30.0, proc: Proc | None = None):
        """Until ``service/instance`` has a liveliness token: RuntimeError as soon as ``proc`` exits,
        AssertionError with the log of every process of the mesh after ``timeout``."""
        ready = wait_for(lambda: self.live_tokens(service, instance), timeout, 0.1, procs=[proc] if proc else [])
        if not ready:
            logs = "\n".join(f"--- {p.name}\n{p.log_tail()}" for p in self.procs)
            raise AssertionError(f"{service}/{instance} not ready in {timeout} s\n{logs}")

    def stats(self, service: str, instance: str) -> m.Status:
        key = f"{self.prefix}/svc/{service}/{instance}/stats"
        for reply in self.session.get(key, timeout=2.0):
            if reply.ok:
                return m.decode(reply.ok.payload.to_bytes(), m.Status, str(reply.ok.encoding))
        raise AssertionError(f"no stats from {service}/{instance}")

    def close(self) -> None:
        stop_all(self.procs)
        if self.session is not None:
            self.session.close()
