"""The detector's output: a frame's Detections built, given 3D, encoded and put, and counted.

One publisher per camera, in a bounded map (``evicted.publishers``): a flood of invented camera
ids costs at most ``max_cameras`` publishers. Workers publish in turn under one lock, so the
counters are exact. The three frame counts stay separate, each as a total and per camera
(``<name>.<camera>``, shared.handlers.CameraCounts), and the monitor reads them:

* ``frames_detected``: frames the model ran on (or, lossless, an undecodable one said empty);
* ``frames_gate_skipped``: frames the motion gate let go, published as skipped;
* ``frames_dropped`` is the live split's (services/detector/replicas.py): frames of ours that
  never reached a worker.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from services.detector.model import Detector
from shared import messages as m
from shared.handlers import BoundedMap, CameraCounts
from shared.service import Service, about_frame


class Putter(Protocol):
    """What a publisher is to this part: ``put(payload)`` (a ``zenoh.Publisher``)."""

    def put(self, payload: bytes) -> object: ...


class Localizer(Protocol):
    """The 3D step (services/detector/localize.py): fills a Detections' 3D fields in place."""

    def fill(self, msg: m.Detections) -> None: ...


@dataclass(frozen=True)
class PostOptions:
    """How the model's raw output becomes detections (``--score``, ``--iou``, ...)."""

    score: float
    iou: float
    agnostic: bool
    max_det: int = 300
    classes: frozenset[int] | None = None

    @classmethod
    def of(
        cls,
        defaults: dict[str, float | bool],
        *,
        score: float | None = None,
        iou: float | None = None,
        per_class_nms: bool | None = None,
        max_det: int = 300,
        classes: set[int] | None = None,
    ) -> PostOptions:
        """What is not set follows the model family's ``defaults``, as its own tools do."""
        return cls(
            score=float(defaults["score"] if score is None else score),
            iou=float(defaults["iou"] if iou is None else iou),
            agnostic=bool(defaults["agnostic"] if per_class_nms is None else not per_class_nms),
            max_det=max_det,
            classes=None if classes is None else frozenset(classes),
        )


def open_detections_publisher(svc: Service, lossless: bool, camera_id: str) -> Putter:
    """The publisher of a camera's Detections (``functools.partial`` it into ``open_publisher``)."""
    return svc.publisher(svc.keys.detections(camera_id), m.Detections, lossless=lossless)


class DetectionPublisher:
    """Detections out, on ``vm/<cam>/detections``: built from the model's output (``detected``),
    empty (``empty``) or gate-skipped (``skipped``)."""

    def __init__(
        self,
        svc: Service,
        detector: Detector,
        options: PostOptions,
        localizer: Localizer | None,
        open_publisher: Callable[[str], Putter],
        *,
        on_inferred: Callable[[str, int, float], None] | None = None,
        counts: CameraCounts | None = None,
        max_cameras: int = 256,
    ):
        """``open_publisher(camera_id)``: a publisher for that camera's Detections;
        ``on_inferred(camera_id, stamp_ns, best_score)``: told of every inference (the gate);
        ``counts``: where the frame counts go (shared with the split; default: its own)."""
        self.svc = svc
        self.counts = counts or CameraCounts(svc.counters)
        self.detector = detector
        self.options = options
        self.localizer = localizer
        self._open = open_publisher
        self._on_inferred = on_inferred
        self._lock = threading.Lock()
        self._pubs: BoundedMap[str, Putter] = BoundedMap(max_cameras, on_evict=self._evicted)
        self.inference_ms: deque[float] = deque(maxlen=200)

    def _evicted(self, _camera_id: str, pub: Putter) -> None:
        self.svc.counters["evicted.publishers"] += 1
        undeclare = getattr(pub, "undeclare", None)
        if undeclare is not None:
            with self.svc.guard("undeclare"):
                undeclare()

    def detected(self, frame: m.Frame, output, transform, preprocess_ms: float, inference_ms: float) -> None:
        """Post-process the model's ``output`` for ``frame`` and publish its Detections."""
        o = self.options
        t0 = time.perf_counter()
        result = self.detector.postprocess(
            output, transform, score=o.score, iou=o.iou, agnostic=o.agnostic, max_det=o.max_det, classes=o.classes
        )
        postprocess_ms = (time.perf_counter() - t0) * 1e3
        self.inference_ms.append(inference_ms)
        if self._on_inferred is not None:
            self._on_inferred(frame.camera_id, frame.stamp_ns, float(np.max(result.scores, initial=0.0)))
        detections = [
            m.Detection(class_id=int(c), label=result.label(int(c)), score=float(sc), box=[float(v) for v in box])
            for box, sc, c in zip(result.boxes.tolist(), result.scores.tolist(), result.class_ids.tolist())
        ]
        self._send(frame, detections, preprocess_ms, inference_ms, postprocess_ms)

    def empty(self, frame: m.Frame) -> None:
        """Publish that ``frame`` has nothing in it (lossless: the tracker waits for every seq)."""
        self._send(frame, [], 0.0, 0.0, 0.0)

    def _send(
        self,
        frame: m.Frame,
        detections: list[m.Detection],
        preprocess_ms: float,
        inference_ms: float,
        postprocess_ms: float,
    ) -> None:
        msg = m.Detections(
            **about_frame(frame),
            model=self.detector.name,
            instance=self.svc.instance,
            preprocess_ms=preprocess_ms,
            inference_ms=inference_ms,
            postprocess_ms=postprocess_ms,
            publish_ns=time.time_ns(),
            frame_read_ns=frame.read_ns,
            detections=detections,
        )
        if self.localizer is not None:
            self.localizer.fill(msg)  # 3D where the camera sends depth
        self._put(msg, "frames_detected")

    def skipped(self, msg: m.Detections) -> None:
        """Publish a frame the motion gate skipped (``skipped=True``, no detections)."""
        self._put(msg, "frames_gate_skipped")

    def _put(self, msg: m.Detections, count: str) -> None:
        payload = m.encode(msg)
        with self._lock:
            pub = self._pubs.get(msg.camera_id)
            if pub is None:
                pub = self._pubs[msg.camera_id] = self._open(msg.camera_id)
            with self.svc.guard("publish"):
                pub.put(payload)
            self.counts.add(count, msg.camera_id)
