"""Closed by default (issue 12): with default flags no service listens beyond loopback or joins
multicast scouting. Each process's own sockets are read with psutil (its /proc/<pid>/fd and
/proc/net), and ``--public`` is the control that shows the check would see an open one."""

from __future__ import annotations

import ipaddress
import socket
import time

import psutil
import pytest

from shared.procs import ManagedProcess, free_port, port_is_free, visionmesh

ZENOH_SCOUTING_PORT = 7446


def sockets(pid: int) -> list:
    return psutil.Process(pid).net_connections(kind="inet")


def exposed(pid: int) -> list[str]:
    """Listening TCP and bound UDP sockets of ``pid`` that are not on loopback."""
    out = []
    for conn in sockets(pid):
        listening = conn.type == socket.SOCK_DGRAM or conn.status == psutil.CONN_LISTEN
        if listening and conn.laddr and not ipaddress.ip_address(conn.laddr.ip.split("%")[0]).is_loopback:
            out.append(f"{'udp' if conn.type == socket.SOCK_DGRAM else 'tcp'} {conn.laddr.ip}:{conn.laddr.port}")
    return out


def multicast(pid: int) -> list[str]:
    return [
        f"{c.laddr.ip}:{c.laddr.port}"
        for c in sockets(pid)
        if c.type == socket.SOCK_DGRAM and c.laddr and c.laddr.port == ZENOH_SCOUTING_PORT
    ]


def _started(proc: ManagedProcess, timeout: float = 20.0) -> None:
    """Until the process has its Zenoh listener (it logs 'ready' once its session is open)."""
    deadline = time.monotonic() + timeout
    while "ready" not in proc.log():
        assert proc.alive() and time.monotonic() < deadline, proc.log_tail()
        time.sleep(0.1)


def _run(tmp_path, name: str, *args: str) -> ManagedProcess:
    proc = ManagedProcess(name, visionmesh(*args), tmp_path)
    _started(proc)
    return proc


def test_default_camera_and_monitor_listen_on_loopback_only(tmp_path):
    procs = [
        _run(tmp_path, "camera", "camera", "--source", "synthetic:64x48", "--fps", "5"),
        _run(tmp_path, "monitor", "monitor", "--http", f"127.0.0.1:{free_port()}"),
    ]
    try:
        for proc in procs:
            listening = [c for c in sockets(proc.pid) if c.status == psutil.CONN_LISTEN]
            print(f"{proc.name}: listening on {[f'{c.laddr.ip}:{c.laddr.port}' for c in listening]}")
            assert listening, "no listener found: the check would pass vacuously"
            assert exposed(proc.pid) == [] and multicast(proc.pid) == [], (exposed(proc.pid), multicast(proc.pid))
    finally:
        for proc in procs:
            proc.stop()


def test_default_router_listens_on_loopback_only(tmp_path):
    if not port_is_free(7447):
        pytest.skip("port 7447 is taken here (another router or up): the default cannot bind")
    router = _run(tmp_path, "router", "router")
    try:
        listening = [f"{c.laddr.ip}:{c.laddr.port}" for c in sockets(router.pid) if c.status == psutil.CONN_LISTEN]
        assert "127.0.0.1:7447" in listening, listening
        assert exposed(router.pid) == [] and multicast(router.pid) == [], exposed(router.pid)
    finally:
        router.stop()


def test_public_opens_what_the_default_keeps_closed(tmp_path):
    """The control: --public is zenoh's own defaults, which the check sees."""
    camera = _run(tmp_path, "public", "camera", "--source", "synthetic:64x48", "--fps", "5", "--public")
    try:
        print(f"--public: {exposed(camera.pid)}")
        assert exposed(camera.pid) and multicast(camera.pid), sockets(camera.pid)
    finally:
        camera.stop()
