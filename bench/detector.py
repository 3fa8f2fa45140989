"""Detector: the service's lossless throughput against a bare ``session.run`` loop and against
an in-process loop of the same preprocess, inference and postprocess code, laid out alike.

All run YOLOX-Nano on the same synthetic frames (the service gets them from a real camera
process, lossless, as fast as its credits allow). The targets compare the service with the
two anchors in the service's own layout, its lossless defaults (``workers_for``/``threads_for``:
on 2 cores, 2 workers of 1 thread): the bare loop and the in-process loop then run as many
concurrent frames with as many threads each. The old anchors (one frame at a time on
onnxruntime's default threads, and the 1 worker x 1 thread layout) are kept as information.
"""

from __future__ import annotations

import os
import queue
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from bench.common import Row, assets_dir, interleaved, ratio_row
from shared.procs import ManagedProcess, free_port, stop_all, visionmesh, wait_for
from shared.zsession import closed_config


def _model_path() -> str:
    return str(assets_dir() / "models" / "yolox_nano.onnx")


def _frames(n: int) -> list[np.ndarray]:
    from services.sources.source import SyntheticSource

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


def bare_loop(frames: int, threads: int, callers: int = 1, provider: str = "CPUExecutionProvider") -> float:
    """``session.run`` on a ready tensor; ``callers`` threads share the session."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    session = ort.InferenceSession(_model_path(), opts, providers=[provider])
    tensors = [np.random.default_rng(c).random((1, 3, 416, 416), np.float32) * 255 for c in range(callers)]
    for _ in range(5):
        session.run(None, {"images": tensors[0]})
    return _concurrently(callers, frames, lambda c, _: session.run(None, {"images": tensors[c]}))


def in_process_loop(
    frames: int, images: list[np.ndarray], threads: int, workers: int = 1, providers: list[str] | None = None
) -> float:
    """Detector.detect (preprocess, inference, postprocess) on frames, ``workers`` threads."""
    from services.detector.model import load_model

    detector = load_model(_model_path(), threads=threads, providers=providers)
    detector.warmup(5)
    letterboxes = [detector.preprocessor() for _ in range(workers)]

    def detect(worker: int, i: int) -> None:
        tensor, transform = letterboxes[worker](images[i % len(images)])
        detector.postprocess(detector.infer(tensor), transform)

    return _concurrently(workers, frames, detect)


def service_loop(frames: int, threads: int, workers: int, warmup: int = 20, extra: tuple[str, ...] = ()) -> float:
    """Detections/s of a detector process fed by a lossless camera process."""
    import zenoh

    det_port, cam_port = free_port(), free_port()
    prefix = f"bench{os.getpid()}"
    common = ["--prefix", prefix, "--no-multicast-scouting", "--log-level", "warning"]
    conf = closed_config(connect=[f"tcp/127.0.0.1:{det_port}"])
    arrivals: queue.SimpleQueue = queue.SimpleQueue()
    procs: list[ManagedProcess] = []
    with tempfile.TemporaryDirectory(prefix="bench-detector-") as logs:
        try:
            det = ManagedProcess(
                "detector",
                visionmesh(
                    "detector",
                    "--flow",
                    "lossless",
                    "--threads",
                    str(threads),
                    "--workers",
                    str(workers),
                    "--model",
                    _model_path(),
                    "--instance",
                    "bench-det",
                    "-l",
                    f"tcp/127.0.0.1:{det_port}",
                    "-e",
                    f"tcp/127.0.0.1:{cam_port}",
                    *common,
                    *extra,
                ),
                Path(logs),
            )
            procs.append(det)
            with zenoh.open(conf) as session:
                sub = session.declare_subscriber(f"{prefix}/*/detections", lambda s: arrivals.put(time.perf_counter()))
                wait_for(
                    lambda: any(r.ok for r in session.liveliness().get(f"{prefix}/svc/detector/*", timeout=0.5)),
                    60,
                    procs=[det],
                    what="the detector's liveliness token",
                )
                camera = visionmesh(
                    "camera",
                    "--source",
                    "synthetic",
                    "--flow",
                    "lossless",
                    "--no-loop",
                    "--max-frames",
                    str(frames + warmup),
                    "-l",
                    f"tcp/127.0.0.1:{cam_port}",
                    "-e",
                    f"tcp/127.0.0.1:{det_port}",
                    *common,
                )
                procs.append(ManagedProcess("camera", camera, Path(logs)))
                stamps = [arrivals.get(timeout=60) for _ in range(frames + warmup)]
                sub.undeclare()
        finally:
            stop_all(procs)
    timed = stamps[warmup:]
    return (len(timed) - 1) / (timed[-1] - timed[0])


def service_layout() -> tuple[int, int]:
    """(workers, threads) the detector service takes by default in lossless flow."""
    from services.detector.service import DetectorSettings, threads_for, workers_for

    s = DetectorSettings(flow="lossless")
    return workers_for(s), threads_for(s) or 1


def run(quick: bool = False) -> list[Row]:
    reps = 2 if quick else 4
    frames = 100 if quick else 300
    images = _frames(50)
    workers, threads = service_layout()
    layout = f"{workers} workers x {threads} thread"
    note = f"YOLOX-Nano 416x416, {frames} frames per rep, {reps} reps, interleaved; medians"
    values = interleaved(
        {
            "service": lambda: service_loop(frames, threads=threads, workers=workers),
            f"bare, {workers} runs x {threads} thread": lambda: bare_loop(frames, threads, callers=workers),
            f"in-process, {layout}": lambda: in_process_loop(frames, images, threads, workers=workers),
            # the old layout, one frame at a time on onnxruntime's default threads (2 here)
            "service, 1 worker x 2 threads": lambda: service_loop(frames, threads=2, workers=1),
            "bare session.run, 2 threads": lambda: bare_loop(frames, 2),
            "in-process loop, 2 threads": lambda: in_process_loop(frames, images, 2),
        },
        reps,
    )
    rows = [
        ratio_row(
            "detector",
            f"service ({layout}) vs bare session.run, same layout",
            values,
            "service",
            f"bare, {workers} runs x {threads} thread",
            "fps",
            min_ratio=0.9,
            note=f"{note}; bare: {workers} threads share one session, each calling run on a ready tensor",
        ),
        ratio_row(
            "detector",
            f"service ({layout}) vs in-process loop, same layout",
            values,
            "service",
            f"in-process, {layout}",
            "fps",
            min_ratio=0.95,
            note="each worker: letterbox, run, decode in turn; no camera process, no Zenoh",
        ),
        ratio_row(
            "detector",
            "service vs bare session.run, 2 threads (old anchor)",
            values,
            "service",
            "bare session.run, 2 threads",
            "fps",
            note="information: one frame at a time on both cores, the layout the service avoids",
        ),
        ratio_row(
            "detector",
            "service vs in-process loop, 2 threads (old anchor)",
            values,
            "service",
            "in-process loop, 2 threads",
            "fps",
            note="information",
        ),
        ratio_row(
            "detector",
            "service 1 worker x 2 threads vs bare session.run, 2 threads",
            values,
            "service, 1 worker x 2 threads",
            "bare session.run, 2 threads",
            "fps",
            note="information: one frame at a time on both cores: why lossless uses one worker per core",
        ),
    ]
    # 1 thread leaves a core for the camera and Zenoh: what the service costs, cores unshared.
    one = interleaved(
        {
            "service": lambda: service_loop(frames, threads=1, workers=1),
            "bare session.run": lambda: bare_loop(frames, 1),
            "in-process loop": lambda: in_process_loop(frames, images, 1),
        },
        reps,
    )
    rows += [
        ratio_row(
            "detector",
            "service vs bare session.run, 1 worker x 1 thread",
            one,
            "service",
            "bare session.run",
            "fps",
            note="information: a core left free for the camera and Zenoh",
        ),
        ratio_row(
            "detector",
            "service vs in-process loop, 1 worker x 1 thread",
            one,
            "service",
            "in-process loop",
            "fps",
            note="information",
        ),
    ]
    return rows
