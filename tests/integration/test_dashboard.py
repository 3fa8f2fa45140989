"""The monitor's terminal output: a dashboard refreshed in place on a TTY, log lines otherwise."""

import os
import pty
import select
import signal
import subprocess
import time

from shared.procs import wait_for
from tests.harness import REPO, visionmesh


def read_until(fd: int, done, seconds: float) -> bytes:
    """What ``fd`` gives until ``done(what came)`` holds, or ``seconds`` pass."""
    out = b""
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline and not done(out):
        ready, _, _ = select.select([fd], [], [], 0.2)
        if ready:
            try:
                out += os.read(fd, 65536)
            except OSError:
                break
    return out


def test_dashboard_on_a_tty_and_lines_otherwise(mesh):
    cam = mesh.start("camera", "camera", "--source", "synthetic", "--fps", "10")
    mesh.wait_ready("camera", "cam0", proc=cam)
    argv = visionmesh(
        "monitor",
        "--http",
        "",
        "--prefix",
        mesh.prefix,
        "--no-multicast-scouting",
        "-e",
        mesh.endpoint,
        "--instance",
        "tty-monitor",
    )
    leader, follower = pty.openpty()
    proc = subprocess.Popen(argv, stdin=follower, stdout=follower, stderr=follower, cwd=REPO, start_new_session=True)
    os.close(follower)
    try:
        screen = read_until(leader, lambda out: out.count(b"\x1b[H\x1b[2J") >= 2 and b"camera cam0" in out, 15.0)
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(10)
        os.close(leader)
    assert screen.count(b"\x1b[H\x1b[2J") >= 2, screen[-500:]  # redrawn in place, about once a second
    assert b"camera cam0" in screen and b"frame" in screen
    piped = mesh.start("piped-monitor", "monitor", "--http", "", "--instance", "log-monitor")
    mesh.wait_ready("monitor", "log-monitor", proc=piped)
    # Once its first stats block is out, a clear-screen would have been in it.
    wait_for(lambda: "stats\ncamera cam0" in piped.log(), 15, what="the piped monitor's stats lines", procs=[piped])
    log = piped.log()
    assert "\x1b[2J" not in log and "stats\ncamera cam0" in log
