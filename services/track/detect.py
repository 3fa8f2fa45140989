"""A Frame's Detections exactly as the detector service makes them, in process.

The service's own parts do the work: the model (services/detector/model.py), its letterbox, and
``DetectionPublisher.detected`` (services/detector/publish.py), which post-processes with the
``PostOptions`` the service gives it and builds the ``m.Detection`` list. Its "publisher" here
decodes each payload back into a Detections, as the tracker receives it from Zenoh.
"""

from __future__ import annotations

import contextlib
import time
from collections import defaultdict
from collections.abc import Iterator
from typing import cast

from services.detector.model import Detector
from services.detector.publish import DetectionPublisher, PostOptions
from shared import messages as m
from shared.frames import frame_image
from shared.service import Service


class LocalService:
    """What ``DetectionPublisher`` uses of its ``Service``: ``counters``, ``guard`` and
    ``instance``, without a Zenoh session. Unlike the service's guard, an error is raised."""

    def __init__(self, instance: str):
        self.instance = instance
        self.counters: defaultdict[str, int] = defaultdict(int)

    @contextlib.contextmanager
    def guard(self, what: str) -> Iterator[None]:
        yield


class Received:
    """The publisher's end: each payload decoded as the tracker decodes it."""

    def __init__(self) -> None:
        self.last: m.Detections | None = None

    def put(self, payload: bytes) -> None:
        self.last = m.decode(payload, m.Detections)


class LocalDetector:
    """One Frame in, its Detections out, with the time of each stage in milliseconds."""

    def __init__(self, detector: Detector, instance: str = "track"):
        self.detector = detector
        self.letterbox = detector.preprocessor()
        self.received = Received()
        # DetectionPublisher is typed with the Zenoh Service; it touches only what LocalService has.
        svc = cast(Service, LocalService(instance))
        options = PostOptions.of(detector.defaults)  # the service's defaults: no --score, --iou ...
        self.publisher = DetectionPublisher(svc, detector, options, None, lambda _camera: self.received)

    def detect(self, frame: m.Frame) -> m.Detections:
        """As the detector's worker does it (services/detector/workers.py): prepare, infer, publish."""
        t0 = time.perf_counter()
        tensor, transform = self.letterbox(frame_image(frame))
        preprocess_ms = (time.perf_counter() - t0) * 1e3
        t0 = time.perf_counter()
        output = self.detector.infer(tensor)
        inference_ms = (time.perf_counter() - t0) * 1e3
        self.publisher.detected(frame, output, transform, preprocess_ms, inference_ms)
        msg, self.received.last = self.received.last, None
        if msg is None:
            raise RuntimeError(f"the detector published nothing for frame {frame.seq}")
        return msg
