"""``visionmesh up`` as the tests start it: a child of the test, its log in the test's folder."""

from __future__ import annotations

import json
import urllib.request
from pathlib import Path

from shared.procs import ManagedProcess, visionmesh, wait_for

DEMO_VIDEO = "videos/one-by-one-person-detection.mp4"
LOSSLESS_ONCE = ("--flow", "lossless", "--no-loop")
"""Every frame of the source, once: up exits when the run is over."""
QUIET = ("--quiet", "--log-level", "warning")


def on_assets(shared_data: Path, *sources: str) -> list[str]:
    """``--source`` for each of ``sources`` (paths inside the assets; default: the demo video)
    and ``--assets``."""
    flags = [arg for source in sources or (DEMO_VIDEO,) for arg in ("--source", str(shared_data / source))]
    return [*flags, "--assets", str(shared_data)]


def start_up(log_dir: Path, *args: str, name: str = "up") -> ManagedProcess:
    """``visionmesh up ARGS``, started; its output in ``<log_dir>/<name>.log``."""
    return ManagedProcess(name, visionmesh("up", *args), log_dir)


def camera_stats(base_url: str, camera: str = "cam0") -> dict:
    """``camera``'s entry of the monitor's ``/api/stats`` at ``base_url``; {} while none answers."""
    try:
        with urllib.request.urlopen(f"{base_url}/api/stats", timeout=2) as response:
            return json.loads(response.read()).get("cameras", {}).get(camera, {})
    except OSError:
        return {}


def wait_tracked(base_url: str, frames: int, timeout: float, camera: str = "cam0") -> dict:
    """``camera_stats`` once the monitor has tracks of ``frames`` frames, or the last ones seen
    when ``timeout`` passes first."""

    def tracked() -> dict | None:
        cam = camera_stats(base_url, camera)
        return cam if cam.get("stages", {}).get("tracks", {}).get("frames", 0) >= frames else None

    return wait_for(tracked, timeout, step=0.5) or camera_stats(base_url, camera)
