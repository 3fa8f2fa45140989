"""The ROS 2 CDR validation boundary alone (services/sources/ros2_cdr.py): every generated
payload is either a valid image of the size it declares or Rejected with the reason it was built
to have, and random damage to a valid payload never raises anything else."""

from __future__ import annotations

import struct

import cv2
import numpy as np
import pytest

from services.sources import ros2_cdr
from services.sources.rejects import Rejected
from shared import rosmsg
from tests.camera.cdr_cases import extreme, malformed, tiny
from tests.ros2.stand_in import TS, image_payload, ros_header

IMAGE = "sensor_msgs/msg/Image"


def outcome(payload: bytes, typename: str = IMAGE):
    try:
        img, _ = ros2_cdr.image(payload, typename)
    except Rejected as exc:
        assert exc.counter == f"rejected.ros2.{exc.reason}"
        return exc.reason
    return img


CASES = malformed() + extreme()


@pytest.mark.parametrize(("name", "payload", "reason"), CASES, ids=[name for name, _, _ in CASES])
def test_each_generated_payload_gets_its_reason(name, payload, reason):
    got = outcome(payload)
    if reason is None:
        msg = TS.deserialize_cdr(payload, IMAGE)  # the independent decoder: the size it declares
        assert isinstance(got, np.ndarray) and got.shape == (msg.height, msg.width, 3), name
    else:
        assert got == reason, name


def test_the_issue_has_fifteen_malformed_payloads():
    assert len(malformed()) == 15


def test_random_damage_is_an_image_or_a_rejection():
    rng = np.random.default_rng(26)
    good = image_payload(tiny(8, 6))
    for _ in range(3000):
        buf = bytearray(good)
        for _ in range(int(rng.integers(1, 6))):  # a few bytes anywhere, header and lengths included
            buf[int(rng.integers(0, len(buf)))] = int(rng.integers(0, 256))
        if rng.random() < 0.3:
            buf = buf[: int(rng.integers(0, len(buf)))]
        got = outcome(bytes(buf))
        assert isinstance(got, (str, np.ndarray))
        if isinstance(got, np.ndarray):
            assert got.ndim == 3 and got.shape[2] == 3 and got.shape[0] * got.shape[1] <= ros2_cdr.MAX_PIXELS


def test_an_oversized_payload_is_refused_before_decoding():
    assert outcome(b"\x00\x01\x00\x00" + bytes(ros2_cdr.MAX_CDR_BYTES)) == "too_large"


def _compressed(data: bytes, fmt: str = "jpeg") -> bytes:
    T = TS.types
    msg = T["sensor_msgs/msg/CompressedImage"](
        header=ros_header(1, "c"), format=fmt, data=np.frombuffer(data, np.uint8)
    )
    return bytes(TS.serialize_cdr(msg, rosmsg.COMPRESSED_IMAGE))


def test_compressed_images_declaring_too_much_or_nothing():
    ok, jpeg = cv2.imencode(".jpg", tiny(16, 8))
    jpeg = bytearray(jpeg.tobytes())
    assert outcome(_compressed(bytes(jpeg)), rosmsg.COMPRESSED_IMAGE).shape == (8, 16, 3)
    sof = next(i for i in range(2, len(jpeg) - 1) if jpeg[i] == 0xFF and jpeg[i + 1] in (0xC0, 0xC2))
    jpeg[sof + 5 : sof + 9] = struct.pack(">HH", 65535, 65535)  # a JPEG bomb's header
    assert outcome(_compressed(bytes(jpeg)), rosmsg.COMPRESSED_IMAGE) == "too_large"
    png = b"\x89PNG\r\n\x1a\n" + struct.pack(">I", 13) + b"IHDR" + struct.pack(">II", 100000, 100000) + bytes(5)
    assert outcome(_compressed(png, "png"), rosmsg.COMPRESSED_IMAGE) == "too_large"
    assert outcome(_compressed(b"not an image", "jpeg"), rosmsg.COMPRESSED_IMAGE) == "undecodable"
    assert outcome(_compressed(bytes(jpeg[:40]) + bytes(200)), rosmsg.COMPRESSED_IMAGE) in ("too_large", "undecodable")


def _depth(encoding: str, data: np.ndarray, w: int = 4, h: int = 4, step: int | None = None) -> bytes:
    raw = data.reshape(-1).view(np.uint8)
    return image_payload(tiny(w, h), encoding=encoding, step=step if step is not None else w * data.itemsize, data=raw)


def test_depth_images():
    mm = np.full((4, 4), 1500, np.uint16)
    depth, stamp = ros2_cdr.depth_image(_depth("16UC1", mm))
    assert depth.dtype == np.uint16 and (depth == 1500).all() and stamp > 0
    metres = np.array([np.nan, np.inf, -np.inf, 2.0] * 4, np.float32)
    depth, _ = ros2_cdr.depth_image(_depth("32FC1", metres))
    assert np.isfinite(depth).all() and depth.reshape(-1)[3] == 2.0  # no reading is 0, not NaN
    for payload, reason in [
        (_depth("bgr8", mm), "encoding"),
        (_depth("16UC1", mm, step=1), "size"),
        (_depth("16UC1", mm, w=ros2_cdr.MAX_SIDE + 1), "too_large"),
        (b"\x00\x01\x00\x00\x01", "undecodable"),
    ]:
        with pytest.raises(Rejected) as err:
            ros2_cdr.depth_image(payload)
        assert err.value.reason == reason


def _info(**fields) -> bytes:
    T = TS.types
    fx, fy, cx, cy = fields.pop("fx", 500.0), fields.pop("fy", 500.0), fields.pop("cx", 320.0), fields.pop("cy", 240.0)
    roi = T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    values = {
        "header": ros_header(1, "c"),
        "height": 480,
        "width": 640,
        "distortion_model": "plumb_bob",
        "d": np.zeros(5),
        "k": np.array([fx, 0, cx, 0, fy, cy, 0, 0, 1], float),
        "r": np.eye(3).reshape(-1),
        "p": np.zeros(12),
        "binning_x": 0,
        "binning_y": 0,
        "roi": roi,
        **fields,
    }
    return bytes(TS.serialize_cdr(T[rosmsg.CAMERA_INFO](**values), rosmsg.CAMERA_INFO))


@pytest.mark.parametrize(
    "fields",
    [
        {"fx": 1e-320},
        {"fy": float("inf")},
        {"fx": float("nan")},
        {"fx": 0.0},
        {"fx": -500.0},
        {"fx": 1e300},
        {"cx": float("nan")},
        {"cy": 1e300},
        {"d": np.array([float("inf"), 0, 0, 0, 0])},
        {"distortion_model": "equidistant"},
        {"width": 2**31},
    ],
    ids=str,
)
def test_camera_info_that_is_not_physically_possible(fields):
    with pytest.raises(Rejected) as err:
        ros2_cdr.camera_info(_info(**fields))
    assert err.value.reason in ("camera_info", "undecodable")


def test_a_real_camera_info_passes():
    intr = ros2_cdr.camera_info(_info())
    assert (intr.fx, intr.fy, intr.cx, intr.cy, intr.width, intr.height) == (500.0, 500.0, 320.0, 240.0, 640, 480)


def test_stamp_of_a_header():
    assert ros2_cdr.stamp_of(image_payload(tiny(), stamp=1_600_000_000_123_456_789)) == 1_600_000_000_123_456_789
    for payload in (b"", b"\x00\x01\x00\x00\x01\x00", image_payload(tiny())[:4] + struct.pack("<iI", -5, 0)):
        with pytest.raises(Rejected):
            ros2_cdr.stamp_of(payload)
