"""The benchmark suite runs: every module imports, a cheap row comes out of ``python -m bench``,
and the monolith anchor tracks every frame it is asked for, in order."""

from __future__ import annotations

import importlib
import json
import os
import subprocess
import sys
from pathlib import Path

from bench.__main__ import BENCHES
from tests.conftest import REPO


def test_every_bench_module_imports():
    for name in [*BENCHES, "monolith", "hosts", "common"]:
        module = importlib.import_module(f"bench.{name}")
        assert name in ("monolith", "common") or callable(module.run), name


def _python_m(shared_data: Path, *args: str, timeout: float) -> subprocess.CompletedProcess:
    """``python -m ARGS`` in the checkout, on the test material."""
    env = {**os.environ, "VISIONMESH_ASSETS": str(shared_data)}
    return subprocess.run(
        [sys.executable, "-m", *args], cwd=REPO, capture_output=True, text=True, timeout=timeout, check=False, env=env
    )


def test_quick_gpu_row_comes_out_of_the_suite(shared_data: Path, tmp_path: Path):
    out = tmp_path / "results.json"
    done = _python_m(shared_data, "bench", "--quick", "--only", "gpu", "--out", str(out), timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    rows = json.loads(out.read_text())["rows"]
    assert rows and {r["bench"] for r in rows} == {"gpu"}
    # Here either a skipped row saying why, or the CUDA rows with their targets.
    assert all(r["note"].startswith("skipped: ") for r in rows) or all(r["target"] for r in rows)
    assert "gpu" in done.stdout


def test_the_lossless_monolith_tracks_every_frame_it_reads(shared_data: Path):
    frames = 30
    video = str(shared_data / "videos" / "one-by-one-person-detection.mp4")
    args = ["lossless", video, "--max-frames", str(frames), "--workers", "2", "--threads", "1"]
    done = _python_m(shared_data, "bench.monolith", *args, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    result = json.loads(done.stdout.strip().splitlines()[-1])
    assert result["frames"] == frames and (result["workers"], result["threads"]) == (2, 1)
    assert result["in_seq_order"], "the tracker got the frames out of order"
