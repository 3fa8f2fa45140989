"""Stand-ins for a detector part's collaborators, so each part is tested alone, in process,
without Zenoh or onnxruntime (as dora tests a node's logic with a mock node): a Service that
only counts, samples as a subscription would hand them over, a model that finds what it is told,
and publishers that keep what they are given."""

from __future__ import annotations

import contextlib
import logging
import threading
from collections import defaultdict
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import zenoh

from services.detector.letterbox import LetterboxTransform
from services.detector.model import Detections
from shared import messages as m
from shared.keys import Keys
from shared.service import RateLimitedLog


class Bytes(bytes):
    """A payload or attachment as zenoh hands it over (``to_bytes()``)."""

    def to_bytes(self) -> bytes:
        return bytes(self)


@dataclass
class FakeSample:
    """A zenoh.Sample as a part reads it (the helpers below hand it out typed Any: a stand-in)."""

    key_expr: str
    payload: Bytes = Bytes(b"")
    attachment: Bytes | None = None
    kind: zenoh.SampleKind = field(default_factory=lambda: zenoh.SampleKind.PUT)
    encoding: str = ""


def frame_sample(frame: m.Frame, attachment: bool = True, prefix: str = "vm") -> Any:
    """A Frame as the frame subscription gets it, with its FrameHeader attachment."""
    header = m.encode_header(m.FrameHeader(frame.seq, frame.stamp_ns, "", frame.stream)) if attachment else None
    return FakeSample(
        f"{prefix}/{frame.camera_id}/frame",
        Bytes(m.encode(frame)),
        None if header is None else Bytes(header),
        encoding=m.Frame.wire_encoding(),
    )


def token_sample(service: str, instance: str, alive: bool = True) -> Any:
    kind = zenoh.SampleKind.PUT if alive else zenoh.SampleKind.DELETE
    return FakeSample(f"vm/svc/{service}/{instance}", kind=kind)


def header_of(frame: m.Frame) -> m.FrameHeader:
    return m.FrameHeader(frame.seq, frame.stamp_ns, "", frame.stream)


class FakeService:
    """What a part uses of shared.service.Service: identity, counters, guards, decoding, workers.
    ``worker`` records each step instead of starting a thread: the test calls ``steps[name]()``."""

    def __init__(self, instance: str = "det"):
        self.instance = instance
        self.keys = Keys("vm")
        self.counters: dict[str, int] = defaultdict(int)
        self.gauges: dict[str, float] = {}
        self.info: dict[str, str] = {}
        self.log = logging.getLogger("test.fake")
        self.warn = RateLimitedLog(self.log)
        self.stop_event = threading.Event()
        self.steps: dict = {}

    @contextlib.contextmanager
    def guard(self, what: str):
        try:
            yield
        except Exception as exc:  # noqa: BLE001  as Service.guard: counted and swallowed
            self.counters[f"{what}_errors"] += 1
            self.info["last_error"] = repr(exc)

    def decode(self, sample, expected):
        try:
            return m.decode(sample.payload, expected)
        except m.DecodeError:
            self.counters["decode_errors"] += 1
            return None

    def worker(self, name, step, *, max_failures=20):
        self.steps[name] = step
        return threading.Thread(target=lambda: None)


@dataclass
class FakePublisher:
    key: str
    sent: list = field(default_factory=list)
    undeclared: bool = False

    def put(self, payload, **_) -> None:
        self.sent.append(bytes(payload))

    def undeclare(self) -> None:
        self.undeclared = True


class Publishers:
    """``open_publisher`` for a part: one FakePublisher per camera, all kept."""

    def __init__(self, kind: str = "detections"):
        self.kind = kind
        self.opened: list[FakePublisher] = []

    def __call__(self, camera_id: str) -> FakePublisher:
        pub = FakePublisher(f"vm/{camera_id}/{self.kind}")
        self.opened.append(pub)
        return pub

    def messages(self, msg_type=m.Detections) -> list:
        return [m.decode(p, msg_type) for pub in self.opened for p in pub.sent]


class FakeModel:
    """A model that 'finds' ``boxes`` (source pixels) with ``scores`` in every frame."""

    name = "fake"
    family = "yolox"
    defaults = {"score": 0.3, "iou": 0.45, "agnostic": True}
    labels = ["person", "car"]

    class session:  # noqa: N801  as onnxruntime's InferenceSession answers the service
        @staticmethod
        def get_providers():
            return ["FakeExecutionProvider"]

    def __init__(self, boxes=((10.0, 20.0, 50.0, 110.0),), scores=(0.9,), fail: bool = False):
        self.boxes = np.array(boxes, np.float32).reshape(-1, 4)
        self.scores = np.array(scores, np.float32)
        self.fail = fail
        self.inferred = 0

    def preprocessor(self):
        def letterbox(image):
            h, w = image.shape[:2]
            return np.zeros((1, 3, 8, 8), np.float32), LetterboxTransform(1.0, 0, 0, w, h)

        return letterbox

    def class_ids_for(self, names):
        return {self.labels.index(n) for n in names}

    def infer(self, tensor):
        if self.fail:
            raise RuntimeError("the model broke")
        self.inferred += 1
        return np.zeros(1)

    def postprocess(self, output, transform, **options) -> Detections:
        n = len(self.boxes)
        return Detections(self.boxes, self.scores, np.zeros(n, np.int64), self.labels, transform.src_w, transform.src_h)


def frame(seq: int = 0, camera_id: str = "cam0", stamp_ns: int | None = None, stream: str = "s1") -> m.Frame:
    """A small raw frame."""
    pixels = np.zeros((120, 160, 3), np.uint8)
    return m.Frame(
        camera_id=camera_id,
        seq=seq,
        stamp_ns=stamp_ns if stamp_ns is not None else 1_000_000_000 + seq * 100_000_000,
        width=160,
        height=120,
        encoding="bgr8",
        data=pixels.data.cast("B"),
        stream=stream,
    )
