"""#26: every camera flag with an impossible value is one line naming the setting, exit 2, no
traceback, before anything is opened (the real command, no Zenoh router needed)."""

from __future__ import annotations

import subprocess

import pytest

from services.camera.service import CameraSettings, resize_of, validate
from shared.procs import visionmesh
from shared.settings import UsageError

BAD = [
    (["--resize", "100000x100000"], "resize"),
    (["--resize", "4096x4097"], "resize"),
    (["--resize", "0x480"], "resize"),
    (["--resize", "640"], "resize"),
    (["--resize", "-640x480"], "resize"),
    (["--fps", "-1"], "fps"),
    (["--fps", "1e9"], "fps"),
    (["--fps", "nan"], "fps"),
    (["--fps", "0"], "fps"),  # as fast as possible: lossless only
    (["--jpeg-quality", "0"], "jpeg_quality"),
    (["--start-frame", "-3"], "start_frame"),
    (["--start-frame", "5", "--end-frame", "2"], "end_frame"),
    (["--camera-info", "1e-320 1 2 3"], "camera_info"),
    (["--camera-info", "500 500 inf 240"], "camera_info"),
    (["--camera-info", "a b"], "camera_info"),
    (["--extrinsics", "1 2"], "extrinsics"),
    (["--extrinsics", "0 0 0 0 0 0 0"], "extrinsics"),
    (["--reconnect-max-s", "1e308"], "reconnect_max_s"),
    (["--credit-timeout-s", "0"], "credit_timeout_s"),
    (["--end-wait-s", "1e300"], "end_wait_s"),
    (["--camera-id", "bad/id"], "camera id"),
    (["--source", "synthetic:100000x100000"], "synthetic size"),
]


@pytest.mark.parametrize(("flags", "named"), BAD, ids=[" ".join(f) for f, _ in BAD])
def test_a_bad_flag_is_one_line_and_exit_2(tmp_path, flags, named):
    argv = visionmesh("camera", "--source", "synthetic", "-e", "tcp/127.0.0.1:9", *flags)
    if "--source" in flags:
        argv = visionmesh("camera", "-e", "tcp/127.0.0.1:9", *flags)
    done = subprocess.run(argv, capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert done.returncode == 2, done.stderr[-2000:]
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in done.stderr, done.stderr[-2000:]
    assert lines[0].startswith("visionmesh camera: error: "), lines[0]
    assert named in lines[0] or named.replace("_", " ") in lines[0], lines[0]


def test_the_largest_resize_consumers_decode_is_accepted():
    assert resize_of("4096x4096") == (4096, 4096)
    assert resize_of("16384x1024") == (16384, 1024)
    assert resize_of("") is None
    validate(CameraSettings(resize="1x1", camera_info="525 525 319.5 239.5", extrinsics="0 0 1 0 0 0"))


def test_a_state_folder_that_is_a_file(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(UsageError, match="state_dir"):
        validate(CameraSettings(flow="lossless", state_dir=str(tmp_path / "file")))
