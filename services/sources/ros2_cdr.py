"""The one validation boundary of ROS 2 CDR input: images, depth images and camera_info.

Everything the ``ros2:`` source takes off the robot goes through here before it is used. A
payload is refused with ``Rejected("ros2", reason, ...)`` when it is:

- ``too_large``: a payload over ``MAX_CDR_BYTES``, or an image over ``shared.frames.MAX_PIXELS``
  (raw size fields, or the size a JPEG/PNG header declares: checked before decoding);
- ``undecodable``: not CDR of the type (rosbags' ``SerdeError``), or compressed data that does
  not decode;
- ``encoding``: an Image encoding we cannot convert;
- ``size``: width, height and step that do not fit the data (or are zero);
- ``stamp``: a header stamp that is not a time (negative seconds, nanoseconds over 1e9);
- ``camera_info``: intrinsics that are not finite or physically possible (focal lengths out of
  ``FOCAL_RANGE_PX``, a principal point not finite, an unknown distortion model).

Recorded ROS 2 messages (MCAP, bags) are checked here too, with ``edge="mcap"``.

Pure: no Zenoh, no I/O. The work per payload is bounded by its size (one decode at most).
"""

from __future__ import annotations

import struct

import cv2
import numpy as np

from services.sources.physical import MAX_SIDE, checked_intrinsics
from services.sources.rejects import Rejected
from shared import rosmsg
from shared.frames import MAX_PIXELS, jpeg_dimensions
from shared.geometry import Intrinsics

EDGE = "ros2"
MAX_CDR_BYTES = MAX_PIXELS * 4 + 65536
"""The largest image we take (bgra8 at MAX_PIXELS) and room for its header."""
DEPTH_ENCODINGS = ("16UC1", "mono16", "32FC1")
_DECODE_ERRORS = (ValueError, IndexError, KeyError, struct.error, UnicodeDecodeError, OverflowError)
"""What rosbags raises besides SerdeError (an Exception, caught as one below) on a bad buffer."""


def _deserialize(payload, typename: str, distro: str, edge: str):
    if len(payload) > MAX_CDR_BYTES:
        raise Rejected(edge, "too_large", f"{len(payload)}-byte payload over the {MAX_CDR_BYTES}-byte limit")
    try:
        return rosmsg.deserialize(payload, typename, distro=distro)
    except Exception as exc:  # noqa: BLE001  SerdeError is a bare Exception; nothing else is decoded here
        raise Rejected(edge, "undecodable", f"{typename}: {exc}") from None


def checked_stamp(msg, edge: str = EDGE) -> int:
    """The header stamp (ns since the epoch), or Rejected when it is not a time."""
    stamp = msg.header.stamp
    if stamp.sec < 0 or not 0 <= stamp.nanosec < 1_000_000_000:
        raise Rejected(edge, "stamp", f"header stamp {stamp.sec} s {stamp.nanosec} ns is not a time")
    return rosmsg.stamp_ns(msg)


def _check_raw_size(msg, depth: bool, edge: str) -> None:
    known = DEPTH_ENCODINGS if depth else rosmsg.RAW_ENCODINGS
    if msg.encoding not in known:
        raise Rejected(edge, "encoding", f"Image encoding {msg.encoding[:40]!r}: one of {', '.join(known)}")
    w, h = int(msg.width), int(msg.height)
    if w == 0 or h == 0 or w > MAX_SIDE or h > MAX_SIDE:
        raise Rejected(edge, "size" if w == 0 or h == 0 else "too_large", f"Image {w}x{h}")
    if w * h > MAX_PIXELS:
        raise Rejected(edge, "too_large", f"Image {w}x{h} is over the {MAX_PIXELS}-pixel limit")


def png_dimensions(data) -> tuple[int, int] | None:
    """``(width, height)`` from a PNG's IHDR chunk, or None when it is not a PNG."""
    head = bytes(memoryview(data)[:24])
    if len(head) < 24 or head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
        return None
    return struct.unpack(">II", head[16:24])


def _compressed_image(msg, edge: str) -> np.ndarray:
    size = jpeg_dimensions(msg.data) or png_dimensions(msg.data)
    if size is None:
        raise Rejected(edge, "undecodable", f"CompressedImage (format {msg.format[:40]!r}): no JPEG or PNG header")
    if size[0] * size[1] > MAX_PIXELS or max(size) > MAX_SIDE:
        raise Rejected(edge, "too_large", f"CompressedImage declares {size[0]}x{size[1]}")
    img = cv2.imdecode(np.frombuffer(msg.data, np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise Rejected(edge, "undecodable", f"CompressedImage (format {msg.format[:40]!r}) does not decode")
    return img


def _converted(convert, msg, edge: str):
    try:
        return convert(msg)
    except rosmsg.ImageError as exc:
        raise Rejected(edge, "size", str(exc)) from None
    except cv2.error as exc:
        raise Rejected(edge, "undecodable", f"Image {msg.encoding!r}: {exc.msg}") from None


def image(payload, typename: str, distro: str = "jazzy", edge: str = EDGE) -> tuple[np.ndarray, int]:
    """BGR pixels and header stamp of an Image or CompressedImage CDR payload; else Rejected."""
    msg = _deserialize(payload, typename, distro, edge)
    stamp = checked_stamp(msg, edge)
    if typename == rosmsg.COMPRESSED_IMAGE:
        return _compressed_image(msg, edge), stamp
    _check_raw_size(msg, False, edge)
    return _converted(rosmsg.bgr_from_image, msg, edge), stamp


def image_stamp(payload, typename: str, distro: str = "jazzy", edge: str = EDGE) -> int:
    """The header stamp of an image payload that ``image`` would take, at a seek's cost: a raw
    image is viewed as ``image`` does (cheap), a compressed one only checked up to its header
    (its decode is what costs); else Rejected."""
    msg = _deserialize(payload, typename, distro, edge)
    stamp = checked_stamp(msg, edge)
    if typename == rosmsg.COMPRESSED_IMAGE:
        size = jpeg_dimensions(msg.data) or png_dimensions(msg.data)
        if size is None or size[0] * size[1] > MAX_PIXELS or max(size) > MAX_SIDE:
            raise Rejected(edge, "undecodable" if size is None else "too_large", f"CompressedImage declares {size}")
        return stamp
    _check_raw_size(msg, False, edge)
    _converted(rosmsg.bgr_from_image, msg, edge)
    return stamp


def depth_image(payload, distro: str = "jazzy", edge: str = EDGE) -> tuple[np.ndarray, int]:
    """An aligned depth Image (uint16 mm or float32 m) and its stamp; else Rejected."""
    msg = _deserialize(payload, rosmsg.IMAGE, distro, edge)
    stamp = checked_stamp(msg, edge)
    _check_raw_size(msg, True, edge)
    depth = _converted(rosmsg.depth_from_image, msg, edge)
    if depth.dtype == np.float32:
        depth = np.where(np.isfinite(depth), depth, 0.0).astype(np.float32)  # NaN/inf: no reading
    return depth, stamp


def stamp_of(payload, edge: str = EDGE) -> int:
    """The header stamp of a CDR payload that starts with a std_msgs/Header, without decoding the
    rest (a callback sorting depth images by time); Rejected for a short or non-time one."""
    try:
        sec, nanosec = struct.unpack_from("<iI", payload, 4)
    except struct.error:
        raise Rejected(edge, "undecodable", f"{len(payload)}-byte payload has no header") from None
    if sec < 0 or nanosec >= 1_000_000_000:
        raise Rejected(edge, "stamp", f"header stamp {sec} s {nanosec} ns is not a time")
    return sec * 1_000_000_000 + nanosec


def camera_info(payload, distro: str = "jazzy", edge: str = EDGE) -> Intrinsics:
    """The intrinsics of a sensor_msgs/CameraInfo payload, physically possible ones only."""
    msg = _deserialize(payload, rosmsg.CAMERA_INFO, distro, edge)
    try:
        intr = rosmsg.intrinsics_of(msg)
    except ValueError as exc:
        raise Rejected(edge, "camera_info", str(exc)) from None
    return checked_intrinsics(intr, edge)
