"""Detector: the service's lossless throughput against a bare ``session.run`` loop and against
an in-process loop of the same preprocess, inference and postprocess code.

All three run YOLOX-Nano with the same onnxruntime thread count on the same synthetic frames
(the service gets them from a real camera process, lossless, as fast as its credits allow).
"""
from __future__ import annotations

import os
import queue
import signal
import subprocess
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


def bare_loop(frames: int, threads: int) -> float:
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    session = ort.InferenceSession(_model_path(), opts, providers=["CPUExecutionProvider"])
    tensor = np.random.default_rng(0).random((1, 3, 416, 416), np.float32) * 255
    for _ in range(5):
        session.run(None, {"images": tensor})
    t0 = time.perf_counter()
    for _ in range(frames):
        session.run(None, {"images": tensor})
    return frames / (time.perf_counter() - t0)


def in_process_loop(frames: int, images: list[np.ndarray], threads: int) -> float:
    from services.detector.model import load_model

    detector = load_model(_model_path(), threads=threads)
    detector.warmup(5)
    t0 = time.perf_counter()
    for i in range(frames):
        detector.detect(images[i % len(images)])
    return frames / (time.perf_counter() - t0)


def service_loop(frames: int, threads: int, warmup: int = 20, extra: tuple[str, ...] = ()) -> float:
    """Detections/s of a detector process fed by a lossless camera process."""
    import zenoh

    det_port, cam_port = free_port(), free_port()
    prefix = f"bench{os.getpid()}"
    common = ["--prefix", prefix, "--no-multicast-scouting", "--log-level", "warning"]
    det = subprocess.Popen([python(), "-m", "services", "detector", "--flow", "lossless", "--threads", str(threads),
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
    rows = []
    # 2 threads is onnxruntime's default here and the target; 1 thread leaves a core for the
    # camera and Zenoh, which shows what the service itself costs when cores are not shared.
    for threads in (2, 1):
        values = interleaved({
            "service": lambda: service_loop(frames, threads),
            "bare session.run": lambda: bare_loop(frames, threads),
            "in-process loop": lambda: in_process_loop(frames, images, threads),
        }, reps)
        note = f"YOLOX-Nano 416x416, {frames} frames per rep, {reps} reps"
        rows += [
            ratio_row("detector", f"service vs bare session.run, {threads} thr", values, "service",
                      "bare session.run", "fps", min_ratio=0.9, note=note if threads == 2 else ""),
            ratio_row("detector", f"service vs in-process loop, {threads} thr", values, "service",
                      "in-process loop", "fps", min_ratio=0.95),
        ]
    return rows
