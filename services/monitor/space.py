"""Where a camera is and where its tracked objects are, in metres. Pure, bounded memory.

A camera's pose comes from its ``CameraInfo`` (``base_from_optical``: the optical frame in the base
frame). Tracks carry ``position_m`` in ``position_frame``: the base frame where the camera has
extrinsics, else its optical frame. The range of a track is measured from the camera's optical
centre in whichever of the two frames the position is in.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from shared.geometry import StaticTransform

TRAIL_POINTS = 20
"""Positions kept per track for the top-down plot's trail."""


@dataclass(frozen=True)
class CameraPose:
    """A camera's optical frame, and its pose in ``base_frame_id`` (None without extrinsics)."""

    frame_id: str
    base_frame_id: str
    transform: StaticTransform | None
    hfov_deg: float

    @classmethod
    def of(cls, info) -> CameraPose:
        """From a ``CameraInfo``; ValueError for a pose that is not a transform."""
        transform = None
        if info.base_from_optical:
            values = info.base_from_optical
            transform = StaticTransform(
                tuple(values[:3]), tuple(values[3:]), info.base_frame_id or "base", info.frame_id
            )
        hfov = math.degrees(2 * math.atan2(info.width / 2, info.fx))
        return cls(info.frame_id, info.base_frame_id if transform else "", transform, hfov)

    def range_m(self, position, frame: str) -> float | None:
        """Distance in metres from the optical centre to ``position`` (x, y, z) given in ``frame``:
        the base frame (needs the transform) or the optical frame; None for any other frame."""
        p = np.asarray(position, np.float64)
        if self.transform is not None and frame == self.base_frame_id:
            return float(np.linalg.norm(p - np.asarray(self.transform.translation)))
        if frame == self.frame_id or self.transform is None:
            return float(np.linalg.norm(p))  # no extrinsics: positions are in the optical frame
        return None

    def snapshot(self) -> dict:
        """The pose as JSON: ``position_m`` and ``quaternion`` (x y z w) of the optical frame in the
        base frame, ``axis`` its viewing direction there (the optical z axis: R's third column);
        all None without extrinsics."""
        t = self.transform
        return {
            "frame_id": self.frame_id,
            "base_frame_id": self.base_frame_id,
            "position_m": _rounded(t.translation) if t else None,
            "quaternion": _rounded(t.rotation, 6) if t else None,
            "axis": _rounded(t.matrix[:, 2], 6) if t else None,
            "hfov_deg": round(self.hfov_deg, 2),
        }


class CameraSpace:
    """One camera's pose and its latest tracks' positions, ranges and short trails."""

    def __init__(self):
        self.pose: CameraPose | None = None
        self.tracks: list = []
        self.trails: dict[int, deque] = {}

    def on_camera_info(self, info) -> None:
        """Take the camera's pose in the base frame from its CameraInfo."""
        self.pose = CameraPose.of(info)

    def on_tracks(self, tracks: list) -> None:
        """The tracks of a newer frame: those with a position are kept; trails of gone ones go."""
        self.tracks = [t for t in tracks if getattr(t, "position_m", None) is not None]
        live = set()
        for t in self.tracks:
            trail = self.trails.setdefault(t.track_id, deque(maxlen=TRAIL_POINTS))
            trail.append(_rounded(t.position_m))
            live.add(t.track_id)
        for track_id in [k for k in self.trails if k not in live]:
            del self.trails[track_id]

    def distances(self) -> dict[int, float]:
        """Track id -> range in metres, for those whose range is known."""
        out = {}
        for t in self.tracks:
            r = self.pose.range_m(t.position_m, t.position_frame) if self.pose else None
            if r is not None:
                out[t.track_id] = r
        return out

    def snapshot(self) -> dict:
        """``pose`` (None before its camera_info) and ``tracks_3d``: each positioned track."""
        ranges = self.distances()
        tracks = [
            {
                "track_id": t.track_id,
                "label": t.label,
                "score": round(t.score, 3),
                "state": t.state,
                "object_id": t.object_id,
                "position_m": _rounded(t.position_m),
                "position_frame": t.position_frame,
                "distance_m": round(ranges[t.track_id], 3) if t.track_id in ranges else None,
                "size_m": _rounded(t.size_m) if t.size_m is not None else None,
                "velocity_m": _rounded(t.velocity_m) if t.velocity_m is not None else None,
                "trail_m": list(self.trails.get(t.track_id, ())),
            }
            for t in self.tracks
        ]
        return {"pose": self.pose.snapshot() if self.pose else None, "tracks_3d": tracks}


def _rounded(values, digits: int = 3) -> list[float]:
    return [round(float(v), digits) for v in values]
