"""Numbers that feed geometry must be finite and physically possible (#26): one check for
intrinsics, whether they come from a robot's CameraInfo, a recording, a TUM folder's
``camera_info.json`` or the camera's ``--camera-info`` flag. Pure, and cheap to import.
"""

from __future__ import annotations

import math

from services.sources.rejects import Rejected
from shared.geometry import Intrinsics

MAX_SIDE = 16384
"""The widest or tallest image any source gives (and any intrinsics describe)."""
FOCAL_RANGE_PX = (1.0, 1e6)
"""Focal lengths in pixels a real lens has (a fisheye ~100, a long telephoto ~1e5)."""


def checked_intrinsics(intr: Intrinsics, edge: str = "ros2") -> Intrinsics:
    """``intr`` if its numbers are finite and physically possible, else Rejected (camera_info)."""
    lo, hi = FOCAL_RANGE_PX
    numbers = (intr.fx, intr.fy, intr.cx, intr.cy, *intr.d)
    if not all(math.isfinite(v) for v in numbers):
        raise Rejected(edge, "camera_info", f"fx, fy, cx, cy and d must be finite: {numbers}")
    if not (lo <= intr.fx <= hi and lo <= intr.fy <= hi):
        raise Rejected(edge, "camera_info", f"fx {intr.fx:g}, fy {intr.fy:g}: focal lengths are {lo:g}-{hi:g} px")
    if max(intr.width, intr.height) > MAX_SIDE or abs(intr.cx) > hi or abs(intr.cy) > hi:
        raise Rejected(edge, "camera_info", f"{intr.width}x{intr.height}, cx {intr.cx:g} cy {intr.cy:g} out of range")
    return intr
