"""The depth and camera_info topics of a recording, next to its colour topic, and their decoding.

A recording's depth is either our exact channels (``<prefix>/<cam>/depth``, a DepthFrame, and
``<prefix>/<cam>/camera_info``, a CameraInfo, next to ``<prefix>/<cam>/frame``) or ROS 2 topics
(an aligned ``sensor_msgs/Image`` in ``16UC1``/``32FC1`` and a ``sensor_msgs/CameraInfo``).
``choose`` picks them when there is one obvious candidate, else the replay spec names them.
"""

from __future__ import annotations

import numpy as np

from services.sources import ros2_cdr
from services.sources.exact import EXACT_ENCODING, META_SCHEMA
from services.sources.physical import checked_intrinsics
from services.sources.rejects import Rejected
from shared import messages as m
from shared.geometry import Intrinsics, StaticTransform
from shared.settings import UsageError

ROS_IMAGE = "sensor_msgs/msg/Image"
ROS_CAMERA_INFO = "sensor_msgs/msg/CameraInfo"


def _exact(info, schema: str) -> bool:
    return info.encoding == EXACT_ENCODING and info.metadata.get(META_SCHEMA, "").startswith(f"visionmesh.{schema}/")


def _ros(info, typename: str) -> bool:
    return info.schema == typename and info.encoding == "cdr"


def _namespace(topic: str) -> str:
    """``/cam/image_raw/compressed`` -> ``/cam``; ``/camera/color/image_raw`` -> ``/camera/color``."""
    parts = topic.rstrip("/").split("/")
    while parts and parts[-1] in (
        "compressed",
        "image_raw",
        "image_rect_raw",
        "image_rect",
        "image",
        "image_rect_color",
        "frame",
    ):
        parts.pop()
    return "/".join(parts)


def _one(found: list[str], near: str, what: str, path, hint: str) -> str:
    """The only candidate; among several, the only one in the colour topic's namespace (or an
    ``aligned`` one for depth); none: ""; still several: a UsageError naming them."""
    if len(found) <= 1:
        return found[0] if found else ""
    for rule in (
        lambda t: _namespace(t) == near,
        lambda t: t.startswith(near + "/"),
        lambda t: what == "depth" and "aligned" in t,
    ):
        narrowed = [t for t in found if rule(t)]
        if len(narrowed) == 1:
            return narrowed[0]
    raise UsageError(f"{path} has several {what} topics ({', '.join(found)}): name one with #{hint}{what}=TOPIC")


def choose(topics: dict, colour: str, exact: bool, depth: str, camera_info: str, path) -> tuple[str, str]:
    """(depth topic, camera_info topic) for the colour topic ``colour`` ("" where there is none).

    ``depth``/``camera_info`` given: checked to exist with a fitting type. Not given: for an
    exact colour channel ``<prefix>/<cam>/frame``, the exact ``depth`` and ``camera_info``
    channels beside it; for a ROS 2 image, the only Image topic with ``depth`` in its name and
    the only CameraInfo topic (among several, the one in the colour topic's namespace)."""
    base = colour.rpartition("/")[0]
    if depth:
        info = topics.get(depth)
        if info is None or not (_exact(info, "DepthFrame") or _ros(info, ROS_IMAGE)):
            raise UsageError(
                f"{path} has no depth topic {depth!r} (a sensor_msgs/Image or a visionmesh DepthFrame channel)"
            )
    elif exact:
        depth = f"{base}/depth" if f"{base}/depth" in topics and _exact(topics[f"{base}/depth"], "DepthFrame") else ""
    else:
        depth = _one(
            sorted(t for t, i in topics.items() if t != colour and _ros(i, ROS_IMAGE) and "depth" in t.lower()),
            _namespace(colour),
            "depth",
            path,
            "...&",
        )
    if camera_info:
        info = topics.get(camera_info)
        if info is None or not (_exact(info, "CameraInfo") or _ros(info, ROS_CAMERA_INFO)):
            raise UsageError(
                f"{path} has no camera_info topic {camera_info!r} (a sensor_msgs/CameraInfo"
                " or a visionmesh CameraInfo channel)"
            )
    elif exact:
        wanted = f"{base}/camera_info"
        camera_info = wanted if wanted in topics and _exact(topics[wanted], "CameraInfo") else ""
    else:
        camera_info = _one(
            sorted(t for t, i in topics.items() if _ros(i, ROS_CAMERA_INFO)),
            _namespace(colour),
            "camera_info",
            path,
            "...&",
        )
    return depth, camera_info


EDGE = "mcap"
_BAD = (m.DecodeError, ValueError, KeyError, IndexError, TypeError)
"""What decoding one of our exact records can raise (DecodeError is a ValueError)."""


def depth_stamp(entry) -> int:
    """The stamp of a depth message without decoding its pixels; Rejected when it has none."""
    if entry.encoding != EXACT_ENCODING:
        return ros2_cdr.stamp_of(entry.data, EDGE)
    try:
        return m.decode(entry.data, m.DepthFrame).stamp_ns
    except _BAD as exc:
        raise Rejected(EDGE, "undecodable", f"{entry.topic}: {exc}") from None


def depth_image(entry) -> np.ndarray:
    """The (H, W) depth of a message: uint16 millimetres or float32 metres; else Rejected."""
    if entry.encoding != EXACT_ENCODING:
        return ros2_cdr.depth_image(entry.data, edge=EDGE)[0]
    try:
        frame = m.decode(entry.data, m.DepthFrame)
        wire = np.dtype("<u2" if frame.encoding == "16UC1" else "<f4")
        pixels = np.frombuffer(frame.data, wire).reshape(frame.height, frame.width)
    except _BAD as exc:
        raise Rejected(EDGE, "undecodable", f"{entry.topic}: {exc}") from None
    return pixels.astype(wire.newbyteorder("="))  # a copy: the message may go


def has_reading(depth: np.ndarray) -> bool:
    """Whether any pixel holds a depth (not 0, not NaN)."""
    return bool(np.any(depth > 0))  # NaN > 0 is False


def camera_info(entry) -> tuple[Intrinsics, StaticTransform | None]:
    """The intrinsics of a camera_info message and, for our own CameraInfo, its extrinsics;
    Rejected (camera_info) when they are not finite and physically possible."""
    if entry.encoding != EXACT_ENCODING:
        return ros2_cdr.camera_info(entry.data, edge=EDGE), None
    try:
        info = m.decode(entry.data, m.CameraInfo)
        intr = Intrinsics.of(info)
        transform = None
        if info.base_frame_id and len(info.base_from_optical) == 7:
            x, y, z, qx, qy, qz, qw = info.base_from_optical
            transform = StaticTransform(
                (x, y, z), (qx, qy, qz, qw), info.base_frame_id, info.frame_id or "camera_optical_frame"
            )
    except _BAD as exc:
        raise Rejected(EDGE, "camera_info", f"{entry.topic}: {exc}") from None
    return checked_intrinsics(intr, EDGE), transform
