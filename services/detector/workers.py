"""The detector's worker pool: frames taken, prepared and detected, ``workers`` at a time.

Live: each worker takes the newest frame, prepares and detects it. Lossless: one thread
prepares the next frame while the workers run the model. A mixin of DetectorService
(service.py), which owns the model, the inbox, the credits (lossless_credits.py), the replica
split (replicas.py), the gate (gating.py) and publishing.
"""

from __future__ import annotations

import functools
import queue
import threading
import time

from shared import messages as m
from shared.faults import fault
from shared.frames import frame_image
from shared.rates import RateWindow


class WorkerPool:
    """The detector's worker threads (a mixin of DetectorService)."""

    def run(self) -> int:
        """Start the workers, refresh credits and gauges until stopped, then join the workers."""
        self.svc.ready()
        n = self.workers
        if self.lossless:
            # Frames wait in line anyway: one thread prepares the next while the workers run
            # the model (onnxruntime releases the GIL). A tensor goes back to the free list
            # once the model is done with it: n in the model, one queued, one being filled.
            free: queue.SimpleQueue = queue.SimpleQueue()
            for _ in range(n + 2):
                free.put(self.detector.preprocessor())
            ready: queue.SimpleQueue = queue.SimpleQueue()
            threads = [threading.Thread(target=self._prepare_loop, args=(free, ready), name="prepare")]
            threads += [
                threading.Thread(target=self._lossless_worker, args=(free, ready), name=f"detect-{i}") for i in range(n)
            ]
        else:
            # Live: never prefetch, or a frame would wait a whole inference before its turn.
            threads = [threading.Thread(target=self._live_worker, name=f"detect-{i}") for i in range(n)]
        for t in threads:
            t.daemon = True
            t.start()
        rate, counted = RateWindow(), self.svc.counters["frames_detected"]
        while not self.svc.stop_event.wait(self.s.credit_interval_s if self.lossless else 0.25):
            if self.lossless:
                self._send_credits()  # a refresh: credits are states, so a lost one heals
            done = self.svc.counters["frames_detected"]
            fps, counted = rate.tick(done - counted), done
            if fps is not None:
                self.svc.gauges["fps"] = fps
                self._update_gauges()
        for t in threads:
            t.join(timeout=5)
        return 0

    def _live_worker(self) -> None:
        letterbox = self.detector.preprocessor()
        while not self.svc.stop_event.is_set():
            job = self._prepare(self._take(0.05), letterbox)
            if job is not None:
                self._finish(*job)

    def _prepare_loop(self, free: queue.SimpleQueue, ready: queue.SimpleQueue) -> None:
        letterbox = None
        while not self.svc.stop_event.is_set():
            if letterbox is None:  # a free tensor first, so no frame is held while we wait
                try:
                    letterbox = free.get(timeout=0.05)
                except queue.Empty:
                    continue
            job = self._prepare(self._take(0.05), letterbox)
            if job is not None:
                ready.put((letterbox, job))
                letterbox = None

    def _lossless_worker(self, free: queue.SimpleQueue, ready: queue.SimpleQueue) -> None:
        while not self.svc.stop_event.is_set():
            try:
                letterbox, job = ready.get(timeout=0.05)
            except queue.Empty:
                continue
            self._finish(*job, release=functools.partial(free.put, letterbox))

    def _next_sample(self, timeout: float):
        if self.lossless:
            try:
                return self.inbox.get(timeout=timeout)
            except queue.Empty:
                return None
        return self.latest.take(timeout)

    def _take(self, timeout: float) -> m.Frame | None:
        """The next frame this replica should detect, or None."""
        sample = self._next_sample(timeout)
        if sample is None:
            return None
        if self.gate is not None and self._gate_skips(sample):
            return None
        frame = self.svc.decode(sample, m.Frame)
        if frame is None or not self._serves(frame.camera_id):
            return None
        if not self.lossless:
            if not self._mine(frame.seq):  # the split changed since the callback's check
                self.svc.counters["frames_for_other_replicas"] += 1
                return None
            self._count_dropped(frame)
        else:
            with self.givers_lock:
                giver = self.givers.get(frame.camera_id)
                if giver is None:  # frames before the camera's token reached us
                    giver = self._add_camera(frame.camera_id)
                giver.on_frame(frame.stream, frame.seq)
        return frame

    def _prepare(self, frame: m.Frame | None, letterbox):
        """Pixels into the model's input tensor: (frame, tensor, transform, preprocess_ms)."""
        if frame is None:
            return None
        t0 = time.perf_counter()
        try:
            tensor, transform = letterbox(frame_image(frame))
        except m.DecodeError as exc:
            self.svc.counters["decode_errors"] += 1
            self.svc.warn.warning("jpeg", f"rejected frame {frame.camera_id}/{frame.seq}: {exc}")
            if self.lossless:  # the tracker waits for every seq: say there is nothing in it
                self._publish_detections(frame, [], 0.0, 0.0, 0.0)
            self._done(frame)
            return None
        return frame, tensor, transform, (time.perf_counter() - t0) * 1e3

    def _finish(self, frame: m.Frame, tensor, transform, preprocess_ms: float, release=None) -> None:
        """Detect and publish; ``release()`` hands the input tensor back once the model is done."""
        slow = fault("detector.slow_ms")  # a slower machine, for the determinism test
        if slow:
            time.sleep(slow / 1e3)
        stall = fault("detector.stall_after")
        if stall is not None and self.svc.counters["frames_detected"] >= stall:
            self.svc.log.warning("fault: worker stalls (the heartbeat goes on)")
            self.svc.stop_event.wait()  # a worker stuck for good, e.g. in a driver call
        try:
            try:
                t0 = time.perf_counter()
                output = self.detector.infer(tensor)
                inference_ms = (time.perf_counter() - t0) * 1e3
            finally:
                if release is not None:
                    release()
            self._publish(frame, output, transform, preprocess_ms, inference_ms)
        except Exception as exc:  # a frame that breaks the model must not stop the service
            with self.lock:
                self.svc.counters["handler_errors"] += 1
            self.svc.warn.warning("process", f"frame {frame.camera_id}/{frame.seq} failed: {exc!r}")
        self._done(frame)
