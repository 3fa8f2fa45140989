"""#31/#29: a service still starting shows as ``starting: <what it does>`` in ``list``, ``health``
and up's status line, never as "down"; on a terminal the status is a block redrawn in place,
one line per camera, with log lines above it; "waiting for the monitor..." is said once."""

from __future__ import annotations

import io
import subprocess

import zenoh

from services.up.status_line import WAITING, StatusDisplay, TerminalStatus
from shared.procs import free_port, visionmesh
from shared.service import Service
from shared.settings import CommonSettings
from shared.zsession import closed_config

TWO_CAMERAS = {
    "cameras": {
        "cam0": {"stages": {"frame": {"fps": 10.0}}, "active_tracks": 2},
        "cam1": {"stages": {"frame": {"fps": 5.0}}, "active_tracks": 1},
    }
}


def test_list_and_health_show_a_starting_service():
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    with zenoh.open(closed_config(listen=[endpoint], connect=[])) as session:
        svc = Service(session, "detector", CommonSettings(instance="detector-0"))
        svc.info["starting"] = "loading the model"
        try:
            args = ("-e", endpoint, "--no-multicast-scouting")
            health = subprocess.run(visionmesh("health", "detector", *args), capture_output=True, text=True, timeout=60)
            listed = subprocess.run(
                visionmesh("list", *args, "--duration", "0.5"), capture_output=True, text=True, timeout=60
            )
        finally:
            svc.close()
    assert health.returncode == 1, health.stdout + health.stderr  # not healthy yet
    assert health.stdout.strip() == "detector starting: loading the model (detector-0)"
    row = next(line for line in listed.stdout.splitlines() if line.startswith("detector"))
    assert row.split()[1] == "detector-0" and row.rstrip().endswith("starting: loading the model"), listed.stdout


def test_plain_status_says_waiting_once_and_names_what_starts():
    out = io.StringIO()
    display = StatusDisplay(out)
    for _ in range(3):
        display.show({}, {}, {})
    display.show({}, {}, {"tracker": "warming the tracker", "cam0": ""})
    display.show(TWO_CAMERAS, {}, {})
    lines = out.getvalue().splitlines()
    assert lines[0] == WAITING and lines[1] == f"{WAITING} | tracker starting: warming the tracker"
    assert len(lines) == 3 and lines[2].startswith("cam0: ") and "  cam1: " in lines[2]  # one line, as before


def test_terminal_status_redraws_one_line_per_camera_with_logs_above():
    out = io.StringIO()
    display = TerminalStatus(out)
    display.show(TWO_CAMERAS, {}, {"tracker": "warming the tracker"})
    display.log("2026-01-01 visionmesh.camera INFO camera cam0 ready")
    display.show(TWO_CAMERAS, {}, {})
    first, after_log, second = out.getvalue().split("\x1b[3F\x1b[J")  # up 3 lines, erase: twice
    block = first.splitlines()
    assert [line[:5] for line in block[:2]] == ["cam0:", "cam1:"] and block[
        2
    ] == "tracker starting: warming the tracker"
    assert after_log.splitlines()[0] == "2026-01-01 visionmesh.camera INFO camera cam0 ready"  # above the block
    assert [line[:5] for line in second.splitlines()] == ["cam0:", "cam1:"]  # redrawn in place, 2 lines now
