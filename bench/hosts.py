"""Bytes on the wire per frame when the services run on separate hosts (part of ``bench scale``).

Router, camera, two detector replicas and the tracker each get a host of their own:
Linux network namespaces on one private bridge (tests/deploy/netns.py makes and deletes them;
its observer waits for the services). The camera reads the demo video lossless; the camera
host's interface counters, read before and after, give the bytes it sent per frame, against
the bytes of one raw frame: a camera that sent each frame to every replica would send about 2,
one that sends it once (to the replica it is assigned to, through the router) about 1. Every
service runs with ``--no-shm``, since namespaces still share /dev/shm and separate machines do
not. Needs root and the ``ip`` tool; the row says why it is skipped elsewhere. Two rows: lossless
(each frame to the replica it is assigned to) and live (each frame to the replica that owns its
seq, on that replica's own key).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

from bench.common import Row, assets_dir, median
from shared.procs import wait_for

BENCH = "scale"
HOSTS = ["router", "camera", "det-a", "det-b", "tracking"]
VIDEO = "videos/one-by-one-person-detection.mp4"
FRAME_BYTES = 768 * 432 * 3
"""One raw bgr8 frame of the demo video (768x432)."""


def netns_unavailable() -> str | None:
    """Why hosts cannot be made here, or None."""
    import pytest

    from tests.deploy.netns import require_netns

    try:
        require_netns()
    except pytest.skip.Exception as exc:
        return str(exc.msg)
    return None


def measure(frames: int, log_dir: Path) -> dict:
    """One lossless run of ``frames`` frames; bytes sent and received per frame, per host."""
    from tests.deploy.netns import Hosts, Services

    with Hosts(HOSTS) as hosts, Services(hosts, log_dir, "--log-level", "warning") as services:
        ready, result = log_dir / "ready.json", log_dir / "result.json"
        ready.unlink(missing_ok=True)
        observer = services.observer("tracking", ready, result, 120, "detector=2", "tracker=1")
        services.start("tracking", "tracker", "tracker", "--flow", "lossless")
        services.lossless_detectors(
            ["det-a", "det-b"], "--workers", "1", "--threads", "1", "--assets", str(assets_dir())
        )
        wait_for(ready.exists, 90, 0.2, procs=[observer], what="two detectors and the tracker")
        before = {h: hosts.traffic(h) for h in HOSTS}
        camera = services.lossless_camera("camera", assets_dir() / VIDEO, frames)
        started = time.monotonic()
        code = camera.wait(120)  # it exits once the tracker has every frame
        took = time.monotonic() - started
        after = {h: hosts.traffic(h) for h in HOSTS}
        if code != 0:
            raise RuntimeError(f"the camera exited with {code}:\n{camera.log_tail()}")
    sent = {h: (after[h][1] - before[h][1]) / frames for h in HOSTS}
    received = {h: (after[h][0] - before[h][0]) / frames for h in HOSTS}
    return {"sent": sent, "received": received, "fps": frames / took}


def measure_live(frames: int, fps: float, log_dir: Path) -> dict:
    """One live run of ``frames`` frames at ``fps``, 2 live replicas; bytes per frame, per host."""
    from tests.deploy.netns import Hosts, Services

    with Hosts(HOSTS) as hosts, Services(hosts, log_dir, "--log-level", "warning") as services:
        ready, result = log_dir / "ready.json", log_dir / "result.json"
        ready.unlink(missing_ok=True)
        observer = services.observer("tracking", ready, result, 120, "detector=2", settle=1)
        services.live_detectors(["det-a", "det-b"], "--workers", "1", "--threads", "1", "--assets", str(assets_dir()))
        wait_for(ready.exists, 90, 0.2, procs=[observer], what="two live detectors")
        before = {h: hosts.traffic(h) for h in HOSTS}
        camera = services.live_camera("camera", assets_dir() / VIDEO, frames, fps)
        code = camera.wait(120)  # it exits at the end of its frames
        after = {h: hosts.traffic(h) for h in HOSTS}
        if code != 0:
            raise RuntimeError(f"the camera exited with {code}:\n{camera.log_tail()}")
    sent = {h: (after[h][1] - before[h][1]) / frames for h in HOSTS}
    received = {h: (after[h][0] - before[h][0]) / frames for h in HOSTS}
    return {"sent": sent, "received": received}


def _live_row(frames: int, reps: int, tmp: Path) -> Row:
    fps = 10.0
    runs = [measure_live(frames, fps, tmp) for _ in range(reps)]
    sent = [r["sent"]["camera"] for r in runs]
    to_replicas = [r["received"]["det-a"] + r["received"]["det-b"] for r in runs]
    return Row(
        BENCH,
        "camera host bytes sent per frame, live, 2 replicas on 2 hosts",
        median(sent),
        FRAME_BYTES,
        "one raw frame",
        "B",
        target="< 1.5x",
        met=median(sent) < 1.5 * FRAME_BYTES,
        note=f"{frames} frames of the demo video live at {fps:g} fps, --no-shm, median of {reps}; each frame"
        " on its owner's key only (about 2x when every replica took vm/<cam>/frame); the replicas'"
        f" hosts received {median(to_replicas) / FRAME_BYTES:.2f} frames' bytes per frame in all",
        samples={"runs": runs},
    )


def run(quick: bool = False) -> list[Row]:
    why = netns_unavailable()
    if why is not None:
        return [Row(BENCH, "bytes sent per frame by the camera's host (skipped)", float("nan"), note=f"skipped: {why}")]
    frames, reps = (60, 1) if quick else (150, 2)
    with tempfile.TemporaryDirectory(prefix="bench-hosts-") as tmp:
        runs = [measure(frames, Path(tmp)) for _ in range(reps)]
        live = _live_row(frames // 2, reps, Path(tmp))
    sent = [r["sent"]["camera"] for r in runs]
    to_replicas = [r["received"]["det-a"] + r["received"]["det-b"] for r in runs]
    tracking = [r["received"]["tracking"] for r in runs]
    return [
        Row(
            BENCH,
            "camera host bytes sent per frame, 2 replicas on 2 hosts",
            median(sent),
            FRAME_BYTES,
            "one raw frame",
            "B",
            target="< 1.5x",
            met=median(sent) < 1.5 * FRAME_BYTES,
            note=f"{frames} frames of the demo video lossless, --no-shm, median of {reps}; the replicas'"
            f" hosts received {median(to_replicas) / FRAME_BYTES:.2f} frames' bytes per frame in all,"
            f" the tracker's {median(tracking) / FRAME_BYTES:.3f};"
            f" {median([r['fps'] for r in runs]):.1f} frames/s across hosts",
            samples={"runs": runs},
        ),
        live,
    ]
