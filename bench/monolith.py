"""The pipeline's work in one process, no Zenoh: the anchor of bench/pipeline.py.

It runs the project's own cores (cv2 decoding as the camera does, the detector's letterbox,
model and decoding, the tracker's reorder window, ByteTracker and EventBuilder) laid out as
``visionmesh up`` lays out the services (services.up.launcher.detector_layout), so that the
pipeline is compared with the same parallelism and the same work, and only the distribution
differs:

- ``lossless``: a reader thread (the camera), a prepare thread filling letterbox tensors (the
  detector's), ``workers`` threads running the model and its decoding, and the tracker in the
  main thread, fed in seq order through the same Reorderer the tracker service uses.
- ``live``: the source paced at its own rate, each frame stamped when it is handed on (as the
  camera stamps it), detected and tracked one after the other; its latency is the time from
  that stamp to the tracks being out.

    python -m bench.monolith lossless VIDEO [--max-frames N] [--workers W] [--threads T]   (JSON)
    python -m bench.monolith live VIDEO --seconds S [--skip N]                              (JSON)
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import sys
import threading
import time

import cv2
import numpy as np

from bench.common import assets_dir, peak_rss_mb
from services.up.launcher import detector_layout
from shared.procs import usable_cpus

SKIP = 20
"""Frames done before the clock starts: the first inferences are slow (allocations)."""
_END = None


def _open(threads: int | None):
    from services.detector.model import load_model
    from services.tracker.byte_tracker import ByteTracker, TrackerConfig
    from services.tracker.events import EventBuilder
    from shared import assets

    # What the detector and tracker services do: the same model and settings, the same warm-up
    # (the tracker's core has nothing to warm).
    detector = load_model(assets.resolve("yolox_nano", str(assets_dir())), threads=threads)
    detector.warmup(2)
    return detector, ByteTracker(TrackerConfig()), EventBuilder("cam0")


def _reader(video: str, max_frames: int, out: queue.Queue) -> None:
    cap = cv2.VideoCapture(video)
    seq = 0
    while not max_frames or seq < max_frames:
        ok, image = cap.read()
        if not ok:
            break
        out.put((seq, image))
        seq += 1
    cap.release()
    out.put(_END)


def _figures(done_at: list[float], cpu_at: list[float], inference_ms: list[float]) -> dict:
    """A finite run's figures from each tracked frame's wall and CPU clock: rates from the SKIPth."""
    frames_timed = len(done_at) - SKIP
    return {
        "frames": len(done_at),
        "fps": frames_timed / (done_at[-1] - done_at[SKIP - 1]),
        "cpu_ms_per_frame": (cpu_at[-1] - cpu_at[SKIP - 1]) * 1e3 / frames_timed,
        "cpu_s": time.process_time(),
        "peak_rss_mb": peak_rss_mb(os.getpid()),
        "inference_ms_mean": sum(inference_ms) / len(inference_ms),
    }


def lossless(video: str, max_frames: int = 0, workers: int = 0, threads: int = 0) -> dict:
    """Every frame of ``video``, ``workers`` detected at once; fps from the SKIPth tracked frame."""
    from services.tracker.reorder import Reorderer

    default_workers, default_threads = detector_layout("lossless", 1)
    workers, threads = workers or default_workers, threads or default_threads
    detector, tracker, events = _open(threads)
    frames: queue.Queue = queue.Queue(maxsize=workers + 2)  # the camera's frames in flight
    free: queue.SimpleQueue = queue.SimpleQueue()
    for _ in range(workers + 2):  # as the service: n in the model, one queued, one being filled
        free.put(detector.preprocessor())
    ready: queue.Queue = queue.Queue()
    results: queue.SimpleQueue = queue.SimpleQueue()

    def prepare() -> None:
        while (item := frames.get()) is not _END:
            seq, image = item
            letterbox = free.get()
            t0 = time.perf_counter()
            tensor, transform = letterbox(image)
            ready.put((seq, letterbox, tensor, transform, (time.perf_counter() - t0) * 1e3))
        for _ in range(workers):
            ready.put(_END)

    def detect() -> None:
        while (job := ready.get()) is not _END:
            seq, letterbox, tensor, transform, _ = job
            t0 = time.perf_counter()
            output = detector.infer(tensor)
            inference_ms = (time.perf_counter() - t0) * 1e3
            free.put(letterbox)
            results.put((seq, detector.postprocess(output, transform), inference_ms))
        results.put(_END)

    threads_ = [
        threading.Thread(target=_reader, args=(video, max_frames, frames), daemon=True),
        threading.Thread(target=prepare, daemon=True),
    ]
    threads_ += [threading.Thread(target=detect, daemon=True) for _ in range(workers)]
    for t in threads_:
        t.start()
    reorder = Reorderer(wait_for_gaps=True)
    done_at, cpu_at, inference, order = [], [], [], []
    ended = 0

    def track(item) -> None:
        seq, result, inference_ms = item
        order.append(seq)
        stamp = time.time_ns()
        out = tracker.update(result.boxes, result.scores, result.class_ids, stamp)
        events.process(out, "cam0", seq, stamp)
        inference.append(inference_ms)
        done_at.append(time.perf_counter())
        cpu_at.append(time.process_time())

    while ended < workers:
        item = results.get()
        if item is _END:
            ended += 1
            continue
        for ready_item in reorder.push(item[0], item, time.monotonic()):
            track(ready_item)
    for ready_item in reorder.flush():
        track(ready_item)
    for t in threads_:
        t.join(5)
    return {
        **_figures(done_at, cpu_at, inference),
        "workers": workers,
        "threads": threads,
        "in_seq_order": order == list(range(len(order))),
    }


def serial(video: str, max_frames: int = 0, threads: int | None = None) -> dict:
    """The old anchor, for information: one frame at a time (read, detect, track) in one thread."""
    detector, tracker, events = _open(threads)
    cap = cv2.VideoCapture(video)
    done_at: list[float] = []
    cpu_at: list[float] = []
    inference: list[float] = []
    while not max_frames or len(done_at) < max_frames:
        ok, image = cap.read()
        if not ok:
            break
        stamp = time.time_ns()
        result = detector.detect(image)
        out = tracker.update(result.boxes, result.scores, result.class_ids, stamp)
        events.process(out, "cam0", len(done_at), stamp)
        inference.append(result.timings.inference_ms)
        done_at.append(time.perf_counter())
        cpu_at.append(time.process_time())
    cap.release()
    return _figures(done_at, cpu_at, inference)


def live(video: str, seconds: float, skip: int = SKIP) -> dict:
    """Paced at the video's rate, looping; capture stamp to tracks out, over ``seconds`` after
    ``skip`` frames. The detector gets the live layout of ``up`` (one frame at a time)."""
    _, threads = detector_layout("live", 1)
    detector, tracker, events = _open(threads)
    cap = cv2.VideoCapture(video)
    period = 1.0 / (cap.get(cv2.CAP_PROP_FPS) or 10.0)
    latency, parts, inference = [], [], []
    next_t, seq, started = time.monotonic(), 0, None
    while started is None or time.monotonic() - started < seconds:
        ok, image = cap.read()
        if not ok:  # loop, as up does with a file
            cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
            continue
        time.sleep(max(0.0, next_t - time.monotonic()))
        now = time.monotonic()
        next_t = next_t + period if now - next_t < period else now + period
        stamp = time.time_ns()
        result = detector.detect(image)
        out = tracker.update(result.boxes, result.scores, result.class_ids, stamp)
        events.process(out, "cam0", seq, stamp)
        done = time.time_ns()
        seq += 1
        if seq == skip:
            started = time.monotonic()
        if started is not None:
            t = result.timings
            latency.append((done - stamp) / 1e6)
            inference.append(t.inference_ms)
            parts.append((t.preprocess_ms + t.postprocess_ms, (done - stamp) / 1e6 - t.total_ms))
    cap.release()
    return {
        "frames": len(latency),
        "tracks_p50": float(np.median(latency)),
        "tracks_p95": float(np.percentile(latency, 95)),
        "inference_ms_p50": float(np.median(inference)),
        "inference_ms_mean": float(np.mean(inference)),
        "pre_post_ms": float(np.median([p[0] for p in parts])),
        "tracker_ms": float(np.median([p[1] for p in parts])),
        "threads": threads,
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.monolith", description=__doc__.splitlines()[0])
    p.add_argument("mode", choices=["lossless", "serial", "live"])
    p.add_argument("video")
    p.add_argument("--max-frames", type=int, default=0)
    p.add_argument("--workers", type=int, default=0)
    p.add_argument("--threads", type=int, default=0)
    p.add_argument("--seconds", type=float, default=10.0)
    a = p.parse_args(argv)
    if a.mode == "lossless":
        out = lossless(a.video, a.max_frames, a.workers, a.threads)
    elif a.mode == "serial":
        out = serial(a.video, a.max_frames, a.threads or None)
    else:
        out = live(a.video, a.seconds)
    out["cpus"] = usable_cpus()
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
