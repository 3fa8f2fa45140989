"""The four-process pipeline against a monolith doing the same work with the same parallelism.

fps: ``visionmesh up --flow lossless --no-loop`` on the demo video, against bench/monolith.py in
lossless mode: one process, no Zenoh, the same cores (cv2 decoding, the letterbox, the model
and its decoding, the tracker's reorder window, ByteTracker, EventBuilder) with the same layout
as ``up`` (a reader, a prepare thread, one single-threaded detector worker per core, the
tracker). The old anchor, the same work one frame at a time, is kept as information. Each run
is a fresh process, the alternatives alternate, and both clocks start once SKIP frames are
done, so model loading, warm-up and process start-up count on neither side.

latency: ``visionmesh up`` live at the video's 10 fps, the monitor's capture stamp to tracks
p50, against bench/monolith.py live on the same video at the same rate with the same detector
layout (capture stamp to tracks out), the two alternating. A peer of the bench reads the
messages' own timestamps to say where the pipeline's extra time goes, hop by hop.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import zenoh

from bench.common import (
    REPO,
    ChildWatch,
    Row,
    assets_dir,
    camera_stats,
    http_json,
    interleaved,
    median,
    python,
    ratio_row,
)
from bench.monolith import SKIP
from shared import messages as m
from shared.procs import ManagedProcess, free_port, retry_port_clash, visionmesh, wait_for
from shared.zsession import closed_config

BENCH = "pipeline"
POLL_S = 0.2
SERVICES = ("cam0", "detector-0", "tracker", "monitor", "launcher")


def video() -> Path:
    return assets_dir() / "videos" / "one-by-one-person-detection.mp4"


def up_argv(http_port: int, *extra: str) -> list[str]:
    return visionmesh(
        "up",
        "--source",
        str(video()),
        "--assets",
        str(assets_dir()),
        "--quiet",
        "--http",
        f"127.0.0.1:{http_port}",
        *extra,
    )


# -- the monolith (bench/monolith.py), in a process of its own ----------------------------------
def run_monolith(mode: str, *flags: str) -> dict:
    argv = [python(), "-m", "bench.monolith", mode, str(video()), *flags]
    done = subprocess.run(argv, cwd=REPO, capture_output=True, text=True, timeout=600, check=False)
    if done.returncode != 0:
        raise RuntimeError(f"monolith failed ({done.returncode}):\n{done.stderr[-2000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


# -- the pipeline ----------------------------------------------------------------------------------
def run_pipeline(max_frames: int, log_dir: Path, *flags: str) -> dict:
    """A lossless finite run; fps from the monitor's frames_tracked polled against the clock."""
    port = free_port()
    summary = log_dir / f"summary-{port}.json"
    extra = ["--flow", "lossless", "--no-loop", "--summary-json", str(summary), *flags]
    extra += ["--camera-args", f"--max-frames {max_frames}"] if max_frames else []
    proc = ManagedProcess("up-lossless", up_argv(port, *extra), log_dir)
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
    return {
        "frames": cam["frames_tracked"],
        "fps": frames / (end[0] - start[0]),
        "cpu_ms_per_frame": (end[2] - start[2]) * 1e3 / frames,
        "cpu_s": dict(watch.cpu_s),
        "peak_rss_mb": dict(watch.peak_rss_mb),
        "inference_ms_mean": cam["inference_ms"].get("mean", float("nan")),
    }


class Breakdown:
    """Where the live latency goes, from the timestamps the messages carry.

    A peer of its own on the pipeline's loopback ports (read from the children's ``-l``
    flags) takes Detections and Tracks, small messages, and never frames. Its clock starts at
    the frame's ``read_ns``, when the camera hands the frame on (a file's ``stamp_ns`` is media
    time), which is the moment the monolith stamps its frames.
    """

    def __init__(self, watch: ChildWatch):
        endpoints = []
        for proc in watch.procs.values():
            argv = proc.cmdline()
            endpoints += [argv[i + 1] for i, a in enumerate(argv[:-1]) if a == "-l"]
        self.session = zenoh.open(closed_config(connect=endpoints))
        self.det: list[tuple] = []  # (frame read -> detections, less the work; pre + post; stamp - read) ms
        self.trk: list[tuple] = []  # (detections -> tracks published; tracks delivery; frame read -> here) ms
        self.on = False
        self.subs = [
            self.session.declare_subscriber("vm/*/detections", self._on_det),
            self.session.declare_subscriber("vm/*/tracks", self._on_trk),
        ]

    def _on_det(self, sample) -> None:
        d = m.decode(sample.payload.to_bytes(), m.Detections)
        if self.on and d.frame_read_ns:
            work = d.preprocess_ms + d.inference_ms + d.postprocess_ms
            self.det.append(
                (
                    (d.publish_ns - d.frame_read_ns) / 1e6 - work,
                    d.preprocess_ms + d.postprocess_ms,
                    (d.stamp_ns - d.frame_read_ns) / 1e6,
                )
            )

    def _on_trk(self, sample) -> None:
        now = time.time_ns()
        t = m.decode(sample.payload.to_bytes(), m.Tracks)
        if self.on and t.frame_read_ns:
            self.trk.append(
                (
                    (t.publish_ns - t.detections_publish_ns) / 1e6,
                    (now - t.publish_ns) / 1e6,
                    (now - t.frame_read_ns) / 1e6,
                )
            )

    def summary(self) -> dict:
        def p50(pairs, i):
            return float(np.median([p[i] for p in pairs])) if pairs else float("nan")

        return {
            "to_detector_ms": p50(self.det, 0),
            "pre_post_ms": p50(self.det, 1),
            "stamp_after_read_ms": p50(self.det, 2),
            "detector_to_tracks_ms": p50(self.trk, 0),
            "tracks_delivery_ms": p50(self.trk, 1),
            "read_to_tracks_p50": p50(self.trk, 2),
            "read_to_tracks_p95": float(np.percentile([p[2] for p in self.trk], 95)) if self.trk else float("nan"),
        }

    def close(self) -> None:
        for sub in self.subs:
            sub.undeclare()
        self.session.close()


def run_live(seconds: float, log_dir: Path) -> dict:
    """Live at the source's rate; the monitor's window is the measured span, after warm-up."""
    port = free_port()
    proc = ManagedProcess("up-live", up_argv(port, "--monitor-args", f"--window-s {seconds:g}"), log_dir)
    url = f"http://127.0.0.1:{port}/api/stats"
    watch = ChildWatch(proc.pid)
    breakdown = None
    try:
        wait_for(
            lambda: camera_stats(http_json(url)).get("frames_tracked", 0) >= SKIP,
            90,
            0.2,
            procs=[proc],
            what="tracks at the monitor",
        )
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
    return {
        "tracks_p50": lat.get("tracks", {}).get("p50", nan),
        "tracks_p95": lat.get("tracks", {}).get("p95", nan),
        "detections_p50": lat.get("detections", {}).get("p50", nan),
        "inference_ms_mean": inf.get("mean", nan),
        "inference_ms_p50": inf.get("p50", nan),
        **breakdown.summary(),
    }


# -- rows ------------------------------------------------------------------------------------------
def run(quick: bool) -> list[Row]:
    reps = 1 if quick else 3
    max_frames = 300 if quick else 0
    live_s = 10.0 if quick else 20.0
    limit = ["--max-frames", str(max_frames)] if max_frames else []
    results: dict[str, list[dict]] = {}
    with tempfile.TemporaryDirectory(prefix="bench-pipeline-") as tmp:

        def measure(name, fn, key="fps"):
            def once():
                results.setdefault(name, []).append(retry_port_clash(fn))
                print(f"   {name}: {results[name][-1][key]:.1f} {key}", file=sys.stderr, flush=True)
                return results[name][-1][key]

            return once

        fps = interleaved(
            {
                "monolith": measure("monolith", lambda: run_monolith("lossless", *limit)),
                "pipeline": measure("pipeline", lambda: run_pipeline(max_frames, Path(tmp))),
                "monolith, one frame at a time": measure(
                    "monolith, one frame at a time", lambda: run_monolith("serial", *limit)
                ),
            },
            reps,
        )
        live = interleaved(
            {
                "pipeline live": measure("pipeline live", lambda: run_live(live_s, Path(tmp)), "read_to_tracks_p50"),
                "monolith live": measure(
                    "monolith live", lambda: run_monolith("live", "--seconds", f"{live_s:g}"), "tracks_p50"
                ),
            },
            1 if quick else 2,
        )
    return fps_rows(fps, results, reps) + live_rows(live, results, live_s)


def _at_most(row: Row, max_ratio: float) -> Row:
    """``row`` with a ``<= max_ratio`` target against its anchor."""
    row.target = f"<= {max_ratio:g}x"
    row.met = row.ratio is not None and row.ratio <= max_ratio
    return row


def fps_rows(fps: dict, results: dict, reps: int) -> list[Row]:
    pipe, mono = results["pipeline"], results["monolith"]
    layout = f"{mono[0]['workers']} workers x {mono[0]['threads']} thread"

    def per_run(field: str) -> dict[str, list[float]]:
        """``field`` of every rep, for the runs that have an fps (pipeline, monolith)."""
        return {k: [r[field] for r in v] for k, v in results.items() if k in fps}

    rows = [
        ratio_row(
            BENCH,
            "fps (lossless, 4 processes) vs monolith, same parallelism",
            fps,
            "pipeline",
            "monolith",
            "fps",
            min_ratio=0.9,
            note=f"{pipe[0]['frames']} frames; both laid out as up does ({layout}, a reader, a"
            f" prepare thread, the tracker); fps = frames/time from the {SKIP}th tracked frame"
            f" to the last poll before the end (monitor's frames_tracked polled every"
            f" {POLL_S:g} s), monolith from its {SKIP}th: start-up excluded; median of {reps}",
        ),
        ratio_row(
            BENCH,
            "fps vs the old anchor: monolith one frame at a time",
            fps,
            "pipeline",
            "monolith, one frame at a time",
            "fps",
            note="information: parallel against serial (onnxruntime's default threads)",
        ),
        ratio_row(
            BENCH,
            "inference mean in that run",
            per_run("inference_ms_mean"),
            "pipeline",
            "monolith",
            "ms",
            note="the same model, frames and layout",
        ),
        _at_most(
            ratio_row(
                BENCH,
                "CPU per frame, all processes",
                per_run("cpu_ms_per_frame"),
                "pipeline",
                "monolith",
                "ms",
                note="user+system over the same span as fps, launcher included",
            ),
            1.15,
        ),
        _at_most(
            ratio_row(
                BENCH,
                "peak RSS, sum of processes (up included)",
                {
                    "pipeline": [sum(p["peak_rss_mb"].values()) for p in pipe],
                    "monolith": [m_["peak_rss_mb"] for m_ in mono],
                },
                "pipeline",
                "monolith",
                "MB",
                note="VmHWM of each process, summed",
            ),
            2.0,
        ),
        _at_most(
            ratio_row(
                BENCH,
                "peak RSS of the heaviest service",
                {
                    "pipeline": [max(v for k, v in p["peak_rss_mb"].items() if k != "launcher") for p in pipe],
                    "monolith": [m_["peak_rss_mb"] for m_ in mono],
                },
                "pipeline",
                "monolith",
                "MB",
                note="each service's VmHWM, the largest of them against the monolith's",
            ),
            1.0,
        ),
    ]
    up_rss = median([p["peak_rss_mb"].get("launcher", float("nan")) for p in pipe])
    rows.append(
        Row(BENCH, "peak RSS of up itself", up_rss, unit="MB", target="<= 60 MB", met=up_rss <= 60,
            note="the supervisor: no model, no OpenCV (services/up/footprint.py)")
    )  # fmt: skip
    for svc in SERVICES:
        values = [p["cpu_s"].get(svc, float("nan")) for p in pipe]
        rows.append(
            Row(
                BENCH,
                f"CPU {svc} (whole run)",
                median(values),
                unit="s",
                samples={"pipeline": [round(v, 3) for v in values]},
            )
        )
    rows.append(
        Row(
            BENCH,
            "CPU monolith (whole run)",
            median([m_["cpu_s"] for m_ in mono]),
            unit="s",
            note="whole-run CPU includes start-up (imports, model load, Zenoh sessions)",
        )
    )
    for svc in SERVICES:
        peak = median([p["peak_rss_mb"].get(svc, float("nan")) for p in pipe])
        rows.append(Row(BENCH, f"peak RSS {svc}", peak, unit="MB"))
    return rows


def live_rows(live: dict, results: dict, seconds: float) -> list[Row]:
    pipe, mono = results["pipeline live"], results["monolith live"]

    def med(rs, key):
        return median([r[key] for r in rs])

    p50, anchor = median(live["pipeline live"]), median(live["monolith live"])
    hops = {
        "capture -> detections published, less the detector's work (frame hop, queue)": med(pipe, "to_detector_ms"),
        "detections published -> tracks published (hop + tracker)": med(pipe, "detector_to_tracks_ms"),
        "tracks -> monitor": med(pipe, "tracks_delivery_ms"),
    }
    extra = p50 - anchor
    note = (
        f"live at 10 fps, {seconds:g} s after warm-up, detector 1 worker x {mono[0]['threads']} thread"
        f" on both sides; from the frame's read_ns to tracks at a bench peer (the monitor's own"
        f" capture stamp -> tracks p50: {med(pipe, 'tracks_p50'):.1f} ms, the stamp being media time"
        f" {med(pipe, 'stamp_after_read_ms'):+.2f} ms from read_ns);"
        f" p95 {med(pipe, 'read_to_tracks_p95'):.1f} vs {med(mono, 'tracks_p95'):.1f} ms;"
        f" inference p50 {med(pipe, 'inference_ms_p50'):.1f} vs {med(mono, 'inference_ms_p50'):.1f} ms;"
        f" pre+post {med(pipe, 'pre_post_ms'):.2f} vs {med(mono, 'pre_post_ms'):.2f} ms; the pipeline's"
        f" hops (p50): "
        + ", ".join(f"{k} {v:.2f}" for k, v in hops.items())
        + f" ms; monolith's tracker+events {med(mono, 'tracker_ms'):.2f} ms"
    )
    rows = [
        Row(
            BENCH,
            "live capture -> tracks p50 vs monolith",
            p50,
            anchor,
            "monolith live",
            "ms",
            target="<= monolith + 3 ms",
            met=extra <= 3,
            note=note,
            samples={k: [round(v, 3) for v in vs] for k, vs in live.items()},
        )
    ]
    det = median([r["detections_p50"] for r in pipe])
    rows.append(
        Row(
            BENCH,
            "live capture stamp -> detections p50 (monitor)",
            det,
            anchor,
            "monolith live (to tracks)",
            "ms",
            note="information: the Tracks hop excluded",
        )
    )
    rows.append(
        Row(
            BENCH,
            "live p50 vs inference mean (the old target)",
            p50,
            med(pipe, "inference_ms_mean"),
            "inference mean",
            "ms",
            note="information: pre/post-processing, which a monolith pays too, used to count against the budget",
        )
    )
    return rows
