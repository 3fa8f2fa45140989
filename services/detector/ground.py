"""Positions on the ground for plain RGB cameras: a detection's foot point through its camera's
ground plane (the settings' ``[[ground]]``, ``visionmesh calibrate``), in metres.

A camera without depth but with a ground plane gets ``position_m = [x, y, 0]`` (the point where
the object stands, in the plane's frame) and ``size_m = [width, 0]`` for each detection: the
tracker then gives it velocities, base-frame zones and, where cameras share the frame, one
count across overlapping cameras, as it does for depth. Detections that depth placed already are
left as they are.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from services.zones.homography import ground_planes
from services.zones.shapes import apply_homography
from services.zones.spec import GroundSpec, ZoneSettings
from shared import messages as m

MAX_RANGE_M = 1000.0
"""A foot point mapped farther than this is above the plane's horizon (or a bad plane): left out."""


class GroundLocalizer:
    """Fills ground positions for the cameras of ``ground``; the others are left alone."""

    def __init__(self, ground: Sequence[GroundSpec]):
        """UsageError (one line) where a plane's point pairs give no plane."""
        self.planes = ground_planes(ZoneSettings(ground=list(ground)))

    def fill(self, msg: m.Detections) -> None:
        plane = self.planes.get(msg.camera_id)
        if plane is None:
            return
        frame, h = plane
        for det in msg.detections:
            if det.position_m is not None:
                continue  # depth placed it
            x1, _, x2, y2 = det.box
            foot = apply_homography(h, ((x1 + x2) / 2, y2))
            left, right = apply_homography(h, (x1, y2)), apply_homography(h, (x2, y2))
            if foot is None or left is None or right is None or math.hypot(*foot) > MAX_RANGE_M:
                continue
            det.position_m = [foot[0], foot[1], 0.0]
            det.size_m = [math.dist(left, right), 0.0]
            det.position_frame = frame


class Localizers:
    """The 3D steps in turn (depth first, then the ground plane), as one ``Localizer``."""

    def __init__(self, *steps):
        self.steps = [step for step in steps if step is not None]

    def fill(self, msg: m.Detections) -> None:
        for step in self.steps:
            step.fill(msg)
