"""Static transforms exactly as tf2 takes them: ``static_transform_publisher``'s positional
``x y z yaw pitch roll`` and ``x y z qx qy qz qw``, against scipy and against transforms
written out by hand from tf2's documentation ("yaw is rotation about Z, pitch about Y, roll
about X", the child frame's pose in the parent frame)."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from services.detector.localize import parse_extrinsics
from services.detector.service import DetectorSettings
from shared.geometry import TRANSFORM_FORMS, StaticTransform

ANGLES = [(0.0, 0.0, 0.0), (1.2, -0.4, 0.1), (-2.5, 0.3, math.pi / 2), (3.0, 1.4, -1.0)]  # yaw, pitch, roll


@pytest.mark.parametrize("yaw, pitch, roll", ANGLES)
def test_yaw_pitch_roll_form_matches_scipy(yaw, pitch, roll):
    t = StaticTransform.parse(f"0.5 -1 2 {yaw!r} {pitch!r} {roll!r}")
    # tf2 builds it with setRPY(roll, pitch, yaw): about the fixed X, then Y, then Z, which is
    # intrinsic Z-Y'-X'' (yaw, then pitch, then roll about the turned axes).
    ref = Rotation.from_euler("ZYX", [yaw, pitch, roll])
    assert np.abs(t.matrix - ref.as_matrix()).max() < 1e-12
    assert np.abs(t.matrix - Rotation.from_euler("xyz", [roll, pitch, yaw]).as_matrix()).max() < 1e-12
    pts = np.random.default_rng(4).normal(size=(12, 3))
    assert np.abs(t.apply(pts) - (ref.apply(pts) + [0.5, -1, 2])).max() < 1e-12


@pytest.mark.parametrize("yaw, pitch, roll", ANGLES)
def test_quaternion_form_matches_scipy_and_the_same_pose_in_angles(yaw, pitch, roll):
    q = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_quat()  # x, y, z, w
    t = StaticTransform.parse("1 2 3 " + " ".join(repr(float(v)) for v in q))
    angles = StaticTransform.parse(f"1 2 3 {yaw!r} {pitch!r} {roll!r}")
    assert np.abs(t.matrix - Rotation.from_quat(q).as_matrix()).max() < 1e-12
    assert np.abs(t.matrix - angles.matrix).max() < 1e-12 and t.translation == (1.0, 2.0, 3.0)


def test_a_yaw_written_by_hand():
    # static_transform_publisher 1 2 3 1.5707963267948966 0 0 base_link child: the child is
    # turned 90 degrees about Z: its x axis is the parent's y, its y the parent's -x.
    t = StaticTransform.parse(f"1 2 3 {math.pi / 2!r} 0 0")
    by_hand = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    assert np.abs(t.matrix - by_hand).max() < 1e-12
    assert t.apply(np.array([[1.0, 0.0, 0.0]]))[0] == pytest.approx([1.0, 3.0, 3.0])
    # The same numbers read as roll-pitch-yaw would have turned about X: not what tf2 does.
    assert np.abs(t.matrix - Rotation.from_euler("x", math.pi / 2).as_matrix()).max() > 0.5


def test_the_optical_frame_as_tf2_users_write_it():
    # The usual camera mount: static_transform_publisher 0.1 0 1.2 -1.5708 0 -1.5708 base_link
    # camera_optical_frame, and its quaternion form (-0.5, 0.5, -0.5, 0.5). By hand, from REP 103:
    # optical z (forward) is base x, optical x (right) is base -y, optical y (down) is base -z.
    by_hand = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    angles = StaticTransform.parse(f"0.1 0 1.2 {-math.pi / 2!r} 0 {-math.pi / 2!r}")
    quaternion = StaticTransform.parse("0.1, 0, 1.2, -0.5, 0.5, -0.5, 0.5")
    for t in (angles, quaternion):
        assert np.abs(t.matrix - by_hand).max() < 1e-12
        assert t.apply(np.array([[0.0, 0.0, 2.0]]))[0] == pytest.approx([2.1, 0.0, 1.2])


def test_detector_flag_takes_both_forms_and_its_help_names_the_order():
    parsed = parse_extrinsics(["camA=0.1 0 1.2 -1.5707963267948966 0 -1.5707963267948966", "0 0 0 0 0 0 1"], "odom")
    assert set(parsed) == {"camA", "*"} and parsed["camA"].parent_frame == "odom"
    assert parsed["camA"].child_frame == "camA_optical_frame"
    assert parsed["camA"].apply(np.array([[0.0, 0.0, 1.0]]))[0] == pytest.approx([1.1, 0.0, 1.2])
    schema = msgspec.json.schema(DetectorSettings)
    props = schema.get("properties") or schema["$defs"]["DetectorSettings"]["properties"]
    assert (
        "'CAM=x y z yaw pitch roll' (radians), in tf2 static_transform_publisher" in props["extrinsics"]["description"]
    )
    assert "yaw pitch roll" in TRANSFORM_FORMS
