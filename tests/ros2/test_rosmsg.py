"""visionmesh <-> ROS 2 message conversions (shared/rosmsg.py), checked against rosbags' own
decoding and OpenCV's colour conversions."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from shared import messages as m
from shared import rosmsg
from tests import samples
from tests.ros2.robot_run import boxes2d
from tests.samples import detections, person

STAMP = 1794873813091001820
JAZZY = get_typestore(Stores.ROS2_JAZZY)  # an independent store for the standard messages


def _image(enc: str, pixels: np.ndarray, step: int | None = None, bigendian: int = 0):
    h, w = pixels.shape[:2]
    row = pixels.reshape(h, -1).view(np.uint8)
    step = step or row.shape[1]
    padded = np.zeros((h, step), np.uint8)
    padded[:, : row.shape[1]] = row
    T = JAZZY.types
    header = T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=STAMP // 10**9, nanosec=STAMP % 10**9), frame_id="cam"
    )
    msg = T["sensor_msgs/msg/Image"](
        header=header, height=h, width=w, encoding=enc, is_bigendian=bigendian, step=step, data=padded.reshape(-1)
    )
    return JAZZY.deserialize_cdr(JAZZY.serialize_cdr(msg, "sensor_msgs/msg/Image"), "sensor_msgs/msg/Image")


@pytest.fixture(scope="module")
def bgr():
    rng = np.random.default_rng(1)
    return rng.integers(0, 256, (48, 64, 3), np.uint8)


@pytest.mark.parametrize(
    "enc,to",
    [("bgr8", None), ("rgb8", cv2.COLOR_BGR2RGB), ("bgra8", cv2.COLOR_BGR2BGRA), ("rgba8", cv2.COLOR_BGR2RGBA)],
)
@pytest.mark.parametrize("pad", [0, 8])
def test_colour_encodings(bgr, enc, to, pad):
    pixels = bgr if to is None else cv2.cvtColor(bgr, to)
    msg = _image(enc, pixels, pixels.shape[1] * pixels.shape[2] + pad)
    assert np.array_equal(rosmsg.bgr_from_image(msg), bgr)
    assert rosmsg.stamp_ns(msg) == STAMP


def test_mono_and_16_bit(bgr):
    gray = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
    expected = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)
    assert np.array_equal(rosmsg.bgr_from_image(_image("mono8", gray)), expected)
    wide = gray.astype(np.uint16) << 8 | 0x7F
    for bigendian, dtype in ((0, "<u2"), (1, ">u2")):
        out = rosmsg.bgr_from_image(_image("mono16", wide.astype(dtype), bigendian=bigendian))
        assert np.array_equal(out[:, :, 0], gray)
    depth = (gray.astype(np.uint16) * 4).astype("<u2")  # a depth image in mm: scaled to its maximum
    out = rosmsg.bgr_from_image(_image("16UC1", depth))
    assert out[:, :, 0].max() == 255
    assert np.array_equal(out[:, :, 0], (depth * (255.0 / depth.max())).astype(np.uint8))


@pytest.mark.parametrize(
    "enc,code",
    [
        ("yuv422", cv2.COLOR_YUV2BGR_UYVY),
        ("uyvy", cv2.COLOR_YUV2BGR_UYVY),
        ("yuv422_yuy2", cv2.COLOR_YUV2BGR_YUY2),
        ("yuyv", cv2.COLOR_YUV2BGR_YUY2),
    ],
)
def test_yuv422(enc, code):
    packed = np.random.default_rng(2).integers(0, 256, (48, 64, 2), np.uint8)
    assert np.array_equal(rosmsg.bgr_from_image(_image(enc, packed)), cv2.cvtColor(packed, code))


def test_compressed_jpeg_and_png(bgr):
    for ext in (".png", ".jpg"):
        _, buf = cv2.imencode(ext, bgr)
        T = JAZZY.types
        msg = T["sensor_msgs/msg/CompressedImage"](
            header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=1, nanosec=2), frame_id=""),
            format=ext[1:],
            data=buf.reshape(-1),
        )
        out = rosmsg.bgr_from_image(msg)
        assert np.array_equal(out, cv2.imdecode(buf, cv2.IMREAD_COLOR))


def test_bad_images_raise():
    with pytest.raises(rosmsg.ImageError):
        rosmsg.bgr_from_image(_image("32FC1", np.zeros((4, 4, 4), np.uint8)))
    msg = _image("bgr8", np.zeros((4, 4, 3), np.uint8))
    msg.height = 8
    with pytest.raises(rosmsg.ImageError):
        rosmsg.bgr_from_image(msg)


def test_image_msg_views_the_frame_and_serialises_with_one_copy(bgr):
    frame = m.Frame(
        camera_id="cam0", seq=1, stamp_ns=STAMP, width=64, height=48, encoding="bgr8", data=memoryview(bgr).cast("B")
    )
    msg = rosmsg.image_msg(frame, "cam0_optical_frame")
    assert np.shares_memory(msg.data, bgr)  # no copy building the message
    decoded = JAZZY.deserialize_cdr(rosmsg.serialize(msg), "sensor_msgs/msg/Image")
    assert (decoded.encoding, decoded.width, decoded.height, decoded.step) == ("bgr8", 64, 48, 192)
    assert decoded.header.frame_id == "cam0_optical_frame"
    assert decoded.header.stamp.sec * 10**9 + decoded.header.stamp.nanosec == STAMP
    assert np.array_equal(decoded.data.reshape(48, 64, 3), bgr)
    _, buf = cv2.imencode(".jpg", bgr)
    jpeg = m.Frame(
        camera_id="cam0", seq=1, stamp_ns=STAMP, width=64, height=48, encoding="jpeg", data=memoryview(buf.tobytes())
    )
    comp = JAZZY.deserialize_cdr(rosmsg.serialize(rosmsg.image_msg(jpeg)), "sensor_msgs/msg/CompressedImage")
    assert comp.format == "jpeg" and bytes(comp.data) == buf.tobytes()


def _results():
    bottle = m.Detection(class_id=39, label="bottle", score=0.5, box=[300, 100, 320, 160])
    dets = detections([person([10, 20, 110, 220], 0.9), bottle], seq=4, stamp_ns=STAMP, model="yolox")
    tracks = samples.tracks([samples.track(7, [10, 20, 110, 220], 0.8)], seq=4, stamp_ns=STAMP)
    return dets, tracks


def test_detections_and_tracks_as_detection2darray():
    dets, tracks = _results()
    name = "vision_msgs/msg/Detection2DArray"
    out = rosmsg.deserialize(rosmsg.serialize(rosmsg.detections_msg(dets, "cam0_optical_frame")), name)
    assert out.header.frame_id == "cam0_optical_frame"
    assert out.header.stamp.sec * 10**9 + out.header.stamp.nanosec == STAMP
    assert boxes2d(out) == [(60, 120, 100, 200, "person", 0.9, ""), (310, 130, 20, 60, "bottle", 0.5, "")]
    out = rosmsg.deserialize(rosmsg.serialize(rosmsg.tracks_msg(tracks, "f")), name)
    assert [d.id for d in out.detections] == ["7"]


def test_annotations_box_outlines_and_labels():
    dets, tracks = _results()
    name = "foxglove_msgs/msg/ImageAnnotations"
    out = rosmsg.deserialize(rosmsg.serialize(rosmsg.annotations_msg(tracks)), name)
    (box,), (label,) = out.points, out.texts
    assert box.type == 2  # LINE_LOOP
    assert [(p.x, p.y) for p in box.points] == [(10, 20), (110, 20), (110, 220), (10, 220)]
    assert box.timestamp.sec * 10**9 + box.timestamp.nanosec == STAMP
    assert label.text == "person 0.80 #7"
    out = rosmsg.deserialize(rosmsg.serialize(rosmsg.annotations_msg(dets)), name)
    assert [t.text for t in out.texts] == ["person 0.90", "bottle 0.50"]


def test_msgdef_is_the_ros2msg_schema():
    text = rosmsg.msgdef("vision_msgs/msg/Detection2DArray")
    assert text.startswith("std_msgs/Header header\nvision_msgs/Detection2D[] detections\n")
    assert "MSG: vision_msgs/BoundingBox2D" in text and "MSG: geometry_msgs/PoseWithCovariance" in text
