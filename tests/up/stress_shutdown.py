"""Issue #26's 200 runs: ``python -m tests.up.stress_shutdown [--runs 200] [--no-load]``.

Each run starts ``visionmesh up`` on the synthetic source with both cores saturated by two busy
loops, stops it at one of three moments (pre-flight, consumers starting, all running) with one
of four signal patterns (SIGTERM, SIGINT, SIGTERM twice, SIGINT then SIGTERM), and measures how
long until up and every process it started are gone. Prints one line per run and the worst
case; exits 1 when any run left something running or took longer than 5 s.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import tempfile
from contextlib import nullcontext
from pathlib import Path

from tests.up.shutdown import MOMENTS, busy_cores, stop_once

PATTERNS = [(signal.SIGTERM, None), (signal.SIGINT, None), (signal.SIGTERM, 0.05), (signal.SIGINT, 0.001)]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--runs", type=int, default=200)
    parser.add_argument("--no-load", action="store_true", help="leave the cores idle")
    parser.add_argument("--assets", default="", help="assets folder (default: VISIONMESH_ASSETS or the cache)")
    args = parser.parse_args()
    assets = args.assets or os.environ.get("VISIONMESH_ASSETS", "")
    up_args = ["--source", "synthetic", *(["--assets", assets] if assets else []), "--http", "", "--quiet"]
    bad, worst = 0, 0.0
    with tempfile.TemporaryDirectory() as logs, nullcontext() if args.no_load else busy_cores(2):
        for i in range(args.runs):
            moment = MOMENTS[i % len(MOMENTS)]
            signum, gap = PATTERNS[(i // len(MOMENTS)) % len(PATTERNS)]
            elapsed, left = stop_once(Path(logs), up_args, moment, signum, gap)
            worst = max(worst, elapsed)
            bad += bool(left) or elapsed > 5.0
            twice = "twice" if gap is not None else "once"
            print(f"run {i + 1:3d} {moment:9s} {signum.name} {twice:5s} {elapsed:5.2f} s {left or ''}", flush=True)
    print(f"{args.runs - bad} of {args.runs} runs stopped everything within 5 s; worst {worst:.2f} s")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
