"""#29: ``visionmesh echo --once`` of every key that ``visionmesh list -t`` shows decodes, as the
type list names it (the camera's header key included); ``--field`` prints one field."""

from __future__ import annotations

import json
import subprocess

from shared.keys import STREAMS
from shared.procs import ManagedProcess, free_port, visionmesh, wait_for
from tests.helpers_up import on_assets, start_up

ECHO_WAIT_S = 180.0


def _active_keys(listing: str) -> dict[str, str]:
    """``{key: type}`` from the active-key table of ``list -t``."""
    rows = listing.split("active key", 1)[1].splitlines()[1:]
    return {parts[0]: parts[2] for parts in (row.split() for row in rows) if len(parts) == 3}


def test_echo_once_decodes_every_listed_key(tmp_path, shared_data):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    tool = ("-e", endpoint, "--no-multicast-scouting")
    up = start_up(tmp_path, *on_assets(shared_data), "--listen", endpoint, "--http", "", "--quiet")
    echoes: dict[str, ManagedProcess] = {}
    try:
        wait_for(lambda: "camera cam0 ready" in up.log(), 240, step=0.2, what="the camera", procs=[up])
        # Subscribed before list looks, so that whatever list sees once (an event), echo sees too.
        for stream in (*STREAMS, "header"):
            key = f"vm/cam0/{stream}"
            echoes[key] = ManagedProcess(f"echo-{stream}", visionmesh("echo", key, "--once", *tool), tmp_path)
        wait_for(
            lambda: all(not e.alive() or "no publisher yet" in e.log() for e in echoes.values()),
            120,
            step=0.2,
            what="every echo to subscribe",
        )
        listing = subprocess.run(
            visionmesh("list", "-t", *tool, "--duration", "4"), capture_output=True, text=True, timeout=120
        )
        active = _active_keys(listing.stdout)
        assert "vm/cam0/header" in active and "vm/cam0/tracks" in active, listing.stdout
        for key, type_name in active.items():
            echo = echoes.get(key) or ManagedProcess(
                key.replace("/", "-"), visionmesh("echo", key, "--once", *tool), tmp_path
            )
            assert echo.wait(ECHO_WAIT_S) == 0, echo.log_tail()
            record = json.loads(next(line for line in echo.log().splitlines() if line.startswith("{")))
            assert (record["key"], record["type"]) == (key, type_name), record
        field = subprocess.run(
            visionmesh("echo", "cam0/header", "--once", "--field", "seq", *tool),
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert field.returncode == 0 and int(field.stdout.split()[0]) >= 0, field.stdout + field.stderr
        bad = subprocess.run(
            visionmesh("echo", "cam0/tracks", "--once", "--field", "nope", *tool),
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert bad.returncode == 2 and "no 'nope'" in bad.stderr, bad.stderr
    finally:
        for echo in echoes.values():
            echo.stop()
        up.stop()
