"""`visionmesh up` configured by one settings file, several cameras, and every check at once."""

from __future__ import annotations

import json
import subprocess
import threading
import time

import pytest
import zenoh

from shared import messages as m
from shared.procs import wait_for
from tests.harness import Proc, client_config, free_port, visionmesh
from tests.helpers_up import DEMO_VIDEO as VIDEO
from tests.helpers_up import LOSSLESS_ONCE, QUIET, on_assets, start_up


def test_settings_file_configures_each_camera(shared_data, tmp_path):
    """[camera] resizes every camera; each [[cameras]] entry is one camera with its own id."""
    settings = tmp_path / "vm.toml"
    settings.write_text(
        f'log_level = "warning"\n[camera]\nresize = "320x180"\n'
        f'[[cameras]]\ncamera_id = "left"\nsource = "{shared_data / VIDEO}"\n'
        f'[[cameras]]\ncamera_id = "right"\nsource = "synthetic:640x480"\n'
        f'resize = "160x120"\n'
    )
    port = free_port()
    up = Proc(
        "up",
        visionmesh(
            "up", "--settings", str(settings), "--services", "camera", "--listen", f"tcp/127.0.0.1:{port}", "--quiet"
        ),
        tmp_path,
    )
    sizes: dict[str, tuple[int, int]] = {}
    seen = threading.Event()

    def on_frame(sample):
        frame = m.decode(sample.payload.to_bytes(), m.Frame, str(sample.encoding))
        sizes[frame.camera_id] = (frame.width, frame.height)
        if len(sizes) == 2:
            seen.set()

    try:
        deadline = time.monotonic() + 60  # a loaded machine: up checks everything, then starts
        while not seen.is_set() and time.monotonic() < deadline and up.alive():
            try:
                with zenoh.open(client_config(f"tcp/127.0.0.1:{port}")) as session:
                    session.declare_subscriber("vm/*/frame", on_frame)
                    seen.wait(min(10, max(0.1, deadline - time.monotonic())))
            except zenoh.ZError:
                time.sleep(0.2)
    finally:
        up.stop()
    assert sizes == {"left": (320, 180), "right": (160, 120)}, up.log()[-3000:]


def test_every_problem_before_anything_starts(shared_data, tmp_path):
    """A bad rate, a missing file, a bad class and an unknown key: all named, exit 2, no child."""
    settings = tmp_path / "vm.toml"
    settings.write_text('[tracker]\nresize = "1x1"\n')
    up = Proc(
        "up",
        visionmesh(
            "up",
            "--settings",
            str(settings),
            "--fps",
            "-1",
            "--source",
            str(tmp_path / "missing.mp4"),
            "--assets",
            str(shared_data),
            "--detector-args",
            "--classes unicorn",
        ),
        tmp_path,
    )
    try:
        code = up.wait(60)
    finally:
        up.stop()
    log = up.log()
    assert code == 2, log
    for line in (
        "invalid setting fps: -1 must be > 0",
        f"source not found: {tmp_path / 'missing.mp4'}",
        "unknown class name 'unicorn'",
        f"{settings}: [tracker]: unknown key 'resize'",
    ):
        assert line in log
    assert "Traceback" not in log and "connect your tools" not in log  # nothing started


def test_two_sources_lossless_verdict_covers_both(shared_data, tmp_path):
    """`--source A --source B`: cam0 and cam1, every frame of each detected and tracked; the page's
    port is taken, so up serves it on another and prints where."""
    import socket

    summary = tmp_path / "s.json"
    taken = socket.socket()
    taken.bind(("127.0.0.1", 0))
    taken.listen(1)
    asked = taken.getsockname()[1]
    up = start_up(
        tmp_path,
        *LOSSLESS_ONCE,
        "--max-frames",
        "25",
        *on_assets(shared_data, VIDEO, VIDEO),
        "--summary-json",
        str(summary),
        "--http",
        f"127.0.0.1:{asked}",
        *QUIET,
    )
    try:
        code = up.wait(180)
    finally:
        up.stop()
        taken.close()
    assert code == 0, up.log()[-4000:]
    cams = json.loads(summary.read_text())["cameras"]
    assert sorted(cams) == ["cam0", "cam1"]
    for cam in cams.values():
        assert (cam["frames_in"], cam["frames_detected"], cam["frames_tracked"]) == (25, 25, 25)
    assert f"127.0.0.1:{asked} is taken; the live page uses 127.0.0.1:" in up.log()
    moved = up.log().split("the live page uses ")[1].split()[0]
    assert f"live page at http://{moved}/" in up.log()


def test_single_client_stream_offline_at_start(shared_data, tmp_path):
    """up does not probe the stream: the camera opens it once, and retries it while it is not
    there yet, so an `ffmpeg -listen 1` server that comes up later (one client only) works."""
    from tests.conftest import needs_tool

    ffmpeg = needs_tool("ffmpeg")
    stream = f"http://127.0.0.1:{free_port()}/live.ts"
    port = free_port()
    listen = f"tcp/127.0.0.1:{port}"
    flags = ("--services", "camera", "--listen", listen, "--quiet", "--camera-args", "--reconnect-max-s 1")
    up = start_up(tmp_path, "--source", stream, *flags)
    server = None
    frames = threading.Event()
    try:
        with zenoh.open(client_config(f"tcp/127.0.0.1:{wait_listening(up, port)}")) as session:
            session.declare_subscriber("vm/cam0/frame", lambda _sample: frames.set())
            # The camera tried once: nothing listens yet.
            wait_for(lambda: "cannot open stream" in up.log(), 30, step=0.1, what="a failed open", procs=[up])
            serve = [
                ffmpeg,
                "-loglevel",
                "error",
                "-re",
                "-i",
                str(shared_data / VIDEO),
                "-c:v",
                "mpeg1video",
                "-r",
                "25",
                "-f",
                "mpegts",
                "-listen",
                "1",
                stream,
            ]
            server = Proc("ffmpeg", serve, tmp_path)
            assert frames.wait(40), up.log()[-3000:] + server.log()[-2000:]
        assert up.alive()
    finally:
        up.stop()
        if server is not None:
            server.stop()


def wait_listening(up, port: int, timeout: float = 30.0) -> int:
    """``port`` once up listens there for tools (its session is open, the camera started)."""
    import socket

    def listening() -> int | None:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
            return port
        except OSError:
            return None

    return wait_for(listening, timeout, step=0.2, what=f"up to listen on {port}", procs=[up])


def _up_settings(argv: list[str]):
    from services.up import launcher
    from shared.settings import new_parser

    parser = new_parser("visionmesh up", "up")
    launcher.add_arguments(parser)
    return launcher.up_settings(parser.parse_args(argv))


def test_up_mode_is_gone_and_says_so(tmp_path, monkeypatch):
    """`up --mode` was the deprecated flow alias; -m/--mode is every other command's Zenoh session
    mode, so up refuses it in one line naming --flow (#29), and a settings file's `mode` key is
    an unknown key of [up]."""
    from services.up.launcher import REMOVED_MODE
    from shared.settings import UsageError, check_file

    monkeypatch.delenv("VISIONMESH_SETTINGS", raising=False)
    for argv in (["--mode", "lossless"], ["-m", "peer"]):
        with pytest.raises(UsageError, match="--flow live\\|lossless"):
            _up_settings(argv)
    assert _up_settings(["--flow", "lossless"]).flow == "lossless"
    settings = tmp_path / "vm.toml"
    settings.write_text('[up]\nmode = "lossless"\n')
    assert check_file(str(settings)) == [f"{settings}: [up]: unknown key 'mode'"]
    result = subprocess.run(visionmesh("up", "--mode", "lossless"), capture_output=True, text=True, timeout=60)
    assert (result.returncode, result.stderr.splitlines()) == (2, [f"visionmesh up: error: {REMOVED_MODE}"])
