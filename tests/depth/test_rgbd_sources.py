"""RGB-D sources: a TUM-layout folder written here, the synthetic scene, and the settings."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from services.camera.rgbd_publish import parse_camera_info, parse_extrinsics
from services.sources.rgbd import TUM_INTRINSICS, RGBDSource, intrinsics_from
from services.sources.source import EndOfStream, open_source
from shared.settings import UsageError
from tests.depth.scene import CAMERAS, camera_pose, write_scene_json

T0 = 1305031102.175304


def _write_tum(root, n=5, missing=(3,), scale=5000):
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    rng = np.random.default_rng(0)
    truth = []
    for i in range(n):
        stamp = T0 + i / 30
        img = rng.integers(0, 255, (48, 64, 3), np.uint8)
        cv2.imwrite(str(root / "rgb" / f"{stamp:.6f}.png"), img)
        metres = rng.uniform(0.5, 4.0, (48, 64))
        raw = np.round(metres * scale).astype(np.uint16)
        raw[:4] = 0
        # A depth camera runs on its own clock: 8 ms off; and it dropped the ``missing`` ones.
        if i not in missing:
            cv2.imwrite(str(root / "depth" / f"{stamp + 0.008:.6f}.png"), raw)
        truth.append((img, raw))
    (root / "rgb.txt").write_text("# timestamp filename\n")  # TUM's lists may be there; unused
    return truth


@pytest.mark.parametrize("spec_form", ["auto", "tum:"])
def test_tum_folder_is_a_source_with_depth_and_intrinsics(tmp_path, spec_form):
    truth = _write_tum(tmp_path / "seq")
    src = open_source(("tum:" if spec_form == "tum:" else "") + str(tmp_path / "seq"))
    assert isinstance(src, RGBDSource) and src.info.frame_count == 5
    assert src.info.fps == pytest.approx(30, rel=0.01)
    assert src.camera_info.fx == TUM_INTRINSICS["fx"] * 64 / 640  # the ROS default, scaled
    assert src.misses == {"misaligned": 1}
    for i, (img, raw) in enumerate(truth):
        assert np.array_equal(src.read(), img)
        if i == 3:
            assert src.depth is None
        else:
            assert src.depth.dtype == np.uint16
            assert np.abs(src.depth.astype(int) - np.round(raw / 5).astype(int)).max() <= 1  # mm
    with pytest.raises(EndOfStream):
        src.read()
    src.seek(0)
    assert np.array_equal(src.read(), truth[0][0])


def test_tum_folder_with_its_own_calibration_and_scale(tmp_path):
    truth = _write_tum(tmp_path, n=2, missing=(), scale=1000)
    (tmp_path / "camera_info.json").write_text(
        json.dumps(
            {
                "depth_scale": 1000,
                "width": 64,
                "height": 48,
                "fx": 60.0,
                "fy": 61.0,
                "cx": 31.5,
                "cy": 23.5,
                "d": [0.1, -0.02, 0, 0, 0],
            }
        )
    )
    src = open_source(str(tmp_path))
    src.read()
    assert np.array_equal(src.depth, truth[0][1])
    assert (src.camera_info.fx, src.camera_info.distortion_model) == (60.0, "plumb_bob")


def test_synthetic_rgbd_default_and_scene_file(tmp_path, shared_data):
    src = open_source("synthetic-rgbd:320x240")
    img = src.read()
    assert img.shape == (240, 320, 3) and src.depth.shape == (240, 320) and src.depth.dtype == np.uint16
    assert src.stamp_ns > 0 and src.camera_info.width == 320 and src.info.kind == "synthetic"
    path = write_scene_json(tmp_path / "scene.json", shared_data / "images", "camB")
    src = open_source(f"synthetic-rgbd:{path}")
    src.read()
    assert len(src.truth) == 3 and src.transform.as_list() == pytest.approx(camera_pose("camB").as_list())
    assert src.camera_info.distortion_model == "plumb_bob"


@pytest.mark.parametrize(
    "spec, match",
    [
        ("tum:/nonexistent/x", "needs rgb/ and depth/"),
        ("synthetic-rgbd:axb", "bad synthetic-rgbd size"),
        ("synthetic-rgbd:/nonexistent/scene.json", "invalid scene"),
    ],
)
def test_bad_rgbd_specs_are_usage_errors(spec, match):
    with pytest.raises(UsageError, match=match):
        open_source(spec)


def test_camera_info_and_extrinsics_settings():
    assert parse_camera_info("") is None
    assert parse_camera_info("500 501 320 240") == {"fx": 500, "fy": 501, "cx": 320, "cy": 240, "d": []}
    table = parse_camera_info('{"fx": 1, "fy": 1, "cx": 0, "cy": 0, "d": [0.1, 0, 0, 0, 0, 0, 0, 0]}')
    assert intrinsics_from(table, 64, 48).distortion_model == "rational_polynomial"
    assert intrinsics_from({"fx": 100, "fy": 100, "cx": 49.5, "cy": 49.5, "width": 100, "height": 100}, 50, 50).fx == 50
    for bad in ("1 2 3", "{not json", "a b c d"):
        with pytest.raises(UsageError, match="camera_info"):
            parse_camera_info(bad)
    assert parse_extrinsics("", "base_link", "x") is None
    pose = parse_extrinsics("1 2 3 0 0 0", "odom", "cam_optical_frame")
    assert pose.parent_frame == "odom" and pose.as_list() == [1, 2, 3, 0, 0, 0, 1]
    with pytest.raises(UsageError, match="extrinsics"):
        parse_extrinsics("1 2", "odom", "c")
    assert set(CAMERAS) == {"camA", "camB"}
