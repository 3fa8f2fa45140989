"""Bad flags, files and settings: the real ``visionmesh`` command exits 2 with one line naming
the problem, and no traceback."""

from __future__ import annotations

import ctypes
import os
import socket
import subprocess
from pathlib import Path

import onnx
import pytest
from onnx import TensorProto, helper

from shared.procs import wait_for
from tests.harness import REPO, free_port, visionmesh

PR_CAPBSET_DROP = 24
CAP_DAC_OVERRIDE, CAP_DAC_READ_SEARCH = 1, 2


def _unsupported_model(path: Path) -> None:
    """A valid ONNX graph whose output is [1, 7, 100]: no detector family has that layout."""
    shape = helper.make_tensor("shape", TensorProto.INT64, [3], [1, 7, 100])
    graph = helper.make_graph(
        [helper.make_node("ConstantOfShape", ["shape"], ["out"])],
        "not_a_detector",
        [helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, 64, 64])],
        [helper.make_tensor_value_info("out", TensorProto.FLOAT, [1, 7, 100])],
        initializer=[shape],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    onnx.checker.check_model(model)
    onnx.save(model, path)


@pytest.fixture(scope="module")
def inputs(tmp_path_factory, shared_data):
    """The values the cases' {placeholders} name: bad files in a temp folder, a held port."""
    tmp = tmp_path_factory.mktemp("bad_input")
    real = (shared_data / "models" / "yolox_nano.onnx").read_bytes()
    (tmp / "truncated.onnx").write_bytes(real[: len(real) // 3])
    (tmp / "text.onnx").write_text("this is not a model\n")
    _unsupported_model(tmp / "outputs.onnx")
    (tmp / "broken.mp4").write_bytes(b"\x00\x00\x00\x18ftypmp42" + bytes(range(256)) * 16)
    (tmp / "empty").mkdir()
    (tmp / "fifo_only").mkdir()
    os.mkfifo(tmp / "fifo_only" / "0001.jpg")  # opening it would block for ever
    (tmp / "a_file").write_text("a file, so nothing can be below it\n")
    locked = tmp / "locked"
    locked.mkdir()
    (locked / "0001.jpg").write_bytes((shared_data / "images" / "000000000139.jpg").read_bytes())
    locked.chmod(0)
    (tmp / "malformed.toml").write_text("fps = [1,\n")
    (tmp / "unknown.toml").write_text("[camera]\nframerate = 5\n")
    with socket.socket() as held:
        held.bind(("127.0.0.1", 0))
        held.listen()
        yield {
            "tmp": str(tmp),
            "shared_data": str(shared_data),
            "held_port": held.getsockname()[1],
            "closed_port": free_port(),
            "model": str(shared_data / "models" / "yolox_nano.onnx"),
            "video": str(shared_data / "videos" / "one-by-one-person-detection.mp4"),
        }
    locked.chmod(0o700)


def _as_unprivileged_root() -> None:
    """Root reads any file whatever its mode, through CAP_DAC_*; drop those so the child meets
    the folder's permissions like any user (CI runs as root)."""
    libc = ctypes.CDLL(None, use_errno=True)
    for cap in (CAP_DAC_OVERRIDE, CAP_DAC_READ_SEARCH):
        if libc.prctl(PR_CAPBSET_DROP, cap, 0, 0, 0) != 0:
            raise OSError(ctypes.get_errno(), "prctl(PR_CAPBSET_DROP)")


CAM = ("camera", "--no-multicast-scouting")
DET = ("detector", "--no-multicast-scouting")
MON = ("monitor", "--no-multicast-scouting", "--http", "")
UP = ("up", "--source", "synthetic", "--assets", "{shared_data}", "--http", "", "--quiet", "--no-loop")
NO_WEBCAM = not any(Path("/dev").glob("video*"))


# (id, argv after `visionmesh`, what the one line must contain); {name}: from `inputs`.
CASES = [
    ("missing model", (*DET, "--model", "{tmp}/missing.onnx"), "model not found: {tmp}/missing.onnx"),
    ("truncated model", (*DET, "--model", "{tmp}/truncated.onnx"), "corrupt ONNX model: {tmp}/truncated.onnx ("),
    ("not ONNX", (*DET, "--model", "{tmp}/text.onnx"), "not an ONNX model: {tmp}/text.onnx"),
    (
        "unsupported outputs",
        (*DET, "--model", "{tmp}/outputs.onnx"),
        "unsupported model: output [1, 7, 100]; expected ",
    ),
    (
        "unknown class",
        (*DET, "--model", "{model}", "--classes", "person,unicorn"),
        "unknown class name 'unicorn' (known: person, ",
    ),
    ("missing video", (*CAM, "--source", "{tmp}/missing.mp4"), "source not found: {tmp}/missing.mp4"),
    ("path below a file", (*CAM, "--source", "{tmp}/a_file/video.mp4"), "source not found: {tmp}/a_file/video.mp4"),
    (
        "corrupt video",
        (*CAM, "--source", "{tmp}/broken.mp4"),
        "cannot open video {tmp}/broken.mp4: not a video OpenCV can decode",
    ),
    ("unreadable folder", (*CAM, "--source", "{tmp}/locked"), "image folder {tmp}/locked is not readable"),
    ("empty folder", (*CAM, "--source", "{tmp}/empty"), "image folder {tmp}/empty has no images"),
    ("negative fps", (*CAM, "--source", "synthetic", "--fps", "-1"), "invalid setting fps: -1 must be > 0"),
    (
        "zero fps, live",
        (*CAM, "--source", "synthetic", "--fps", "0"),
        "invalid setting fps: 0 (as fast as possible) needs --flow lossless",
    ),
    ("bad endpoint", (*CAM, "--source", "synthetic", "-e", "tcp/nohost"), "bad endpoint 'tcp/nohost': expected "),
    (
        "port in use",
        (*CAM, "--source", "synthetic", "-l", "tcp/127.0.0.1:{held_port}"),
        "cannot open Zenoh session: address already in use: tcp/127.0.0.1:{held_port}",
    ),
    ("malformed TOML", (*CAM, "--settings", "{tmp}/malformed.toml"), "malformed TOML in {tmp}/malformed.toml: "),
    (
        "unknown TOML setting",
        (*CAM, "--settings", "{tmp}/unknown.toml"),
        "{tmp}/unknown.toml: [camera]: unknown key 'framerate'",
    ),
    ("out of range", (*CAM, "--jpeg-quality", "101"), "invalid setting: jpeg_quality: Expected `int` <= 100"),
    (
        "half a TLS pair",
        (*CAM, "--source", "synthetic", "--tls-cert", "{tmp}/a_file"),
        "TLS needs both --tls-cert and --tls-key",
    ),
    (
        "up, missing model",
        (
            "up",
            "--model",
            "{tmp}/missing.onnx",
            "--assets",
            "{shared_data}",
            "--source",
            "{video}",
            "--http",
            "",
            "--quiet",
        ),
        "model not found: {tmp}/missing.onnx",
    ),
    (
        "up, missing source",
        ("up", "--source", "{tmp}/missing.mp4", "--assets", "{shared_data}", "--http", "", "--quiet"),
        "source not found: {tmp}/missing.mp4",
    ),
    ("unknown command", ("bogus",), "unknown command 'bogus' (choose from up, camera, "),
    ("fps nan", (*CAM, "--source", "synthetic", "--fps", "nan"), "invalid setting fps: nan is not a finite number"),
    ("fps 1e-300", (*CAM, "--source", "synthetic", "--fps", "1e-300"), "invalid setting fps: 1e-300"),
    ("synthetic 0x0", (*CAM, "--source", "synthetic:0x0"), "bad synthetic size '0x0': each side 1-16384"),
    (
        "synthetic 100000x100000",
        (*CAM, "--source", "synthetic:100000x100000"),
        "bad synthetic size '100000x100000': each side 1-16384",
    ),
    ("folder with a FIFO", (*CAM, "--source", "{tmp}/fifo_only"), "image folder {tmp}/fifo_only has no images"),
    pytest.param(
        "no webcam",
        (*CAM, "--source", "0"),
        "cannot open webcam 0 (is the device there, and readable?)",
        marks=pytest.mark.skipif(not NO_WEBCAM, reason="this machine has a webcam"),
    ),
    (
        "zenoh config key",
        (*CAM, "--source", "synthetic", "--cfg", "transport/foo:1"),
        "bad Zenoh config transport/foo=1: unknown key",
    ),
    (
        "zenoh config value",
        (*CAM, "--source", "synthetic", "--cfg", "mode:bogus"),
        "bad Zenoh config mode=bogus: unknown variant `bogus`, expected one of",
    ),
    (
        "zenoh config not JSON5",
        (*CAM, "--source", "synthetic", "--cfg", "transport/link/tx:{{lease: }}"),  # {{ }}: the table is formatted
        "bad Zenoh config transport/link/tx={{lease: }}: not JSON5 at 1:9: expected ",
    ),
    ("bad instance", (*CAM, "--source", "synthetic", "--instance", "a/b"), "invalid instance 'a/b'"),
    (
        "monitor, summary is a folder",
        (*MON, "--summary-json", "{tmp}"),
        "invalid setting summary_json: {tmp} is a folder, not a file",
    ),
    (
        "monitor, events log below a file",
        (*MON, "--events-log", "{tmp}/a_file/events.jsonl"),
        "invalid setting events_log: cannot write {tmp}/a_file/events.jsonl",
    ),
    (
        "up, unbalanced quotes",
        (*UP, "--camera-args", "--resize '640x360"),
        "invalid setting camera_args: no closing quotation",
    ),
    ("up, no services", (*UP, "--services", ""), "invalid setting services: empty"),
    ("up, summary is a folder", (*UP, "--summary-json", "{tmp}"), "invalid setting summary_json: {tmp} is a folder"),
    (
        "up, events log below a file",
        (*UP, "--events-log", "{tmp}/a_file/e.jsonl"),
        "invalid setting events_log: cannot write",
    ),
    ("up, fps 1e-300", (*UP, "--fps", "1e-300"), "invalid setting fps: 1e-300"),
    ("up, bad flow", (*UP, "--flow", "bogus"), "argument --flow: invalid choice: 'bogus'"),
]


def _case_id(case) -> str:
    return case.values[0] if hasattr(case, "values") else case[0]


@pytest.mark.parametrize("name, args, expected", CASES, ids=[_case_id(c) for c in CASES])
def test_bad_input_is_one_line_and_exit_2(name, args, expected, inputs):
    argv = visionmesh(*(a.format(**inputs) for a in args))
    as_root = name == "unreadable folder" and os.geteuid() == 0
    try:
        result = subprocess.run(
            argv,
            check=False,
            capture_output=True,
            text=True,
            timeout=60,
            cwd=REPO,
            preexec_fn=_as_unprivileged_root if as_root else None,
        )
    except subprocess.SubprocessError as exc:
        if not as_root or "preexec_fn" not in str(exc):
            raise
        pytest.skip("root without CAP_SETPCAP: no folder can be unreadable to the child")
    lines = result.stderr.strip().splitlines()
    print(f"{name}: {lines}")
    assert result.returncode == 2, (result.returncode, result.stderr[-2000:])
    assert len(lines) == 1 and "Traceback" not in result.stderr, result.stderr[-2000:]
    assert "secret" not in result.stderr, "a password reached the error message"
    assert ".rs:" not in result.stderr and "[ WARN" not in result.stderr, "Rust or OpenCV noise"
    assert lines[0].startswith(f"visionmesh {args[0]}: error: "), lines[0]
    assert expected.format(**inputs) in lines[0], lines[0]


def test_a_stream_offline_at_start_is_retried_and_its_password_never_shown(inputs, tmp_path):
    """Not a usage error: a live stream that is down at start is retried, like a later drop."""
    from tests.harness import Proc

    url = "rtsp://user:secret@127.0.0.1:{closed_port}/live".format(**inputs)
    cam = Proc("camera", visionmesh(*CAM, "--source", url, "--reconnect-max-s", "0.5"), tmp_path)
    try:
        assert wait_for(lambda: cam.log().count("cannot open stream") >= 2, 30), cam.log()[-2000:]
        assert cam.alive()
    finally:
        cam.stop()
    assert "rtsp://user:***@127.0.0.1" in cam.log() and "secret" not in cam.log()
