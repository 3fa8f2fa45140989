"""The 3D conversions of shared/rosmsg.py, decoded by an independent rosbags store, and the
bridge's choice of frame and box orientation (services/ros2/spatial.py)."""

from __future__ import annotations

import numpy as np
import pytest
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from scipy.spatial.transform import Rotation

from services.ros2.spatial import box_frame, transform_of
from services.sources.ros2_topic import parse_spec
from shared import messages as m
from shared import rosmsg
from shared.geometry import Intrinsics, StaticTransform
from shared.settings import UsageError
from tests.ros2.stand_in import VISION_MSGS
from tests.ros2.test_rosmsg import STAMP, _image
from tests.samples import detections, person

JAZZY = get_typestore(Stores.ROS2_JAZZY)
JAZZY.register({k: v for name, text in VISION_MSGS.items() for k, v in get_types_from_msg(text, name).items()})
Q = tuple(Rotation.from_euler("xyz", [-90, 0, -90], degrees=True).as_quat())  # optical -> base_link


def _detection(position=None, **kw):
    return person([10.0, 20.0, 30.0, 60.0], 0.9, position_m=position, size_m=[0.5, 1.7] if position else None, **kw)


def _dets(*objects):
    return detections(objects, seq=1, stamp_ns=STAMP, model="yolox")


def _info(**kw):
    values = {
        "camera_id": "cam0",
        "stamp_ns": STAMP,
        "width": 640,
        "height": 480,
        "fx": 525.0,
        "fy": 526.0,
        "cx": 319.5,
        "cy": 239.5,
        "distortion_model": "plumb_bob",
        "d": [-0.18, 0.04, 0.001, 0.0, 0.0],
        "frame_id": "cam0_optical_frame",
        "base_frame_id": "base_link",
        "base_from_optical": [0.1, 0.2, 1.2, *Q],
    }
    return m.CameraInfo(**{**values, **kw})


def test_detection3d_array_has_the_located_objects_only():
    dets = _dets(_detection([4.0, 0.9, 0.85], position_frame="base_link"), _detection())
    frame, orientation = box_frame(dets, _info(), "cam0_optical_frame")
    assert frame == "base_link" and orientation == pytest.approx(Q)
    buf = rosmsg.serialize(rosmsg.detections3d_msg(dets, frame, orientation))
    msg = JAZZY.deserialize_cdr(bytes(buf), "vision_msgs/msg/Detection3DArray")
    assert msg.header.frame_id == "base_link" and msg.header.stamp.nanosec == STAMP % 10**9
    (d,) = msg.detections
    c, s = d.bbox.center, d.bbox.size
    assert (c.position.x, c.position.y, c.position.z) == (4.0, 0.9, 0.85)
    assert (c.orientation.x, c.orientation.y, c.orientation.z, c.orientation.w) == pytest.approx(Q)
    assert (s.x, s.y, s.z) == (0.5, 1.7, 0.0)
    assert d.results[0].hypothesis.class_id == "person" and d.results[0].hypothesis.score == 0.9
    assert d.id == ""


def test_positions_in_the_optical_frame_get_an_upright_box():
    dets = _dets(_detection([0.1, 0.2, 3.0], position_frame="cam0_optical_frame"))
    assert box_frame(dets, _info(base_frame_id="", base_from_optical=[]), "x") == (
        "x",  # the CameraInfo's name for the optical frame is renamed to ours (services/ros2/frames.py)
        (0.0, 0.0, 0.0, 1.0),
    )
    assert box_frame(_dets(), _info(), "x")[0] == "base_link"  # no object: the camera's base frame


def test_tf_message_and_transform_of_camera_info():
    tr = transform_of(_info())
    assert (tr.parent_frame, tr.child_frame) == ("base_link", "cam0_optical_frame")
    assert transform_of(_info(base_frame_id="")) is None
    assert transform_of(_info(base_frame_id="cam0_optical_frame")) is None  # tf2 rejects self-transforms
    other = StaticTransform((1.0, 0.0, 0.0), (0, 0, 0, 1), "base_link", "cam1_optical_frame")
    msg = JAZZY.deserialize_cdr(
        bytes(rosmsg.serialize(rosmsg.tf_message([tr, other], STAMP))), "tf2_msgs/msg/TFMessage"
    )
    assert [(t.header.frame_id, t.child_frame_id) for t in msg.transforms] == [
        ("base_link", "cam0_optical_frame"),
        ("base_link", "cam1_optical_frame"),
    ]
    t = msg.transforms[0].transform
    assert (t.translation.x, t.translation.y, t.translation.z) == (0.1, 0.2, 1.2)
    assert (t.rotation.x, t.rotation.y, t.rotation.z, t.rotation.w) == pytest.approx(Q)


@pytest.mark.parametrize("model,d", [("plumb_bob", [-0.18, 0.04, 0.001, 0.0, 0.0]), ("none", [])])
def test_camera_info_round_trip(model, d):
    info = _info(distortion_model=model, d=d)
    msg = JAZZY.deserialize_cdr(
        bytes(rosmsg.serialize(rosmsg.camera_info_msg(info, "cam0_optical_frame"))), "sensor_msgs/msg/CameraInfo"
    )
    assert list(msg.k) == [525.0, 0, 319.5, 0, 526.0, 239.5, 0, 0, 1]
    assert list(msg.p) == [525.0, 0, 319.5, 0, 0, 526.0, 239.5, 0, 0, 0, 1, 0]
    assert msg.distortion_model == "plumb_bob" and len(msg.d) == 5 and msg.header.frame_id == "cam0_optical_frame"
    intr = rosmsg.intrinsics_of(msg)
    want = Intrinsics(640, 480, 525.0, 526.0, 319.5, 239.5, "plumb_bob", tuple(d + [0.0] * (5 - len(d))))
    assert intr == want


def test_camera_info_of_an_unsupported_model_is_a_value_error():
    msg = rosmsg.camera_info_msg(_info(), "f")
    msg.distortion_model = "equidistant"
    with pytest.raises(ValueError, match="equidistant"):
        rosmsg.intrinsics_of(msg)


@pytest.mark.parametrize("enc,dtype", [("16UC1", "<u2"), ("32FC1", "<f4"), ("16UC1", ">u2")])
@pytest.mark.parametrize("pad", [0, 6])
def test_depth_images(enc, dtype, pad):
    rng = np.random.default_rng(3)
    depth = rng.integers(0, 8000, (12, 16)).astype(dtype)
    msg = _image(enc, depth, step=16 * depth.itemsize + pad, bigendian=int(dtype[0] == ">"))
    out = rosmsg.depth_from_image(msg)
    assert out.shape == (12, 16) and out.dtype.isnative and np.array_equal(out, depth)
    assert rosmsg.cdr_stamp_ns(bytes(JAZZY.serialize_cdr(msg, "sensor_msgs/msg/Image"))) == STAMP


def test_depth_image_errors():
    with pytest.raises(rosmsg.ImageError, match="bgr8"):
        rosmsg.depth_from_image(_image("bgr8", np.zeros((4, 4, 3), np.uint8)))


def test_spec_depth_and_camera_info_topics():
    spec = parse_spec(
        "ros2:/camera/color/image_raw?depth=/camera/aligned_depth_to_color/image_raw"
        "&camera_info=camera/color/camera_info"
    )
    assert spec.depth == "/camera/aligned_depth_to_color/image_raw"
    assert spec.camera_info == "/camera/color/camera_info"
    assert parse_spec("ros2:/c").depth == ""
    with pytest.raises(UsageError):
        parse_spec("ros2:/c?depth=/0bad")
