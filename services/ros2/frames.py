"""One ``frame_id`` scheme for everything visionmesh says in ROS 2 terms: the bridge's topics and
a recording's channels (pure; no I/O).

A camera's optical frame is ``<cam>_optical_frame`` (the ROS 2 bridge's ``--optical-frame``
template can rename it there), whatever its CameraInfo calls it: the name a camera, a scene or a
replayed bag gives (``camA_optical_frame``, ``camera_color_optical_frame``) is an alias, renamed
wherever it appears (camera_info, ``/tf_static``'s child frame, 3D boxes). So every message of a
camera names one frame from its first one on, whether its CameraInfo came yet or not. Images,
depth, camera_info, detections and tracks are stamped with it; 3D boxes with the frame their
positions are in (the base frame when the camera has extrinsics); ``/tf_static`` links the two.
"""

from __future__ import annotations

from shared import messages as m
from shared.geometry import StaticTransform

IDENTITY = (0.0, 0.0, 0.0, 1.0)


def optical_frame_id(camera_id: str, template: str = "") -> str:
    """The ``frame_id`` of a camera's image, depth, camera_info and 2D results."""
    return template.format(cam=camera_id) if template else f"{camera_id}_optical_frame"


def renamed(frame: str, info: m.CameraInfo | None, optical_frame: str) -> str:
    """``frame`` with the CameraInfo's own name for the optical frame replaced by ours."""
    if not frame or (info is not None and info.frame_id and frame == info.frame_id):
        return optical_frame
    return frame


def transform_to(info: m.CameraInfo, optical_frame: str) -> StaticTransform | None:
    """The CameraInfo's static transform, base frame -> ``optical_frame``, or None."""
    transform = transform_of(info)
    if transform is None or transform.parent_frame == optical_frame:
        return None
    return StaticTransform(transform.translation, transform.rotation, transform.parent_frame, optical_frame)


def transform_of(info: m.CameraInfo) -> StaticTransform | None:
    """The static transform a CameraInfo carries (base frame -> optical frame), or None."""
    if not (info.base_frame_id and info.frame_id and len(info.base_from_optical) == 7):
        return None
    if info.base_frame_id == info.frame_id:
        return None  # tf2 rejects a transform from a frame to itself
    x, y, z, qx, qy, qz, qw = (float(v) for v in info.base_from_optical)
    return StaticTransform((x, y, z), (qx, qy, qz, qw), info.base_frame_id, info.frame_id)


def box_frame(result: m.Detections | m.Tracks, info: m.CameraInfo | None, optical_frame: str):
    """(header frame_id, box orientation) of a frame's 3D objects: the frame their positions are
    in, and there the orientation of the camera's optical frame (so the boxes face the camera)."""
    objects = result.tracks if isinstance(result, m.Tracks) else result.detections
    frame = next((o.position_frame for o in objects if o.position_m is not None and o.position_frame), "")
    if not frame:
        frame = info.base_frame_id if info is not None and transform_of(info) else ""
    frame = renamed(frame, info, optical_frame)
    if info is not None and frame == info.base_frame_id and len(info.base_from_optical) == 7:
        return frame, tuple(info.base_from_optical[3:])
    return frame, IDENTITY
