"""The whole pipeline through `visionmesh up`: real processes, real model, real video."""

import json
import subprocess
import time
import urllib.request

import psutil
import pytest
from prometheus_client.parser import text_string_to_metric_families

from tests.harness import free_port, visionmesh
from tests.helpers_up import LOSSLESS_ONCE, on_assets, start_up, wait_tracked


def children_of(pid: int) -> list[psutil.Process]:
    try:
        return psutil.Process(pid).children(recursive=True)
    except psutil.NoSuchProcess:
        return []


def assert_all_gone(procs: list[psutil.Process]) -> None:
    gone, alive = psutil.wait_procs(procs, timeout=5)
    assert not alive, f"left running: {alive}"


def http_get(url: str, timeout: float = 2.0) -> bytes:
    with urllib.request.urlopen(url, timeout=timeout) as response:
        return response.read()


def test_lossless_run_of_the_demo_video(shared_data, tmp_path):
    """Every frame in, detected and tracked once; six people walk through, six are counted."""
    summary = tmp_path / "s.json"
    port = free_port()
    up = start_up(
        tmp_path,
        *LOSSLESS_ONCE,
        *on_assets(shared_data),
        "--summary-json",
        str(summary),
        "--http",
        f"127.0.0.1:{port}",
        "--log-level",
        "warning",
    )
    try:
        code = up.wait(240)
    finally:
        up.stop()
    assert code == 0, up.log()[-4000:]
    cam = json.loads(summary.read_text())["cameras"]["cam0"]
    print("summary:", {k: cam[k] for k in ("frames_in", "frames_detected", "frames_tracked", "lost", "unique")})
    assert (cam["frames_in"], cam["frames_detected"], cam["frames_tracked"]) == (1394, 1394, 1394)
    assert cam["lost"] == {"frame": 0, "detections": 0, "tracks": 0}
    assert cam["unique"] == {"person": 6}
    assert cam["events"]["new"] == cam["events"]["end"] == 6
    assert cam["latency_ms"]["tracks"]["p50"] > 0
    assert "summary cam0: frames in 1394" in up.log()


def test_live_run_reports_latency_and_metrics(shared_data, tmp_path):
    port = free_port()
    door = f"tcp/127.0.0.1:{free_port()}"
    up = start_up(
        tmp_path, *on_assets(shared_data), "--http", f"127.0.0.1:{port}", "--listen", door, "--log-level", "warning"
    )
    base = f"http://127.0.0.1:{port}"
    try:
        cam = wait_tracked(base, 40, 90)
        assert up.alive(), up.log()[-3000:]
        print("live stats:", json.dumps({k: cam.get(k) for k in ("stages", "latency_ms", "inference_ms")}))
        assert cam["stages"]["frame"]["fps"] == pytest.approx(10, abs=1.5)  # the video's own rate
        for stage in ("detections", "tracks"):
            lat = cam["latency_ms"][stage]
            assert 0 < lat["p50"] <= lat["p95"] <= lat["p99"]
        assert json.loads(http_get(base + "/healthz")) == {"status": "ok"}
        families = {f.name: f for f in text_string_to_metric_families(http_get(base + "/metrics").decode())}
        frames = {
            (s.labels["camera"], s.labels["stage"]): s.value
            for s in families["visionmesh_frames"].samples
            if s.name == "visionmesh_frames_total"
        }
        assert frames[("cam0", "tracks")] >= 40
        buckets = [s for s in families["visionmesh_latency_seconds"].samples if s.name.endswith("_bucket")]
        assert any(s.labels["stage"] == "tracks" for s in buckets)
        ups = {s.labels["service"]: s.value for s in families["visionmesh_service_up"].samples}
        assert ups == {"camera": 1, "detector": 1, "tracker": 1, "monitor": 1}
        kids = children_of(up.pid)
        assert len(kids) >= 4
        # Outside tools reach the router-less pipeline through up's own endpoint.
        echo = subprocess.run(
            visionmesh("echo", "cam0/tracks", "--once", "-e", door, "--no-multicast-scouting"),
            capture_output=True,
            text=True,
            timeout=30,
        )
        assert json.loads(echo.stdout)["type"] == "Tracks", echo.stderr
    finally:
        t0 = time.monotonic()
        up.stop(timeout=8)
        stopped_in = time.monotonic() - t0
    assert_all_gone(kids)
    print(f"up stopped every child in {stopped_in:.2f} s")
    assert stopped_in < 5.5
