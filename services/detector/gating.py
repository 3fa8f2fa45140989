"""``--motion-gate`` in the detector service: the Zenoh side of the gate (motion_gate.py).

A mixin of DetectorService (service.py), which owns ``s``, ``svc``, ``gate``, ``detector``,
``lock`` and ``publishers``, and answers ``_serves``, ``_mine`` and ``_count_dropped``.
"""

from __future__ import annotations

import time

import zenoh

from services.detector.motion_gate import GateBook, GateConfig, skip_counter, skipped_detections
from shared import messages as m
from shared.settings import UsageError


class MotionGating:
    """The motion gate's subscriptions and skips (a mixin of DetectorService)."""

    def _open_gate(self, session: zenoh.Session):
        """--motion-gate: the gate's book, fed by Motion and Tracks (the callbacks only record)."""
        if self.s.flow == "lossless":
            raise UsageError("--motion-gate needs --flow live (a lossless run infers every frame)")
        s, k = self.s, self.svc.keys
        book = GateBook(GateConfig(keepalive_fps=s.keepalive_fps, hold_s=s.motion_hold_s, wait_s=s.motion_wait_s))

        def on_motion(sample: zenoh.Sample) -> None:
            if (msg := self.svc.decode(sample, m.Motion)) is not None:
                book.on_motion(msg, time.monotonic())

        def on_tracks(sample: zenoh.Sample) -> None:
            if (msg := self.svc.decode(sample, m.Tracks)) is not None:
                book.on_tracks(msg)

        return book, [
            session.declare_subscriber(k.motion("*"), on_motion),
            session.declare_subscriber(k.tracks("*"), on_tracks),
        ]

    def _gate_skips(self, sample: zenoh.Sample) -> bool:
        """--motion-gate, before any pixel is copied: skip this frame? A skipped one is published
        as such, for the tracker to predict through, and counted per camera."""
        header = m.decode_header(sample.attachment)
        try:
            camera_id = self.svc.keys.parse(sample.key_expr)[0]
        except ValueError:
            return False
        if header is None or not self._serves(camera_id) or not self._mine(header.seq):
            return False  # the usual path counts and drops it
        reason, info = self.gate.decide(camera_id, header, time.monotonic())
        if reason is not None:
            self.svc.counters[f"gate_{reason}"] += 1
            return False
        msg = skipped_detections(camera_id, header, info.size, self.detector.name, self.svc.instance, time.time_ns())
        self._count_dropped(msg)  # it names the frame's camera, stream and seq
        with self.lock:
            pub = self.publishers.get(camera_id)
            if pub is None:
                pub = self.publishers[camera_id] = self.svc.publisher(self.svc.keys.detections(camera_id), m.Detections)
            pub.put(m.encode(msg))
            self.svc.counters[skip_counter(camera_id)] += 1
        return True
