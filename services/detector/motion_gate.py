"""Motion gating (``visionmesh detector --motion-gate``, live flow): which frames to infer.

A frame is inferred when any of these holds, and skipped otherwise:

1. **motion**: the motion stage found a moving region in it (or, if that frame's Motion was
   dropped, in the next one it sent);
2. **track**: the tracker reported a track within ``hold_s`` before it. ``hold_s`` is at
   least the tracker's lost buffer, so a track that went lost is still given every frame
   until it would have ended anyway: skipping never ends a track;
3. **detection**: this detector found something scoring ``confirm_score`` or more within
   ``hold_s`` before it, so a still object first seen at a keep-alive frame gets the next
   frames too and becomes a track;
4. **keep-alive**: it is the first frame of a new ``1 / keepalive_fps`` period (by capture
   stamp, so replicas splitting a camera's frames each infer a consecutive one);
5. **unknown**: no Motion for it came within ``wait_s`` (no motion stage, or a late one):
   fail open.

Times are the frames' capture stamps, so the decision is a pure function of the messages.
``GateBook`` holds what it needs per camera; its methods are called from Zenoh callbacks
(``on_motion``, ``on_tracks``, cheap) and from the detector's worker (``decide``).
"""

from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass, field

from shared import messages as m
from shared.handlers import BoundedMap

REASONS = ("motion", "track", "detection", "keepalive", "unknown")


@dataclass(frozen=True)
class GateConfig:
    """When the gate lets a frame be inferred (``--keepalive-fps``, ``--motion-hold-s``...)."""

    keepalive_fps: float = 1.0  # inferences a second on a still scene (0: none)
    hold_s: float = 1.5  # keep inferring this long after a track or a confident detection
    confirm_score: float = 0.7  # a detection this sure keeps the next frames (tracker's new_track)
    wait_s: float = 0.05  # longest wait for a frame's Motion before inferring anyway
    stale_s: float = 2.0  # no Motion from a camera for this long: do not wait for it


@dataclass(frozen=True)
class MotionInfo:
    """What the gate keeps of one frame's Motion."""

    seq: int
    moving: bool
    boxes: tuple[tuple[float, float, float, float], ...] = ()
    size: tuple[int, int] = (1, 1)  # the frame's (width, height)


@dataclass
class CameraGate:
    """What the decision needs about one camera; stamps in ns, None until seen."""

    stream: str = ""  # the camera run the Motions are of
    last_inferred_ns: int | None = None
    last_track_ns: int | None = None
    last_confident_ns: int | None = None
    motion: deque = field(default_factory=lambda: deque(maxlen=16))  # recent MotionInfo
    motion_seen_s: float | None = None  # monotonic arrival of the newest Motion


def decide(cam: CameraGate, cfg: GateConfig, stamp_ns: int, motion: MotionInfo | None) -> str | None:
    """The reason to infer the frame captured at ``stamp_ns`` (one of REASONS), or None to skip.
    Records an inference in ``cam``; ``motion`` is None when the frame's Motion is unknown."""
    hold_ns = int(cfg.hold_s * 1e9)
    reason = None
    if motion is None:
        reason = "unknown"
    elif motion.moving:
        reason = "motion"
    elif cam.last_track_ns is not None and stamp_ns - cam.last_track_ns <= hold_ns:
        reason = "track"
    elif cam.last_confident_ns is not None and stamp_ns - cam.last_confident_ns <= hold_ns:
        reason = "detection"
    elif cfg.keepalive_fps > 0:
        period = int(1e9 / cfg.keepalive_fps)
        if cam.last_inferred_ns is None or stamp_ns // period > cam.last_inferred_ns // period:
            reason = "keepalive"
    if reason is not None:
        cam.last_inferred_ns = max(cam.last_inferred_ns or 0, stamp_ns)
    return reason


def motion_for(recent, seq: int) -> MotionInfo | None:
    """The frame's own Motion, else the first later one (its frame was dropped), else None."""
    later = None
    for info in recent:
        if info.seq == seq:
            return info
        if info.seq > seq and (later is None or info.seq < later.seq):
            later = info
    return later


def skipped_detections(
    camera_id: str, header: m.FrameHeader, size: tuple[int, int], model: str, instance: str, publish_ns: int
) -> m.Detections:
    """The message a skipped frame is published as: no detections, ``skipped=True``. Built from
    the frame's attachment and its Motion's size, so a skipped frame's pixels are never copied."""
    return m.Detections(
        camera_id=camera_id,
        seq=header.seq,
        stamp_ns=header.stamp_ns,
        stream=header.stream,
        width=size[0],
        height=size[1],
        model=model,
        instance=instance,
        preprocess_ms=0.0,
        inference_ms=0.0,
        postprocess_ms=0.0,
        publish_ns=publish_ns,
        skipped=True,
        detections=[],
    )


class GateBook:
    """Thread-safe per-camera state, fed by the Motion and Tracks subscriptions. A new camera run
    (stream) restarts seqs, so only the Motions are forgotten: stamps are wall-clock, and the
    tracker keeps its tracks across runs."""

    def __init__(self, config: GateConfig = GateConfig(), max_cameras: int = 256):
        """At most ``max_cameras`` cameras are kept (the least recently seen goes first:
        ``evicted``), so Motion for invented cameras costs bounded memory."""
        self.config = config
        self.cameras: BoundedMap[str, CameraGate] = BoundedMap(max_cameras)
        self._cond = threading.Condition()

    @property
    def evicted(self) -> int:
        """Cameras let go for newer ones beyond ``max_cameras``."""
        return self.cameras.evicted

    def _camera(self, camera_id: str, stream: str | None = None) -> CameraGate:
        cam = self.cameras.get(camera_id)
        if cam is None:
            cam = CameraGate(stream=stream or "")
            self.cameras[camera_id] = cam
        elif stream is not None and cam.stream != stream:
            cam.stream = stream
            cam.motion.clear()
        return cam

    def on_motion(self, msg: m.Motion, now_s: float) -> None:
        """Record a frame's Motion (safe from a Zenoh callback) and wake a frame waiting for it."""
        boxes = tuple((b[0], b[1], b[2], b[3]) for b in msg.boxes)
        info = MotionInfo(msg.seq, bool(boxes), boxes, (msg.width, msg.height))
        with self._cond:
            cam = self._camera(msg.camera_id, msg.stream)
            cam.motion.append(info)
            cam.motion_seen_s = now_s
            self._cond.notify_all()

    def on_tracks(self, msg: m.Tracks) -> None:
        """Record that the camera had a track at this stamp: the gate stays open ``hold_s`` after it."""
        if msg.tracks:
            with self._cond:
                cam = self._camera(msg.camera_id)
                cam.last_track_ns = max(cam.last_track_ns or 0, msg.stamp_ns)

    def on_inferred(self, camera_id: str, stamp_ns: int, best_score: float) -> None:
        """Record an inference's best score: a confident one (``confirm_score``) keeps the gate
        open ``hold_s`` after it."""
        if best_score >= self.config.confirm_score:
            with self._cond:
                cam = self._camera(camera_id)
                cam.last_confident_ns = max(cam.last_confident_ns or 0, stamp_ns)

    def decide(self, camera_id: str, header: m.FrameHeader, now_s: float) -> tuple[str | None, MotionInfo | None]:
        """(reason or None, the Motion used) for the frame ``header`` describes, waiting up to
        ``wait_s`` for its Motion unless the camera's motion stage has gone quiet (``now_s``:
        monotonic seconds)."""
        cfg = self.config
        with self._cond:
            cam = self._camera(camera_id, header.stream)
            info = motion_for(cam.motion, header.seq)
            alive = cam.motion_seen_s is not None and now_s - cam.motion_seen_s <= cfg.stale_s
            if info is None and alive and cfg.wait_s > 0:

                def found():
                    nonlocal info
                    info = motion_for(cam.motion, header.seq)
                    return info is not None

                self._cond.wait_for(found, cfg.wait_s)
            return decide(cam, cfg, header.stamp_ns, info), info
