"""Detector: the service's lossless throughput against a bare ``session.run`` loop and against
an in-process loop of the same preprocess, inference and postprocess code.

All run YOLOX-Nano on the same synthetic frames with the same number of onnxruntime threads
(the service gets them from a real camera process, lossless, as fast as its credits allow).
The service's lossless default on 2 cores is 2 workers of 1 thread each; it is compared with
the bare loop at 2 threads (onnxruntime's default here) and with an in-process loop at 2
threads, as the targets ask, and with a bare loop and an in-process loop laid out as the
service (2 concurrent runs of 1 thread).
"""
from __future__ import annotations

import os
import queue
import signal
import subprocess
import threading
import time

import numpy as np

from shared.procs import free_port
from bench.common import REPO, Row, assets_dir, interleaved, python, ratio_row



def _model_path() -> str:
    return str(assets_dir() / "models" / "yolox_nano.onnx")


def _frames(n: int) -> list[np.ndarray]:
    from services.camera.sources import SyntheticSource

    src = SyntheticSource(640, 480)
    return [src.read() for _ in range(n)]


def _concurrently(callers: int, frames: int, work) -> float:
    """frames/s of ``work(caller, i)`` run ``frames`` times in all, split among ``callers`` threads."""
    def loop(caller: int) -> None:
        for i in range(caller, frames, callers):
            work(caller, i)
    threads = [threading.Thread(target=loop, args=(c,)) for c in range(callers)]
    t0 = time.perf_counter()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return frames / (time.perf_counter() - t0)


def bare_loop(frames: int, threads: int, callers: int = 1) -> float:
    """``session.run`` on a ready tensor; ``callers`` threads share the session."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    session = ort.InferenceSession(_model_path(), opts, providers=["CPUExecutionProvider"])
    tensors = [np.random.default_rng(c).random((1, 3, 416, 416), np.float32) * 255 for c in range(callers)]
    for _ in range(5):
        session.run(None, {"images": tensors[0]})
    return _concurrently(callers, frames, lambda c, _: session.run(None, {"images": tensors[c]}))


def in_process_loop(frames: int, images: list[np.ndarray], threads: int, workers: int = 1) -> float:
    """Detector.detect (preprocess, inference, postprocess) on frames, ``workers`` threads."""
    from services.detector.model import load_model

    detector = load_model(_model_path(), threads=threads)
    detector.warmup(5)
    letterboxes = [detector.preprocessor() for _ in range(workers)]

    def detect(worker: int, i: int) -> None:
        tensor, transform = letterboxes[worker](images[i % len(images)])
        detector.postprocess(detector.infer(tensor), transform)
    return _concurrently(workers, frames, detect)


def service_loop(frames: int, threads: int, workers: int, warmup: int = 20,
                 extra: tuple[str, ...] = ()) -> float:
    """Detections/s of a detector process fed by a lossless camera process."""
    import zenoh

    det_port, cam_port = free_port(), free_port()
    prefix = f"bench{os.getpid()}"
    common = ["--prefix", prefix, "--no-multicast-scouting", "--log-level", "warning"]
    det = subprocess.Popen([python(), "-m", "services", "detector", "--flow", "lossless", "--threads", str(threads),
                            "--workers", str(workers),
                            "--model", _model_path(), "--instance", "bench-det", "-l", f"tcp/127.0.0.1:{det_port}",
                            "-e", f"tcp/127.0.0.1:{cam_port}", *common, *extra], cwd=REPO, start_new_session=True)
    cam = None
    conf = zenoh.Config()
    conf.insert_json5("connect/endpoints", f'["tcp/127.0.0.1:{det_port}"]')
    conf.insert_json5("scouting/multicast/enabled", "false")
    arrivals: queue.SimpleQueue = queue.SimpleQueue()
    try:
        with zenoh.open(conf) as session:
            sub = session.declare_subscriber(f"{prefix}/*/detections", lambda s: arrivals.put(time.perf_counter()))
            deadline = time.monotonic() + 60
            while not any(r.ok for r in session.liveliness().get(f"{prefix}/svc/detector/*", timeout=0.5)):
                if time.monotonic() > deadline or det.poll() is not None:
                    raise RuntimeError("the detector did not become ready")
            cam = subprocess.Popen([python(), "-m", "services", "camera", "--source", "synthetic", "--flow", "lossless",
                                    "--no-loop", "--max-frames", str(frames + warmup), "-l", f"tcp/127.0.0.1:{cam_port}",
                                    "-e", f"tcp/127.0.0.1:{det_port}", *common], cwd=REPO, start_new_session=True)
            stamps = [arrivals.get(timeout=60) for _ in range(frames + warmup)]
            sub.undeclare()
        timed = stamps[warmup:]
        return (len(timed) - 1) / (timed[-1] - timed[0])
    finally:
        for proc in (cam, det):
            if proc is not None and proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
                try:
                    proc.wait(5)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()


def run(quick: bool = False) -> list[Row]:
    reps = 2 if quick else 4
    frames = 100 if quick else 300
    images = _frames(50)
    note = f"YOLOX-Nano 416x416, {frames} frames per rep, {reps} reps"
    # 2 cores: onnxruntime's default is 2 threads. The service's lossless default spends them
    # as 2 workers x 1 thread; "1 worker x 2 threads" is the live layout, shown for comparison.
    values = interleaved({
        "service": lambda: service_loop(frames, threads=1, workers=2),
        "service, 1 worker x 2 threads": lambda: service_loop(frames, threads=2, workers=1),
        "bare session.run, 2 threads": lambda: bare_loop(frames, 2),
        "bare, 2 runs x 1 thread": lambda: bare_loop(frames, 1, callers=2),
        "in-process loop, 2 threads": lambda: in_process_loop(frames, images, 2),
        "in-process, 2 workers x 1 thread": lambda: in_process_loop(frames, images, 1, workers=2),
    }, reps)
    rows = [
        ratio_row("detector", "service (lossless default: 2 workers x 1 thread) vs bare session.run, 2 threads",
                  values, "service", "bare session.run, 2 threads", "fps", min_ratio=0.9, note=note),
        ratio_row("detector", "service vs bare laid out the same (2 concurrent runs x 1 thread)", values,
                  "service", "bare, 2 runs x 1 thread", "fps",
                  note="a stricter anchor than the target's: the bare loop with the service's own layout"),
        ratio_row("detector", "service vs in-process loop (pre, inference, post in turn), 2 threads", values,
                  "service", "in-process loop, 2 threads", "fps", min_ratio=0.95),
        ratio_row("detector", "service vs in-process loop laid out the same (2 workers x 1 thread)", values,
                  "service", "in-process, 2 workers x 1 thread", "fps",
                  note="what the camera process and Zenoh cost when the model already fills both cores"),
        ratio_row("detector", "service 1 worker x 2 threads vs bare session.run, 2 threads", values,
                  "service, 1 worker x 2 threads", "bare session.run, 2 threads", "fps",
                  note="one frame at a time on both cores: why lossless uses one worker per core"),
    ]
    # 1 thread leaves a core for the camera and Zenoh: what the service costs, cores unshared.
    one = interleaved({
        "service": lambda: service_loop(frames, threads=1, workers=1),
        "bare session.run": lambda: bare_loop(frames, 1),
        "in-process loop": lambda: in_process_loop(frames, images, 1),
    }, reps)
    rows += [
        ratio_row("detector", "service vs bare session.run, 1 worker x 1 thread", one, "service",
                  "bare session.run", "fps", min_ratio=0.9),
        ratio_row("detector", "service vs in-process loop, 1 worker x 1 thread", one, "service",
                  "in-process loop", "fps", min_ratio=0.95),
    ]
    return rows
