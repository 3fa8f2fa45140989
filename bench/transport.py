"""Transport: 640x480 bgr8 frames between two processes, visionmesh's path against raw zenoh."""

from __future__ import annotations

import json
import subprocess

from bench.common import REPO, Row, interleaved, median, python, ratio_row
from shared.procs import free_port, spawn


def _pair(mode: str, shm: bool, count: int, rate: float) -> dict:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    common = [
        "--mode",
        mode,
        "--endpoint",
        endpoint,
        "--count",
        str(count),
        "--rate",
        str(rate),
        "--shm",
        str(int(shm)),
    ]
    peer = [python(), "-m", "bench.transport_peer"]
    sub = spawn([*peer, "sub", *common], cwd=REPO, stdout=subprocess.PIPE, text=True)
    pub = None
    try:
        assert sub.stdout.readline().strip() == "ready"
        pub = spawn([*peer, "pub", *common], cwd=REPO)
        assert pub.wait(120) == 0
        out, _ = sub.communicate(timeout=60)
        return json.loads(out.strip().splitlines()[-1])
    finally:
        for proc in (sub, pub):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait()


def run(quick: bool = False) -> list[Row]:
    reps = 2 if quick else 5
    count = 600 if quick else 2000
    rows = []
    for shm in (True, False):
        label = "shm on" if shm else "shm off"
        results: dict[str, list[dict]] = {"raw": [], "ours": []}

        def throughput(mode):
            def once():
                r = _pair(mode, shm, count, 0.0)
                results[mode].append(r)
                return r["msg_per_s"]

            return once

        values = interleaved({"ours": throughput("ours"), "raw": throughput("raw")}, reps)
        shm_share = median([r["in_shm"] / max(1, r["received"]) for r in results["ours"]])
        note = f"{100 * shm_share:.0f}% of our frames arrived in shared memory"
        if not shm:  # not this project's cost: see bench/README.md
            note += (
                "; information only: over TCP Zenoh moves a payload of exactly 640x480x3 bytes"
                " (the raw anchor) much slower than a slightly longer one (ours)"
            )
        rows.append(
            ratio_row(
                "transport",
                f"throughput, {label}" + ("" if shm else " (information)"),
                values,
                "ours",
                "raw",
                "msg/s",
                min_ratio=0.95 if shm else None,
                note=note,
            )
        )
        lat = interleaved(
            {
                "ours": lambda: _pair("ours", shm, 300, 100.0)["p50_ms"],
                "raw": lambda: _pair("raw", shm, 300, 100.0)["p50_ms"],
            },
            reps,
        )
        o, a = median(lat["ours"]), median(lat["raw"])
        rows.append(
            Row(
                "transport",
                f"p50 latency at 100 msg/s, {label}",
                o,
                a,
                "raw",
                "ms",
                target="<= raw + 0.1 ms" if shm else "",
                met=(o - a <= 0.1) if shm else None,
                samples=lat,
            )
        )
        if shm:
            # The live pipeline's rate: what one frame hop costs when the cores are mostly idle
            # between frames (the floor under bench/pipeline.py's live latency).
            slow = interleaved(
                {
                    "ours": lambda: _pair("ours", shm, 40 if quick else 80, 10.0)["p50_ms"],
                    "raw": lambda: _pair("raw", shm, 40 if quick else 80, 10.0)["p50_ms"],
                },
                min(reps, 3),
            )
            rows.append(
                ratio_row(
                    "transport",
                    "p50 latency at 10 msg/s, shm on",
                    slow,
                    "ours",
                    "raw",
                    "ms",
                    note="one 640x480 frame hop at the live demo's rate, put to decoded",
                )
            )
    return rows
