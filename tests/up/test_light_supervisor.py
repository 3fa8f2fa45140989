"""#31: up is only a supervisor: while the pipeline runs it has none of onnxruntime, OpenCV,
numba, scipy or numpy mapped (its pre-flight checks ran in a child), and it holds <= 60 MB.
The detector it started, read the same way, has onnxruntime: the reader sees what is there."""

from __future__ import annotations

from services.up.footprint import footprint
from shared.procs import wait_for
from tests.helpers_up import start_up
from tests.up.shutdown import child_pids

UP_RSS_LIMIT_MB = 60.0


def test_up_loads_nothing_heavy(tmp_path, shared_data):
    up = start_up(tmp_path, "--source", "synthetic", "--assets", str(shared_data), "--http", "", "--quiet")
    try:
        wait_for(lambda: "camera cam0 ready" in up.log(), 240, step=0.2, what="the camera", procs=[up])
        detector = child_pids(up.log())["detector-0"]
        mine, its = footprint(up.pid), footprint(detector)
        print(f"up: RSS {mine.rss_mb:.1f} MB (peak {mine.peak_rss_mb:.1f} MB); detector: {its.rss_mb:.1f} MB")
        assert mine.heavy == [], mine
        assert "onnxruntime" in its.heavy, its
        assert mine.peak_rss_mb <= UP_RSS_LIMIT_MB, mine
    finally:
        up.stop()
