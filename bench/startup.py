"""Start-up: from the command to the first tracked object, the pipeline against the monolith.

Ours: ``visionmesh up --flow lossless --no-loop`` on the demo video, timed from the moment the
process is started to the monitor's first counted object (its ``/api/stats``, polled).
Anchor: the same cores in one process (``python -m bench.startup monolith``: the model, the
tracker and the event builder, reading the video as fast as it goes), from its start to its first
``new`` event. Each is run cold, with an empty bytecode cache (PYTHONPYCACHEPREFIX in a fresh
folder: every import compiles from source, as on a fresh install), and warm, its second start.
The two alternate. Targets: ≤ 1.5x the monolith, and ≤ 10 s cold, ≤ 5 s warm.

    python -m bench --only startup
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench.common import REPO, Row, assets_dir, camera_stats, http_json, interleaved, median, python
from shared.procs import ManagedProcess, free_port, retry_port_clash, visionmesh, wait_for

BENCH = "startup"
TIMEOUT_S = 180.0


def _video() -> Path:
    return assets_dir() / "videos" / "one-by-one-person-detection.mp4"


def _env(pycache: str | None) -> dict:
    env = {**os.environ, "VISIONMESH_ASSETS": str(assets_dir())}
    if pycache:
        env["PYTHONPYCACHEPREFIX"] = pycache
    return env


def pipeline_first_track(log_dir: Path, pycache: str | None) -> float:
    """Seconds from starting ``up`` to the monitor counting its first object (polled every 20 ms:
    the monitor takes the tracker's 'new' event, so this is its arrival plus one HTTP poll)."""
    http = free_port()
    argv = visionmesh(
        "up", "--source", str(_video()), "--assets", str(assets_dir()), "--flow", "lossless", "--no-loop",
        "--quiet", "--http", f"127.0.0.1:{http}",
    )  # fmt: skip
    started = time.perf_counter()
    proc = ManagedProcess("up-startup", argv, log_dir, env=_env(pycache))
    try:
        url = f"http://127.0.0.1:{http}/api/stats"
        wait_for(lambda: camera_stats(http_json(url, 0.5)).get("unique"), TIMEOUT_S, 0.02, what="a first object",
                 procs=[proc])  # fmt: skip
        return time.perf_counter() - started
    finally:
        proc.stop()


def monolith_first_track(pycache: str | None) -> float:
    """Seconds from starting the monolith to its first 'new' event."""
    started = time.perf_counter()
    argv = [python(), "-m", "bench.startup", "monolith", str(_video())]
    done = subprocess.run(
        argv, cwd=REPO, env=_env(pycache), capture_output=True, text=True, timeout=TIMEOUT_S, check=False
    )
    if done.returncode != 0 or "first new" not in done.stdout:
        raise RuntimeError(f"monolith failed ({done.returncode}):\n{done.stderr[-2000:]}")
    return time.perf_counter() - started


def monolith(video: str) -> int:
    """The anchor itself: load, then read, detect and track until the first 'new' event."""
    import cv2

    from services.detector.model import load_model
    from services.tracker.byte_tracker import ByteTracker, TrackerConfig
    from services.tracker.events import EventBuilder
    from shared import assets

    detector = load_model(assets.resolve("yolox_nano", str(assets_dir())))
    tracker, events = ByteTracker(TrackerConfig()), EventBuilder()
    cap = cv2.VideoCapture(video)
    fps = cap.get(cv2.CAP_PROP_FPS) or 10.0
    seq = 0
    while True:
        ok, image = cap.read()
        if not ok:
            print(json.dumps({"error": "no object in the whole video"}))
            return 1
        stamp = round(seq * 1e9 / fps)
        result = detector.detect(image)
        out = tracker.update(result.boxes, result.scores, result.class_ids, stamp)
        if any(e.kind == "new" for e in events.process(out, "cam0", seq, stamp)):
            print(json.dumps({"first new": seq}))
            return 0
        seq += 1


def run(quick: bool = False) -> list[Row]:
    rows = []
    reps = 1 if quick else 3
    with tempfile.TemporaryDirectory(prefix="bench-startup-") as tmp:
        for label, cold, limit in (("cold (empty bytecode cache)", True, 10.0), ("warm", False, 5.0)):

            def cache() -> str | None:
                return tempfile.mkdtemp(dir=tmp) if cold else None

            values = interleaved(
                {
                    "pipeline": lambda: retry_port_clash(lambda: pipeline_first_track(Path(tmp), cache())),
                    "monolith": lambda: monolith_first_track(cache()),
                },
                reps,
            )
            ours, anchor = median(values["pipeline"]), median(values["monolith"])
            row = Row(BENCH, f"start to first track, {label}", ours, anchor, "monolith", "s")
            row.target = f"<= 1.5x and <= {limit:g} s"
            row.met = ours <= 1.5 * anchor and ours <= limit
            row.note = f"up --flow lossless on the demo to the monitor's first counted object; median of {reps}"
            row.samples = {k: [round(v, 3) for v in vs] for k, vs in values.items()}
            rows.append(row)
    return rows


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "monolith":
        sys.exit(monolith(sys.argv[2]))
    for r in run(quick="--quick" in sys.argv):
        print(r)
