"""Motion gating: its three targets, measured side by side in one run.

1. Static scene: the demo video's empty first frame with fresh sensor noise (sigma 3) in every
   frame, at the demo's 10 fps, for 60 s (15 s with --quick), through ``visionmesh up``
   (camera, detector, tracker) with and without ``--motion``. The detector process's CPU time
   (user + system, psutil) over the same window: gated must be at least 5x lower.
2. The demo video with gating: every frame through the motion core, the gate's decision
   (services/detector/motion_gate.py) and the tracker, in process and in order, against the
   same frames all inferred. YOLOX runs once per frame and both runs read its result (the model
   is deterministic; gating only decides whether a frame's result is used, a skipped frame is
   an empty update, as the tracker service applies a skipped Detections). Still 6 unique
   persons, and at least 98% of the ungated run's person-frames (person tracks reported).
3. The motion core's CPU time per 640x480 frame (the demo's frames resized; one OpenCV thread,
   as the service runs it), running average and MOG2 interleaved; the anchor is YOLOX's inference
   time in this run. The motion service's own CPU per frame (from run 1) is reported beside it.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from bench.common import ChildWatch, Row, assets_dir, interleaved, median
from shared.procs import ManagedProcess, free_port, visionmesh, wait_for

VIDEO = "videos/one-by-one-person-detection.mp4"
FPS = 10
NS = 1_000_000_000


def _frames(limit: int | None = None) -> list[np.ndarray]:
    cap = cv2.VideoCapture(str(assets_dir() / VIDEO))
    frames = []
    while limit is None or len(frames) < limit:
        ok, frame = cap.read()
        if not ok:
            break
        frames.append(frame)
    cap.release()
    return frames


# -- 1. static scene, real processes ------------------------------------------------------------
def _still_folder(out: Path, n: int = 100) -> None:
    background = _frames(1)[0].astype(np.float32)
    rng = np.random.default_rng(0)
    for i in range(n):
        noisy = np.clip(background + rng.normal(0, 3.0, background.shape), 0, 255).astype(np.uint8)
        cv2.imwrite(str(out / f"{i:04d}.png"), noisy)


def _detector_cpu(folder: Path, gated: bool, seconds: float, logs: Path) -> dict[str, float]:
    """CPU seconds a minute of the detector (and the motion stage) on the looping still scene."""
    argv = visionmesh(
        "up",
        "--source",
        str(folder),
        "--fps",
        str(FPS),
        "--services",
        "camera,detector,tracker",
        "--assets",
        str(assets_dir()),
        "--quiet",
        "--http",
        "",
        "--listen",
        f"tcp/127.0.0.1:{free_port()}",
        "--log-level",
        "warning",
    )
    up = ManagedProcess("up-gated" if gated else "up-ungated", argv + (["--motion"] if gated else []), logs)
    watch = ChildWatch(up.pid, "up")
    try:

        def camera_running():
            watch.sample()
            return "cam0" in watch.cpu_s and "detector-0" in watch.cpu_s

        wait_for(camera_running, 120, 0.2, procs=[up], what="the camera")
        time.sleep(3.0)  # past the start: the model is loaded, the background seeded
        watch.sample()
        t0, start = time.monotonic(), dict(watch.cpu_s)
        time.sleep(seconds)
        watch.sample()
        elapsed = time.monotonic() - t0
        out = {
            name: (watch.cpu_s[name] - start.get(name, 0.0)) * 60 / elapsed
            for name in ("detector-0", "motion")
            if name in watch.cpu_s
        }
    finally:
        up.stop(8)
        watch.kill_leftovers()
    print(f"   static scene, {'gated' if gated else 'ungated'}: CPU s/min {out}", file=sys.stderr)
    return out


def static_scene(quick: bool) -> list[Row]:
    seconds = 15.0 if quick else 60.0
    with tempfile.TemporaryDirectory(prefix="vm-motion-bench-") as tmp:
        folder = Path(tmp) / "still"
        folder.mkdir()
        _still_folder(folder)
        runs: dict[str, dict[str, float]] = {}

        def measure(name: str) -> float:
            runs[name] = _detector_cpu(folder, name == "gated", seconds, Path(tmp))
            return runs[name]["detector-0"]

        values = interleaved({name: (lambda n=name: measure(n)) for name in ("gated", "ungated")}, reps=1)
    gated, ungated = median(values["gated"]), median(values["ungated"])
    if ungated < 1.0:  # an idle detector: no frames reached it, so the ratio would mean nothing
        raise RuntimeError(f"the ungated detector used {ungated:.2f} CPU s/min: it detected nothing")
    both = gated + runs["gated"].get("motion", 0.0)
    stage_ms = runs["gated"].get("motion", 0.0) * 1e3 / 60 / FPS  # CPU s/min at FPS frames a second
    note = f"{seconds:.0f} s each of the demo's empty frame with sensor noise at {FPS} fps, via up"
    return [
        Row(
            "motion",
            "static scene: detector CPU, gated",
            gated,
            ungated,
            "ungated detector",
            "s/min",
            "<= 0.2x (5x less)",
            gated <= 0.2 * ungated,
            note,
        ),
        Row(
            "motion",
            "static scene: detector + motion stage CPU",
            both,
            ungated,
            "ungated detector",
            "s/min",
            note="what gating costs in all, the motion stage included",
        ),
        Row(
            "motion",
            "motion stage process CPU per 768x432 frame",
            stage_ms,
            unit="ms",
            note="the whole service: receiving and decoding the frame, the core, publishing",
        ),
    ]


# -- 2. the demo video, in process --------------------------------------------------------------
def _track(dets, motion=None):
    """(unique persons, person-frames, frames inferred) of the tracker over the frames; with
    ``motion`` (a MotionInfo per frame) the gate decides which frames' detections are used."""
    from services.detector.motion_gate import CameraGate, GateConfig, decide
    from services.tracker.byte_tracker import ByteTracker
    from services.tracker.events import EventBuilder

    tracker, events, cam, cfg = ByteTracker(), EventBuilder("cam0"), CameraGate(), GateConfig()
    person_frames, inferred = 0, 0
    for i, (boxes, scores, classes) in enumerate(dets):
        stamp = i * NS // FPS
        use = motion is None or decide(cam, cfg, stamp, motion[i]) is not None
        if use:
            inferred += 1
            if len(scores) and scores.max() >= cfg.confirm_score:
                cam.last_confident_ns = stamp
        else:
            boxes, scores, classes = np.empty((0, 4)), np.empty(0), np.empty(0, np.int64)
        out = tracker.update(boxes, scores, classes, stamp)
        if len(out):
            cam.last_track_ns = stamp
        person_frames += int((out.class_id == 0).sum())
        events.process(out, "cam0", i, stamp)
    events.flush(tracker.flush(), "cam0")
    return events.unique_counts().get(0, 0), person_frames, inferred


def demo_video(quick: bool) -> tuple[list[Row], float]:
    from services.detector.model import load_model
    from services.detector.motion_gate import MotionInfo
    from services.motion.core import MotionDetector

    model = load_model(assets_dir() / "models" / "yolox_nano.onnx")
    model.warmup(2)
    motion_core = MotionDetector()
    dets, motion, inference_ms = [], [], []
    for i, frame in enumerate(_frames()):
        result = model.detect(frame)
        inference_ms.append(result.timings.inference_ms)
        dets.append((result.boxes, result.scores, result.class_ids))
        moving = motion_core(frame)
        motion.append(MotionInfo(i, moving.moving))
    unique_all, frames_all, _ = _track(dets)
    unique_gated, frames_gated, inferred = _track(dets, motion)
    n = len(dets)
    print(
        f"   demo: ungated {unique_all} persons, {frames_all} person-frames; gated {unique_gated},"
        f" {frames_gated}, {inferred} of {n} frames inferred",
        file=sys.stderr,
    )
    rows = [
        Row(
            "motion",
            "demo video gated: unique persons",
            unique_gated,
            unique_all,
            "ungated",
            "",
            "6",
            unique_gated == 6,
            f"ungated counts {unique_all}",
        ),
        Row(
            "motion",
            "demo video gated: person-frames tracked",
            frames_gated,
            frames_all,
            "ungated",
            "",
            ">= 0.98x",
            frames_gated >= 0.98 * frames_all,
        ),
        Row(
            "motion",
            "demo video gated: frames inferred",
            inferred,
            n,
            "every frame",
            "",
            note="the people stand in view for most of the video",
        ),
    ]
    return rows, float(np.median(inference_ms))


# -- 3. the motion core's cost --------------------------------------------------------------------
def motion_cost(quick: bool, inference_ms: float) -> list[Row]:
    from services.motion.core import MotionConfig, MotionDetector

    frames = [cv2.resize(f, (640, 480), interpolation=cv2.INTER_AREA) for f in _frames(150 if quick else 400)]

    def per_frame_ms(background: str) -> float:
        """CPU time (all threads) per frame: on a shared machine the wall clock measures the load."""
        core = MotionDetector(MotionConfig(background=background))
        core(frames[0])
        t0 = time.process_time()
        for frame in frames[1:]:
            core(frame)
        return (time.process_time() - t0) / (len(frames) - 1) * 1e3

    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)  # as the motion service runs it

    values = interleaved(
        {"average": lambda: per_frame_ms("average"), "mog2": lambda: per_frame_ms("mog2")}, reps=3 if quick else 5
    )
    cv2.setNumThreads(threads)
    average, mog2 = median(values["average"]), median(values["mog2"])
    return [
        Row(
            "motion",
            "motion core CPU per 640x480 frame (average)",
            average,
            inference_ms,
            "YOLOX inference",
            "ms",
            "<= 1 ms",
            average <= 1.0,
            "the default background model",
            samples=values,
        ),
        Row("motion", "motion core CPU per 640x480 frame (MOG2)", mog2, average, "running average", "ms"),
        Row(
            "motion",
            "lighting step: frames with false motion",
            _false_motion("average"),
            _false_motion("mog2"),
            "MOG2",
            "of 40",
            note="a 30-level step, sigma 3 noise: average / MOG2",
        ),
    ]


def _false_motion(background: str) -> int:
    from services.motion.core import MotionConfig, MotionDetector

    core = MotionDetector(MotionConfig(background=background))
    still = cv2.resize(_frames(1)[0], (640, 480)).astype(np.float32)
    rng = np.random.default_rng(1)
    count = 0
    for i in range(40):
        img = still + (30 if i >= 20 else 0) + rng.normal(0, 3.0, still.shape)
        count += core(np.clip(img, 0, 255).astype(np.uint8)).moving
    return count


def run(quick: bool = False) -> list[Row]:
    rows, inference_ms = demo_video(quick)
    return static_scene(quick) + rows + motion_cost(quick, inference_ms)
