"""``--motion-gate`` in the detector: the part between the Zenoh callbacks and the gate's core
(motion_gate.py), and the decision for each frame a worker takes.

The callbacks only record what they are told (Motion, Tracks). ``skips`` decides from a frame's
attachment alone, before any pixel is copied; a skipped frame is published as such (empty,
``skipped=True``) for the tracker to predict through. The reason a frame is inferred is counted
(``gate_<reason>``); skips are counted by the publisher (``frames_gate_skipped``).
"""

from __future__ import annotations

import time
from collections.abc import Callable

import zenoh

from services.detector.motion_gate import GateBook, skipped_detections
from shared import messages as m
from shared.service import Service


class MotionGate:
    """The motion gate of one detector: fed by Motion and Tracks, asked by the workers."""

    def __init__(self, svc: Service, book: GateBook, publish_skipped: Callable[[m.Detections], None], model_name: str):
        self.svc = svc
        self.book = book
        self._publish_skipped = publish_skipped
        self._model = model_name

    def on_motion(self, sample: zenoh.Sample) -> None:
        if (msg := self.svc.decode(sample, m.Motion)) is not None:
            self.book.on_motion(msg, time.monotonic())

    def on_tracks(self, sample: zenoh.Sample) -> None:
        if (msg := self.svc.decode(sample, m.Tracks)) is not None:
            self.book.on_tracks(msg)

    def skips(self, camera_id: str, header: m.FrameHeader) -> bool:
        """Skip this frame of ours? A skipped one is published (and counted) here."""
        reason, info = self.book.decide(camera_id, header, time.monotonic())
        if reason is not None:
            self.svc.counters[f"gate_{reason}"] += 1
            return False
        size = info.size if info is not None else (1, 1)
        self._publish_skipped(
            skipped_detections(camera_id, header, size, self._model, self.svc.instance, time.time_ns())
        )
        return True
