"""The four-process pipeline against a monolith running the same detector and tracker code.

fps: ``visionmesh up --mode lossless --no-loop`` on the demo video, against one process that
reads the frames with cv2 and calls Detector.detect, ByteTracker.update and
EventBuilder.process in a loop (no Zenoh). The pipeline runs as ``up`` lays it out (lossless: a
single-threaded detector worker per core), the monolith with onnxruntime's default threads; a
second pair runs both one frame at a time on one thread, to tell the cost of the processes
apart from that of sharing the cores. Each run is a fresh process, the
alternatives alternate, and both clocks start once SKIP frames are done, so model loading,
warm-up and process start-up count on neither side.

latency: ``visionmesh up`` live at the video's 10 fps; the monitor's end-to-end latency
(capture stamp to the tracks arriving at the monitor) against the mean inference time of the
same frames, over the same window.

    python -m bench.pipeline --monolith VIDEO [--max-frames N] [--threads T]   (one run, JSON)
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import zenoh

from bench._procs import (ChildWatch, Proc, camera_stats, free_port, http_json, retry_port_clash,
                          visionmesh, wait_for)
from bench.common import REPO, Row, assets_dir, interleaved, median, peak_rss_mb, python, ratio_row
from shared import messages as m

BENCH = "pipeline"
SKIP = 20
"""Frames done before either clock starts: the first inferences are slow (allocations)."""
POLL_S = 0.2
SERVICES = ("cam0", "detector-0", "tracker", "monitor", "launcher")


def video() -> Path:
    return assets_dir() / "videos" / "one-by-one-person-detection.mp4"


def up_argv(http_port: int, *extra: str) -> list[str]:
    return visionmesh("up", "--source", str(video()), "--assets", str(assets_dir()), "--quiet",
                      "--http", f"127.0.0.1:{http_port}", *extra)


# -- the monolith ----------------------------------------------------------------------------------
def monolith(video_path: str, max_frames: int, threads: int | None) -> dict:
    """One process, one loop: read, detect, track, events."""
    import cv2

    from services.detector.model import load_model
    from services.tracker.byte_tracker import ByteTracker, TrackerConfig
    from services.tracker.events import EventBuilder
    from shared import assets

    # What the detector service does: the same model and settings, the same warm-up.
    detector = load_model(assets.resolve("yolox_nano", str(assets_dir())), threads=threads)
    detector.warmup(2)
    tracker, events = ByteTracker(TrackerConfig()), EventBuilder("cam0")
    cap = cv2.VideoCapture(video_path)
    done_at, cpu_at, inference = [], [], []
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
    frames = len(done_at) - SKIP
    return {"frames": len(done_at), "fps": frames / (done_at[-1] - done_at[SKIP - 1]),
            "cpu_ms_per_frame": (cpu_at[-1] - cpu_at[SKIP - 1]) * 1e3 / frames,
            "cpu_s": time.process_time(), "peak_rss_mb": peak_rss_mb(os.getpid()),
            "inference_ms_mean": sum(inference) / len(inference)}


def run_monolith(max_frames: int, threads: int | None = None) -> dict:
    argv = [python(), "-m", "bench.pipeline", "--monolith", str(video()), "--max-frames", str(max_frames)]
    argv += ["--threads", str(threads)] if threads else []
    done = subprocess.run(argv, cwd=REPO, capture_output=True, text=True, timeout=600)
    if done.returncode != 0:
        raise RuntimeError(f"monolith failed ({done.returncode}):\n{done.stderr[-2000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


# -- the pipeline ----------------------------------------------------------------------------------
def run_pipeline(max_frames: int, log_dir: Path, *flags: str) -> dict:
    """A lossless finite run; fps from the monitor's frames_tracked polled against the clock."""
    port = free_port()
    summary = log_dir / f"summary-{port}.json"
    extra = ["--mode", "lossless", "--no-loop", "--summary-json", str(summary), *flags]
    extra += ["--camera-args", f"--max-frames {max_frames}"] if max_frames else []
    proc = Proc("up-lossless", up_argv(port, *extra), log_dir)
    watch = ChildWatch(proc.pid)
    polls: list[tuple[float, int, float]] = []  # (time, frames tracked, CPU s of all processes)
    try:
        while proc.alive():
            t0 = time.perf_counter()
            tracked = camera_stats(http_json(f"http://127.0.0.1:{port}/api/stats", 1.0)).get("frames_tracked")
            t = (t0 + time.perf_counter()) / 2
            watch.sample()
            if tracked:
                polls.append((t, tracked, sum(watch.cpu_s.values())))
            time.sleep(max(0.0, POLL_S - (time.perf_counter() - t0)))
        code = proc.popen.wait(10)
    finally:
        proc.stop()
        watch.kill_leftovers()
    if code != 0 or not polls or not summary.exists():
        raise RuntimeError(f"visionmesh up exited with {code}:\n{proc.log_tail()}")
    final = polls[-1][1]
    start = next(p for p in polls if p[1] >= SKIP)
    # The last poll that still saw the run going: its count was read at a known time.
    end = [p for p in polls if p[1] < final][-1] if any(p[1] < final for p in polls) else polls[-1]
    frames = end[1] - start[1]
    cam = json.loads(summary.read_text())["cameras"]["cam0"]
    return {"frames": cam["frames_tracked"], "fps": frames / (end[0] - start[0]),
            "cpu_ms_per_frame": (end[2] - start[2]) * 1e3 / frames,
            "cpu_s": dict(watch.cpu_s), "peak_rss_mb": dict(watch.peak_rss_mb),
            "inference_ms_mean": cam["inference_ms"].get("mean", float("nan"))}


class Breakdown:
    """Where the live latency goes, from the timestamps the messages carry.

    A peer of its own on the pipeline's loopback ports (read from the children's ``-l``
    flags) takes Detections and Tracks, small messages, and never frames.
    """

    def __init__(self, watch: ChildWatch):
        endpoints = []
        for proc in watch.procs.values():
            argv = proc.cmdline()
            endpoints += [argv[i + 1] for i, a in enumerate(argv[:-1]) if a == "-l"]
        conf = zenoh.Config()
        conf.insert_json5("connect/endpoints", json.dumps(endpoints))
        conf.insert_json5("scouting/multicast/enabled", "false")
        self.session = zenoh.open(conf)
        self.det: list[tuple[float, float]] = []   # (detector's own overhead, pre + post) ms
        self.trk: list[tuple[float, float]] = []   # (detections published -> tracks published, delivery) ms
        self.on = False
        self.subs = [self.session.declare_subscriber("vm/*/detections", self._on_det),
                     self.session.declare_subscriber("vm/*/tracks", self._on_trk)]

    def _on_det(self, sample) -> None:
        d = m.decode(sample.payload.to_bytes(), m.Detections)
        if self.on:
            work = d.preprocess_ms + d.inference_ms + d.postprocess_ms
            self.det.append(((d.publish_ns - d.stamp_ns) / 1e6 - work, d.preprocess_ms + d.postprocess_ms))

    def _on_trk(self, sample) -> None:
        now = time.time_ns()
        t = m.decode(sample.payload.to_bytes(), m.Tracks)
        if self.on:
            self.trk.append(((t.publish_ns - t.detections_publish_ns) / 1e6, (now - t.publish_ns) / 1e6))

    def summary(self) -> dict:
        def p50(pairs, i):
            return float(np.median([p[i] for p in pairs])) if pairs else float("nan")
        return {"to_detector_ms": p50(self.det, 0), "pre_post_ms": p50(self.det, 1),
                "detector_to_tracks_ms": p50(self.trk, 0), "tracks_delivery_ms": p50(self.trk, 1)}

    def close(self) -> None:
        for sub in self.subs:
            sub.undeclare()
        self.session.close()


def run_live(seconds: float, log_dir: Path) -> dict:
    """Live at the source's rate; the monitor's window is the measured span, after warm-up."""
    port = free_port()
    proc = Proc("up-live", up_argv(port, "--monitor-args", f"--window-s {seconds:g}"), log_dir)
    url = f"http://127.0.0.1:{port}/api/stats"
    watch = ChildWatch(proc.pid)
    breakdown = None
    try:
        wait_for(lambda: camera_stats(http_json(url)).get("frames_tracked", 0) >= SKIP, 90,
                 proc=proc, what="tracks at the monitor")
        watch.sample()
        breakdown = Breakdown(watch)
        breakdown.on = True
        time.sleep(seconds)
        cam = camera_stats(http_json(url))
        breakdown.on = False
    finally:
        if breakdown is not None:
            breakdown.close()
        proc.stop()
        watch.kill_leftovers()
    lat, inf = cam.get("latency_ms", {}), cam.get("inference_ms", {})
    nan = float("nan")
    return {"tracks_p50": lat.get("tracks", {}).get("p50", nan),
            "tracks_p95": lat.get("tracks", {}).get("p95", nan),
            "detections_p50": lat.get("detections", {}).get("p50", nan),
            "inference_ms_mean": inf.get("mean", nan), "inference_ms_p50": inf.get("p50", nan),
            **breakdown.summary()}


# -- rows ------------------------------------------------------------------------------------------
def run(quick: bool) -> list[Row]:
    reps = 1 if quick else 3
    max_frames = 300 if quick else 0
    live_s = 10.0 if quick else 20.0
    results: dict[str, list[dict]] = {}
    with tempfile.TemporaryDirectory(prefix="bench-pipeline-") as tmp:
        def measure(name, fn):
            def once():
                results.setdefault(name, []).append(retry_port_clash(fn))
                print(f"   {name}: {results[name][-1]['fps']:.1f} fps", file=sys.stderr, flush=True)
                return results[name][-1]["fps"]
            return once

        fps = interleaved({
            "monolith": measure("monolith", lambda: run_monolith(max_frames)),
            "pipeline": measure("pipeline", lambda: run_pipeline(max_frames, Path(tmp))),
            "monolith 1 thread": measure("monolith 1 thread", lambda: run_monolith(max_frames, 1)),
            "pipeline 1 thread": measure("pipeline 1 thread",
                                         lambda: run_pipeline(max_frames, Path(tmp), "--threads", "1",
                                                              "--workers", "1")),
        }, reps)
        live = [retry_port_clash(lambda: run_live(live_s, Path(tmp))) for _ in range(1 if quick else 2)]
    return fps_rows(fps, results, reps) + live_rows(live, live_s)


def fps_rows(fps: dict, results: dict, reps: int) -> list[Row]:
    pipe, mono = results["pipeline"], results["monolith"]
    rows = [
        ratio_row(BENCH, "fps (lossless, 4 processes)", fps, "pipeline", "monolith", "fps", min_ratio=0.9,
                  note=f"{pipe[0]['frames']} frames; up's layout (lossless: a 1-thread detector worker per"
                       f" core), monolith: onnxruntime's default threads; fps = frames/time "
                       f"from the {SKIP}th tracked frame to the last poll before the end (monitor's "
                       f"frames_tracked polled every {POLL_S:g} s); monolith from its {SKIP}th frame: "
                       f"start-up and model load excluded on both sides; median of {reps}"),
        ratio_row(BENCH, "fps, 1 onnxruntime thread both", fps, "pipeline 1 thread", "monolith 1 thread",
                  "fps", note="--threads 1 --workers 1: one frame at a time on one core, a core left"
                              " for the other processes"),
        ratio_row(BENCH, "inference mean in that run", {k: [r["inference_ms_mean"] for r in v]
                                                        for k, v in results.items()},
                  "pipeline", "monolith", "ms", note="the same model on the same frames; the pipeline's"
                                                     " workers run 1 thread each"),
        ratio_row(BENCH, "CPU per frame, all processes", {k: [r["cpu_ms_per_frame"] for r in v]
                                                          for k, v in results.items()},
                  "pipeline", "monolith", "ms", note="user+system over the same span as fps, launcher included"),
        ratio_row(BENCH, "peak RSS, sum of processes", {"pipeline": [sum(p["peak_rss_mb"].values()) for p in pipe],
                                                        "monolith": [m_["peak_rss_mb"] for m_ in mono]},
                  "pipeline", "monolith", "MB", note="VmHWM of each process, summed"),
    ]
    for svc in SERVICES:
        values = [p["cpu_s"].get(svc, float("nan")) for p in pipe]
        rows.append(Row(BENCH, f"CPU {svc} (whole run)", median(values), unit="s",
                        samples={"pipeline": [round(v, 3) for v in values]}))
    rows.append(Row(BENCH, "CPU monolith (whole run)", median([m_["cpu_s"] for m_ in mono]), unit="s",
                    note="whole-run CPU includes start-up (imports, model load, Zenoh sessions)"))
    for svc in SERVICES:
        rows.append(Row(BENCH, f"peak RSS {svc}", median([p["peak_rss_mb"].get(svc, float("nan")) for p in pipe]),
                        unit="MB"))
    return rows


def live_rows(live: list[dict], seconds: float) -> list[Row]:
    inf = median([r["inference_ms_mean"] for r in live])
    rows = []
    for stage in ("tracks", "detections"):
        p50 = median([r[f"{stage}_p50"] for r in live])
        note = ""
        if stage == "tracks":
            note = (f"capture stamp to arrival at the monitor, live at 10 fps, {seconds:g} s window after "
                    f"warm-up; p95 {median([r['tracks_p95'] for r in live]):.1f} ms; inference p50 "
                    f"{median([r['inference_ms_p50'] for r in live]):.1f} ms; p50 of the parts: to the "
                    f"detector's worker {median([r['to_detector_ms'] for r in live]):.2f}, pre+post "
                    f"{median([r['pre_post_ms'] for r in live]):.2f}, detections published to tracks "
                    f"published {median([r['detector_to_tracks_ms'] for r in live]):.2f}, tracks "
                    f"delivery {median([r['tracks_delivery_ms'] for r in live]):.2f} ms")
        rows.append(Row(BENCH, f"live e2e latency p50 to {stage}", p50, inf, "inference mean", "ms",
                        target="<= +3 ms", met=p50 <= inf + 3, note=note,
                        samples={"p50": [r[f"{stage}_p50"] for r in live],
                                 "inference_mean": [r["inference_ms_mean"] for r in live]}))
    return rows


if __name__ == "__main__":
    p = argparse.ArgumentParser(prog="python -m bench.pipeline")
    p.add_argument("--monolith", metavar="VIDEO", required=True)
    p.add_argument("--max-frames", type=int, default=0)
    p.add_argument("--threads", type=int, default=None)
    a = p.parse_args()
    print(json.dumps(monolith(a.monolith, a.max_frames, a.threads)))
