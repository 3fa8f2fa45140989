"""shared/geometry.py against independent references: OpenCV's projection, scipy's rotations,
and a rendered scene whose 3D truth the test chose."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from shared.geometry import (
    Intrinsics,
    StaticTransform,
    back_project,
    box_depths,
    localize,
    quaternion_from_rpy,
    rotation_matrix,
    undistort,
)
from tests.depth.scene import CAMERAS, INTRINSICS, camera_pose, camera_rotation, scene

RATIONAL = Intrinsics(
    800, 600, 610.0, 612.0, 401.0, 297.0, "rational_polynomial", (0.3, -0.1, 0.001, -0.002, 0.02, 0.6, -0.15, 0.05)
)


@pytest.mark.parametrize("intr", [INTRINSICS, RATIONAL, Intrinsics(640, 480, 500, 500, 320, 240)])
def test_undistort_inverts_opencv_projection(intr):
    rng = np.random.default_rng(1)
    pts = np.column_stack((rng.uniform(-1.5, 1.5, 200), rng.uniform(-1.0, 1.0, 200), rng.uniform(1, 8, 200)))
    dist = intr.coefficients if intr.coefficients.size else None
    uv, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), intr.matrix, dist)
    norm = undistort(uv.reshape(-1, 2), intr)
    assert np.abs(norm - pts[:, :2] / pts[:, 2:]).max() * intr.fx < 0.01  # pixels


def test_back_project_centre_and_metric_size():
    intr = Intrinsics(640, 480, 500.0, 500.0, 320.0, 240.0)
    # A 0.5 m x 1.8 m object centred at (0.4, -0.2, 3.0): its box in pixels.
    x, y, z, w, h = 0.4, -0.2, 3.0, 0.5, 1.8
    box = [
        500 * (x - w / 2) / z + 320,
        500 * (y - h / 2) / z + 240,
        500 * (x + w / 2) / z + 320,
        500 * (y + h / 2) / z + 240,
    ]
    centre, size = back_project(np.array([box]), np.array([z]), intr)
    assert centre[0] == pytest.approx([x, y, z], abs=1e-9)
    assert size[0] == pytest.approx([w, h], abs=1e-9)


@pytest.mark.parametrize("rpy", [(0.0, 0.0, 0.0), (0.1, -0.4, 1.2), (math.pi / 2, 0.3, -2.5), (-1.0, 1.4, 3.0)])
def test_rpy_and_quaternion_match_scipy(rpy):
    q = quaternion_from_rpy(*rpy)
    ref = Rotation.from_euler("xyz", rpy)  # extrinsic X, Y, Z: R = Rz Ry Rx, as URDF and tf2
    assert np.abs(rotation_matrix(q) - ref.as_matrix()).max() < 1e-12
    t = StaticTransform.parse("0.5 -1 2 " + " ".join(map(str, rpy[::-1])))  # tf2's order: yaw pitch roll
    pts = np.random.default_rng(2).normal(size=(10, 3))
    assert np.abs(t.apply(pts) - (ref.apply(pts) + [0.5, -1, 2])).max() < 1e-12


def test_quaternion_form_is_normalised_and_matches_scipy():
    q = np.array([0.3, -0.2, 0.8, 0.4])
    t = StaticTransform.parse("1 2 3 " + " ".join(map(str, q * 3)), "odom", "cam_optical_frame")
    ref = Rotation.from_quat(q)  # scipy normalises too
    assert np.abs(t.matrix - ref.as_matrix()).max() < 1e-12
    assert (t.parent_frame, t.child_frame) == ("odom", "cam_optical_frame")
    assert t.as_list()[:3] == [1.0, 2.0, 3.0] and math.isclose(np.linalg.norm(t.as_list()[3:]), 1.0)


@pytest.mark.parametrize("bad", ["1 2 3", "1 2 3 4 5 6 7 8", "a b c d e f", "0 0 0 0 0 0 0"])
def test_bad_transforms_say_why(bad):
    with pytest.raises(ValueError, match="transform"):
        StaticTransform.parse(bad)


def test_camera_poses_of_the_scene_look_where_scipy_says():
    for name, (position, yaw) in CAMERAS.items():
        pose = camera_pose(name)
        forward = pose.apply(np.array([[0.0, 0.0, 1.0]]))[0] - position  # the optical axis
        yaw_rad = math.radians(yaw)
        assert forward == pytest.approx([math.cos(yaw_rad), math.sin(yaw_rad), 0], abs=1e-9)
        assert np.abs(pose.matrix - camera_rotation(yaw).as_matrix()).max() < 1e-12


def test_box_depth_is_robust_to_holes_noise_outliers_and_range():
    rng = np.random.default_rng(3)
    depth = np.full((200, 300), 2500, np.uint16)  # 2.5 m
    depth = (depth * (1 + rng.normal(0, 0.01, depth.shape))).astype(np.uint16)
    depth[rng.random(depth.shape) < 0.3] = 0  # holes
    depth[rng.random(depth.shape) < 0.1] = 60000  # beyond max_m
    depth[50:60, 100:200] = 900  # something in front, 10 % of the box
    boxes = np.array([[50, 20, 250, 180], [0, 0, 300, 200]])
    z, conf = box_depths(depth, boxes, scale_m=0.001)
    assert z == pytest.approx([2.5, 2.5], abs=0.02)
    assert np.all((conf > 0.3) & (conf < 0.9))
    as_float = depth.astype(np.float32) / 1000
    as_float[depth == 0] = np.nan
    z_float, _ = box_depths(as_float, boxes)
    assert z_float == pytest.approx(z, abs=1e-6)


def test_no_valid_depth_gives_nan_and_zero_confidence():
    boxes = np.array([[10, 10, 50, 50]])
    for depth in (np.zeros((64, 64), np.uint16), np.full((64, 64), np.nan, np.float32)):
        z, conf = box_depths(depth, boxes, scale_m=0.001 if depth.dtype == np.uint16 else 1.0)
        assert math.isnan(z[0]) and conf[0] == 0
    loc = localize(boxes, np.zeros((64, 64), np.uint16), INTRINSICS.scaled(64, 64), scale_m=0.001)
    assert not loc.valid[0] and np.isnan(loc.position_m[0]).all()
    assert localize(np.zeros((0, 4)), np.zeros((64, 64), np.uint16), INTRINSICS).position_m.shape == (0, 3)


@pytest.mark.parametrize("camera", sorted(CAMERAS))
def test_rendered_people_are_found_within_2_percent_of_range_or_3_cm(shared_data, camera):
    """Ground truth: where the scene put each person. Boxes: the outline of each billboard as the
    lens images it (cv2.projectPoints), as a detector would box it."""
    world = scene(shared_data / "images", camera, noise=0.01, holes=0.1)
    for t_s, index in ((0.0, 0), (1.0, 1)):
        image, depth, truth = world.render(t_s, index)
        assert len(truth) == 3 and image.shape == (480, 640, 3) and depth.dtype == np.uint16
        assert (depth == 0).mean() > 0.05  # holes are there
        loc = localize(np.array([t.box for t in truth]), depth, world.intrinsics, scale_m=0.001, transform=world.pose)
        assert loc.frame == "base_link" and loc.valid.all()
        for t, position, size in zip(truth, loc.position_m, loc.size_m):
            error = np.linalg.norm(position - t.position_base)
            assert error <= max(0.02 * np.linalg.norm(t.position_optical), 0.03), (t.index, error)
            assert size == pytest.approx(t.size_m, rel=0.05)


def test_intrinsics_scale_with_the_image_and_reject_nonsense():
    half = INTRINSICS.scaled(320, 240)
    assert (half.fx, half.cx, half.cy) == (262.5, 159.5, 119.5)
    with pytest.raises(ValueError):
        Intrinsics(640, 480, 500, 500, 320, 240, "fisheye_magic")
    with pytest.raises(ValueError):
        Intrinsics(640, 480, 0, 500, 320, 240)


@pytest.mark.parametrize(
    "field, value",
    [
        ("fx", 1e-320),  # the forged CameraInfo of issue 26: every position came out infinite
        ("fx", float("nan")),
        ("fy", float("inf")),
        ("fy", 1e9),
        ("cx", 1e7),
        ("cy", float("nan")),
        ("d", (1e9, 0.0, 0.0, 0.0, 0.0)),
        ("d", (float("nan"), 0.0, 0.0, 0.0, 0.0)),
    ],
)
def test_intrinsics_that_no_camera_has_are_refused(field, value):
    fields = dict(width=640, height=480, fx=525.0, fy=525.0, cx=319.5, cy=239.5, distortion_model="plumb_bob")
    fields[field] = value
    with pytest.raises(ValueError, match="focal length|finite|principal point|distortion|must be > 0"):
        Intrinsics(**fields)


def test_plausible_extremes_are_taken():
    Intrinsics(16, 16, 0.5, 0.5, 7.5, 7.5)  # a fisheye-like 172 degrees on a tiny image
    Intrinsics(4096, 3072, 40000.0, 40000.0, 2047.5, 1535.5)  # a long telephoto


@pytest.mark.parametrize("translation", [(1e7, 0.0, 0.0), (0.0, float("inf"), 0.0)])
def test_a_transform_off_the_map_is_refused(translation):
    with pytest.raises(ValueError, match="transform"):
        StaticTransform(translation, (0.0, 0.0, 0.0, 1.0))
    with pytest.raises(ValueError, match="transform"):
        StaticTransform((0.0, 0.0, 0.0), (1e-9, 0.0, 0.0, 0.0))


@pytest.mark.parametrize("scale", [float("nan"), float("inf"), 0.0, -0.001])
def test_a_depth_scale_that_is_not_physical_is_refused(scale):
    depth = np.full((48, 64), 1000, np.uint16)
    with pytest.raises(ValueError, match="depth scale"):
        localize(np.array([[10.0, 10.0, 30.0, 40.0]]), depth, Intrinsics(64, 48, 50.0, 50.0, 32.0, 24.0), scale_m=scale)


def test_localized_rows_are_finite_or_not_valid():
    depth = np.full((48, 64), 2.0, np.float32)
    depth[:, 32:] = np.inf  # no reading there: not valid, never an infinite position
    boxes = np.array([[2.0, 2.0, 20.0, 40.0], [40.0, 2.0, 60.0, 40.0]])
    loc = localize(boxes, depth, Intrinsics(64, 48, 50.0, 50.0, 32.0, 24.0))
    assert loc.valid.tolist() == [True, False]
    assert np.isfinite(loc.position_m[loc.valid]).all() and np.isfinite(loc.size_m[loc.valid]).all()
