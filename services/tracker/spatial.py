"""The tracker's 3D: track positions and velocities, and one count across cameras. No I/O.

Glue between the tracker service and two pure cores: ``motion3d.Motion3D`` (per camera: a
track's position from its matched detection, velocity in m/s) and ``fusion.CameraFusion``
(tracks of cameras that share a base frame and are one object; one fusion per frame, so
cameras in different frames are never compared). The service calls ``on_tracks``
with each frame's Tracks before publishing them, ``on_event`` with each TrackEvent before
publishing it, and takes ``unique_counts`` for its ``unique.<camera>.<label>`` counters. Until
some detection carries a position, nothing changes: per-camera behaviour.
"""

from __future__ import annotations

import numpy as np

from services.tracker.fusion import CameraFusion
from services.tracker.motion3d import Motion3D, match_boxes
from shared import messages as m

_NAN3 = (float("nan"),) * 3


class Spatial:
    """The tracker's 3D state: per camera the tracks' positions and velocities, per base frame
    one count across its cameras."""

    def __init__(self, tolerance_m: float = 0.5, max_dt_s: float = 1.0):
        self.tolerance_m, self.max_dt_s = tolerance_m, max_dt_s
        self.fusions: dict[str, CameraFusion] = {}  # frame -> the fusion of its cameras
        self.motion: dict[str, Motion3D] = {}
        self.frames: dict[str, str] = {}  # camera -> the frame its positions are in
        self._last: dict[tuple[str, int], tuple[list[float], str]] = {}
        self._classes: dict[str, set[int]] = {}

    def _fusion(self, camera_id: str) -> CameraFusion | None:
        frame = self.frames.get(camera_id)
        if frame is None:
            return None
        fusion = self.fusions.get(frame)
        if fusion is None:
            fusion = self.fusions[frame] = CameraFusion(self.tolerance_m, self.max_dt_s)
        return fusion

    def on_tracks(self, msg: m.Detections, tracks: list[m.Track], removed=()) -> None:
        """Fill the 3D fields of ``tracks`` (this frame's, from ``msg``) and their object ids."""
        cam = msg.camera_id
        has_3d = any(d.position_m is not None for d in msg.detections)
        motion = self.motion.get(cam)
        if motion is None:
            if not has_3d:
                return
            motion = self.motion[cam] = Motion3D()
        if cam not in self.frames:  # a camera's frame is fixed by its first 3D detection
            self.frames[cam] = next(d.position_frame for d in msg.detections if d.position_m is not None)
        frame = self.frames[cam]
        # The detection each track was matched with in this frame: the one its box came from.
        match = match_boxes(
            np.array([t.box for t in tracks], np.float64).reshape(-1, 4),
            np.array([d.box for d in msg.detections], np.float64).reshape(-1, 4),
        ).tolist()
        matched = [msg.detections[j] if j >= 0 and msg.detections[j].position_m is not None else None for j in match]
        observed = np.array([d.position_m if d is not None else _NAN3 for d in matched], np.float64).reshape(-1, 3)
        ids = [t.track_id for t in tracks]
        self._classes.setdefault(cam, set()).update(t.class_id for t in tracks)
        pos, vel = motion.update(msg.stamp_ns, ids, observed)
        motion.forget(removed)
        classes = [t.class_id for t in tracks]
        fusion = self._fusion(cam)
        assert fusion is not None  # the camera's frame was set above
        object_ids = fusion.observe(cam, msg.stamp_ns, ids, classes, pos, vel)
        known = np.isfinite(pos).all(axis=1).tolist()
        moving = np.isfinite(vel).all(axis=1).tolist()
        for t, p, v, oid, det, has_p, has_v in zip(
            tracks, pos.tolist(), vel.tolist(), object_ids, matched, known, moving
        ):
            t.object_id = oid
            if has_p:
                t.position_m, t.position_frame = p, frame
                self._last[(cam, t.track_id)] = (p, frame)
            if det is not None:
                t.size_m, t.depth_confidence = det.size_m, det.depth_confidence
            if has_v:
                t.velocity_m = v

    def on_event(self, event: m.TrackEvent) -> None:
        """Rewrite ``event`` to the object level: its kind, object id, cameras and position."""
        fusion = self._fusion(event.camera_id)
        if fusion is None:
            return
        fused = fusion.event(event.camera_id, event.track_id, event.kind, event.stamp_ns)
        last = self._last.get((event.camera_id, event.track_id))
        if event.kind == "end":
            self._last.pop((event.camera_id, event.track_id), None)
        if fused is not None:
            event.kind, event.object_id = fused.kind, fused.object_id
            event.cameras = list(fused.cameras)
        if last is not None:
            event.position_m, event.position_frame = last

    def unique_counts(self, camera_id: str) -> dict[int, int] | None:
        """Class id -> objects counted for this camera (those it saw first); None for a camera
        without 3D, whose per-camera counts stand."""
        fusion = self._fusion(camera_id)
        if fusion is None:
            return None
        counts = {cls: 0 for cls in self._classes.get(camera_id, ())}  # a class it lost to another: 0
        counts.update({cls: n for (owner, cls), n in fusion.unique_counts().items() if owner == camera_id})
        return counts

    def forget(self, camera_id: str) -> None:
        """A camera the tracker forgot (silent too long, live flow): its 3D state goes with it, so
        that cameras that come and go cannot grow it. Its objects' tracks were ended before
        (their end events), so the fusion holds nothing of it any more."""
        self.motion.pop(camera_id, None)
        self.frames.pop(camera_id, None)
        self._classes.pop(camera_id, None)
        for key in [k for k in self._last if k[0] == camera_id]:
            del self._last[key]

    def reset(self) -> None:
        """Restart the cross-camera unique counts; objects still in view count again when next seen."""
        for fusion in self.fusions.values():
            fusion.reset()
