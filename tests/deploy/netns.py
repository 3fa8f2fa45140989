"""Test hosts as Linux network namespaces on one private bridge, and an observer to run there.

Each host is a namespace with one veth (``eth0``, 10.231.0.N/24) whose peer sits on a bridge in
a namespace of its own, like machines on one switch. Nothing is created in the root namespace
and nothing routes out: deleting the namespaces removes every link. Names carry this process's
id, so parallel runs never collide.

``python -m tests.deploy.netns observe ...`` is the observer, run inside one of the hosts (the
test process itself stays in the root namespace, which cannot reach them).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from shared.procs import ManagedProcess, stop_all, visionmesh

SUBNET = "10.231.0"


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    done = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=10)
    if check and done.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {done.stderr.strip()}")
    return done


def require_netns() -> None:
    """Skip, saying why, where namespaces cannot be made."""
    if os.geteuid() != 0:
        pytest.skip("network namespaces need root (CI runs as root)")
    if shutil.which("ip") is None:
        pytest.skip("the `ip` tool is missing: apt-get install iproute2 (.ci/run does)")
    probe = f"vmt{os.getpid()}-probe"
    done = _ip("netns", "add", probe, check=False)
    _ip("netns", "del", probe, check=False)
    if done.returncode != 0:
        pytest.skip(f"cannot create a network namespace here: {done.stderr.strip()}")


class Hosts:
    """``with Hosts(["router", "cam"]) as hosts:`` then ``hosts.address("cam")``, ``hosts.run_in(...)``."""

    def __init__(self, names: list[str]):
        self.tag = f"vmt{os.getpid()}"
        self.names = list(names)
        self.switch = f"{self.tag}-switch"
        self.created: list[str] = []

    def netns(self, name: str) -> str:
        return f"{self.tag}-{name}"

    def address(self, name: str) -> str:
        return f"{SUBNET}.{self.names.index(name) + 1}"

    def run_in(self, name: str, argv: list[str]) -> list[str]:
        """``argv`` inside host ``name``; ``ip netns exec`` execs it, so its PID is the service's."""
        return ["ip", "netns", "exec", self.netns(name), *argv]

    def traffic(self, name: str) -> tuple[int, int]:
        """(bytes received, bytes sent) on host ``name``'s interface so far."""
        for line in _ip("netns", "exec", self.netns(name), "cat", "/proc/net/dev").stdout.splitlines():
            iface, _, counters = line.partition(":")
            if iface.strip() == "eth0":
                fields = counters.split()
                return int(fields[0]), int(fields[8])
        raise RuntimeError(f"no eth0 on host {name}")

    def __enter__(self) -> Hosts:
        try:
            self._add(self.switch)
            _ip("-n", self.switch, "link", "add", "br0", "type", "bridge")
            _ip("-n", self.switch, "link", "set", "br0", "up")
            for i, name in enumerate(self.names):
                ns, port = self.netns(name), f"p{i}"
                self._add(ns)
                _ip("link", "add", "eth0", "netns", ns, "type", "veth", "peer", "name", port, "netns", self.switch)
                _ip("-n", self.switch, "link", "set", port, "master", "br0", "up")
                _ip("-n", ns, "addr", "add", f"{self.address(name)}/24", "dev", "eth0")
                _ip("-n", ns, "link", "set", "eth0", "up")
                _ip("-n", ns, "link", "set", "lo", "up")
        except BaseException:
            self.close()
            raise
        return self

    def _add(self, ns: str) -> None:
        _ip("netns", "add", ns)
        self.created.append(ns)

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Delete every namespace made (their veths and the bridge go with them)."""
        for ns in reversed(self.created):
            _ip("netns", "del", ns, check=False)
        self.created.clear()
        left = [ns for ns in _ip("netns", "list").stdout.split() if ns.startswith(self.tag + "-")]
        assert not left, f"namespaces left behind: {left}"


class Services:
    """``with Services(hosts, log_dir) as services:`` visionmesh processes on the hosts: a router on
    host ``router`` (port 7447) that the others connect to, all with ``--no-multicast-scouting
    --no-shm`` (namespaces still share /dev/shm, separate machines do not) and ``flags``; each
    stopped by its PID, the last started first, when the block ends."""

    def __init__(self, hosts: Hosts, log_dir: Path, *flags: str):
        self.hosts = hosts
        self.log_dir = log_dir
        self.router = f"tcp/{hosts.address('router')}:7447"
        self.flags = ["--no-multicast-scouting", "--no-shm", *flags]
        self.procs: list[ManagedProcess] = []

    def __enter__(self) -> Services:
        self.start("router", "router", "router", "-l", self.router, connect=False)
        return self

    def __exit__(self, *exc) -> None:
        stop_all(self.procs)

    def run(self, host: str, name: str, argv: list[str]) -> ManagedProcess:
        """``argv`` inside ``host``, its output in ``<log_dir>/<name>.log``."""
        self.procs.append(ManagedProcess(name, self.hosts.run_in(host, argv), self.log_dir))
        return self.procs[-1]

    def start(self, host: str, name: str, *args: str, connect: bool = True) -> ManagedProcess:
        """``visionmesh ARGS`` inside ``host``, connected to the router unless ``connect`` is False."""
        return self.run(host, name, visionmesh(*args, *self.flags, *(["-e", self.router] if connect else [])))

    def observer(
        self, host: str, ready: Path, result: Path, timeout: float, *waits: str, settle: float = 10.0
    ) -> ManagedProcess:
        return self.run(host, "observer", observer_argv(self.router, ready, result, timeout, *waits, settle=settle))

    def lossless_detectors(self, replicas: list[str], *args: str) -> None:
        """A lossless detector on each host of ``replicas``, named (and instanced) as its host."""
        for replica in replicas:
            self.start(replica, replica, "detector", "--flow", "lossless", "--instance", replica, *args)

    def lossless_camera(self, host: str, video: Path, frames: int) -> ManagedProcess:
        """The camera sending the first ``frames`` frames of ``video`` lossless, once (no loop)."""
        args = ["--source", str(video), "--flow", "lossless", "--max-frames", str(frames), "--no-loop"]
        return self.start(host, "camera", "camera", *args)

    def live_detectors(self, replicas: list[str], *args: str) -> None:
        """A live detector on each host of ``replicas``, named (and instanced) as its host."""
        for replica in replicas:
            self.start(replica, replica, "detector", "--instance", replica, *args)

    def live_camera(self, host: str, video: Path, frames: int, fps: float) -> ManagedProcess:
        """The camera publishing the first ``frames`` frames of ``video`` live at ``fps``, once."""
        args = ["--source", str(video), "--fps", str(fps), "--max-frames", str(frames), "--no-loop"]
        return self.start(host, "camera", "camera", *args)


def observer_argv(
    router: str, ready: Path, result: Path, timeout: float, *waits: str, settle: float = 10.0
) -> list[str]:
    """The observer's command line (run it inside a host): it waits for ``waits`` ("detector=2"),
    and after the end of stream ``settle`` s at most for the last tracks."""
    return [
        sys.executable,
        "-m",
        "tests.deploy.netns",
        "observe",
        "--connect",
        router,
        "--wait",
        *waits,
        "--ready",
        str(ready),
        "--result",
        str(result),
        "--timeout",
        str(int(timeout)),
        "--settle",
        str(settle),
    ]


# -- the observer ------------------------------------------------------------------------------------
def observe(args) -> int:
    import zenoh

    from shared import messages as m
    from shared.keys import Keys
    from tests.harness import client_config

    keys = Keys(args.prefix)
    conf = client_config(args.connect)
    conf.insert_json5("transport/shared_memory/enabled", "false")
    detections: list[tuple[int, str]] = []
    tracked: set[int] = set()
    end: dict = {"last_seq": None, "camera_counters": {}}
    lock = threading.Lock()

    def on_detections(sample):
        msg = m.decode(sample.payload.to_bytes(), m.Detections, str(sample.encoding))
        with lock:
            detections.append((msg.seq, msg.instance))

    def on_tracks(sample):
        msg = m.decode(sample.payload.to_bytes(), m.Tracks, str(sample.encoding))
        with lock:
            tracked.add(msg.seq)

    def on_status(sample):
        status = m.decode(sample.payload.to_bytes(), m.Status, str(sample.encoding))
        if status.state == "end_of_stream" and status.info.get("camera_id") == args.camera:
            end["last_seq"] = int(status.info["last_seq"])
            end["camera_counters"] = dict(status.counters)

    want = dict(item.split("=") for item in args.wait)
    deadline = time.monotonic() + args.timeout
    with zenoh.open(conf) as session:
        subs = [
            session.declare_subscriber(keys.detections(args.camera), on_detections),
            session.declare_subscriber(keys.tracks(args.camera), on_tracks),
            session.declare_subscriber(keys.status("camera", "*"), on_status),
        ]

        def live(service: str) -> list[str]:
            replies = session.liveliness().get(keys.liveliness(service, "*"), timeout=1.0)
            return [str(r.ok.key_expr) for r in replies if r.ok]

        while any(len(live(svc)) < int(n) for svc, n in want.items()):
            if time.monotonic() > deadline:
                raise SystemExit(f"observer: not all of {want} became live")
            time.sleep(0.2)
        Path(args.ready).write_text(json.dumps({svc: live(svc) for svc in want}))
        while end["last_seq"] is None and time.monotonic() < deadline:
            time.sleep(0.1)
        settle = time.monotonic() + args.settle  # the last tracks trail the end of stream
        while end["last_seq"] is not None and len(tracked) <= end["last_seq"] and time.monotonic() < settle:
            time.sleep(0.1)
        stats, not_own = {}, {}
        for reply in session.get(keys.stats("detector", "*"), timeout=2.0):
            if reply.ok:
                st = m.decode(reply.ok.payload.to_bytes(), m.Status, str(reply.ok.encoding))
                stats[st.instance] = st.counters.get("frames_detected", 0)
                # Live: frames it received that were another replica's or another consumer's.
                not_own[st.instance] = sum(
                    st.counters.get(k, 0) for k in ("frames_for_other_replicas", "frames_for_other_consumers")
                )
        for sub in subs:
            sub.undeclare()
    with lock:
        result = {
            "last_seq": end["last_seq"],
            "detections": detections,
            "tracked": sorted(tracked),
            "detector_stats": stats,
            "detector_not_own": not_own,
            "camera_counters": end["camera_counters"],
        }
    Path(args.result).write_text(json.dumps(result))
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(prog="python -m tests.deploy.netns")
    sub = parser.add_subparsers(dest="command", required=True)
    obs = sub.add_parser("observe", help="record one camera's detections and tracks until its end of stream")
    obs.add_argument("--connect", required=True)
    obs.add_argument("--prefix", default="vm")
    obs.add_argument("--camera", default="cam0")
    obs.add_argument("--wait", nargs="*", default=[], metavar="SERVICE=N", help="live tokens to wait for")
    obs.add_argument("--ready", required=True, help="written once they are live")
    obs.add_argument("--result", required=True)
    obs.add_argument("--timeout", type=float, default=60.0)
    obs.add_argument("--settle", type=float, default=10.0, help="after the end, wait this long at most for tracks")
    return observe(parser.parse_args())


if __name__ == "__main__":
    raise SystemExit(main())
