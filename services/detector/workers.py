"""The detector's worker pool: frames taken, prepared and detected, ``workers`` at a time.

Live: each worker takes the newest frame of ours, prepares and detects it (never prefetch, or a
frame would wait a whole inference before its turn). Lossless: frames wait in line anyway, so
one thread prepares the next while the workers run the model (onnxruntime releases the GIL).
Every thread is a ``Service.worker``: one failure policy (shared/service.py).

The pool is handed its intake (replicas.py's ``LiveIntake`` or lossless_credits.py's
``LosslessIntake``), the model, the publisher (publish.py) and, lossless, what to call when a
frame is finished (``Credits.done``).
"""

from __future__ import annotations

import functools
import queue
import threading
import time
from collections.abc import Callable
from typing import NamedTuple, Protocol

import numpy as np

from services.detector.letterbox import Letterbox, LetterboxTransform
from services.detector.model import Detector
from services.detector.publish import DetectionPublisher
from shared import messages as m
from shared.faults import fault
from shared.frames import frame_image
from shared.service import Service


class Job(NamedTuple):
    """A frame prepared for the model."""

    frame: m.Frame
    tensor: np.ndarray
    transform: LetterboxTransform
    preprocess_ms: float


class Intake(Protocol):
    """Where workers take frames from: the next frame to detect, or None after ``timeout``."""

    def take(self, timeout: float) -> m.Frame | None: ...


TAKE_TIMEOUT_S = 0.05
"""How long a worker waits for a frame before it looks at the stop flag again."""


class WorkerPool:
    """``workers`` frames detected at once on the one model."""

    def __init__(
        self,
        svc: Service,
        detector: Detector,
        intake: Intake,
        publisher: DetectionPublisher,
        *,
        workers: int,
        lossless: bool,
        done: Callable[[m.Frame], None] | None = None,
    ):
        self.svc = svc
        self.detector = detector
        self.intake = intake
        self.publisher = publisher
        self.workers = workers
        self.lossless = lossless
        self._done = done
        self.threads: list[threading.Thread] = []
        # Lossless: a tensor goes back to the free list once the model is done with it:
        # n in the model, one queued, one being filled.
        self._free: queue.SimpleQueue[Letterbox] = queue.SimpleQueue()
        self._ready: queue.SimpleQueue[tuple[Letterbox, Job]] = queue.SimpleQueue()
        self._filling: Letterbox | None = None

    def start(self) -> None:
        """Start the threads (each a ``Service.worker``)."""
        n = self.workers
        if self.lossless:
            for _ in range(n + 2):
                self._free.put(self.detector.preprocessor())
            self.threads = [self.svc.worker("prepare", self._prepare_step)]
            self.threads += [self.svc.worker(f"detect-{i}", self._lossless_step) for i in range(n)]
        else:
            self.threads = [
                self.svc.worker(f"detect-{i}", functools.partial(self._live_step, self.detector.preprocessor()))
                for i in range(n)
            ]

    def join(self, timeout: float = 5.0) -> None:
        for thread in self.threads:
            thread.join(timeout=timeout)

    # -- the steps ---------------------------------------------------------------------------
    def _live_step(self, letterbox: Letterbox) -> None:
        job = self._prepare(self.intake.take(TAKE_TIMEOUT_S), letterbox)
        if job is not None:
            self._finish(job)

    def _prepare_step(self) -> None:
        if self._filling is None:  # a free tensor first, so no frame is held while we wait
            try:
                self._filling = self._free.get(timeout=TAKE_TIMEOUT_S)
            except queue.Empty:
                return
        job = self._prepare(self.intake.take(TAKE_TIMEOUT_S), self._filling)
        if job is not None:
            self._ready.put((self._filling, job))
            self._filling = None

    def _lossless_step(self) -> None:
        try:
            letterbox, job = self._ready.get(timeout=TAKE_TIMEOUT_S)
        except queue.Empty:
            return
        self._finish(job, release=functools.partial(self._free.put, letterbox))

    # -- one frame ---------------------------------------------------------------------------
    def _prepare(self, frame: m.Frame | None, letterbox: Letterbox) -> Job | None:
        """Pixels into the model's input tensor."""
        if frame is None:
            return None
        t0 = time.perf_counter()
        try:
            tensor, transform = letterbox(frame_image(frame))
        except m.DecodeError as exc:
            self.svc.counters["decode_errors"] += 1
            self.svc.warn.warning("jpeg", f"rejected frame {frame.camera_id}/{frame.seq}: {exc}")
            if self.lossless:  # the tracker waits for every seq: say there is nothing in it
                self.publisher.empty(frame)
            self._finished(frame)
            return None
        return Job(frame, tensor, transform, (time.perf_counter() - t0) * 1e3)

    def _finish(self, job: Job, release: Callable[[], None] | None = None) -> None:
        """Detect and publish; ``release()`` hands the input tensor back once the model is done."""
        frame = job.frame
        self._faults()
        try:
            try:
                t0 = time.perf_counter()
                output = self.detector.infer(job.tensor)
                inference_ms = (time.perf_counter() - t0) * 1e3
            finally:
                if release is not None:
                    release()
            self.publisher.detected(frame, output, job.transform, job.preprocess_ms, inference_ms)
        except Exception as exc:  # a frame that breaks the model must not stop the service
            self.svc.counters["handler_errors"] += 1
            self.svc.warn.warning("process", f"frame {frame.camera_id}/{frame.seq} failed: {exc!r}")
        self._finished(frame)

    def _finished(self, frame: m.Frame) -> None:
        if self._done is not None:
            self._done(frame)

    def _faults(self) -> None:
        """Injected faults (shared/faults.py), for the tests that need a slow or a stuck worker."""
        slow = fault("detector.slow_ms")  # a slower machine, for the determinism test
        if slow:
            time.sleep(slow / 1e3)
        stall = fault("detector.stall_after")
        if stall is not None and self.svc.counters["frames_detected"] >= stall:
            self.svc.log.warning("fault: worker stalls (the heartbeat goes on)")
            self.svc.stop_event.wait()  # a worker stuck for good, e.g. in a driver call
