"""1, 2 and 4 synthetic cameras at 15 fps with 1 and 2 live detector replicas, through a router;
and (bench/hosts.py) the bytes a camera's host sends per frame to 2 replicas on 2 other hosts, lossless and live.

Every configuration runs against its own key prefix on one private ``visionmesh router``, with
one tracker. This process subscribes to ``<prefix>/*/detections`` and counts distinct frames
per camera over the measured span (after warm-up), and takes latency as its receive time
minus the frame's capture stamp. Throughput is compared with 1 camera and 1 replica, measured
in the same run; configurations alternate order rep after rep.

On a 2-core machine every process of a configuration shares the same two cores (router,
tracker, cameras, replicas each with onnxruntime's default threads, this process), so more
replicas cannot add compute: the figures show the overhead curve, not how it scales on more
cores.
"""

from __future__ import annotations

import secrets
import sys
import tempfile
import threading
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import zenoh

from bench import hosts
from bench.common import Row, assets_dir, interleaved, median
from shared import messages as m
from shared.procs import ManagedProcess, free_port, retry_port_clash, stop_all, visionmesh, wait_for
from shared.zsession import closed_config

BENCH = "scale"
FPS = 15
CONFIGS = [(1, 1), (2, 1), (4, 1), (1, 2), (2, 2), (4, 2)]
"""(cameras, detector replicas)"""


def name(cams: int, replicas: int) -> str:
    return f"{cams} cam x {replicas} det"


class Counter:
    """Detections per camera: distinct seqs and latencies, counted only while ``on``."""

    def __init__(self):
        self.lock = threading.Lock()
        self.on = False
        self.seen_any: set[str] = set()
        self.seqs: dict[str, set[int]] = defaultdict(set)
        self.latency_ms: list[float] = []
        self.duplicates = 0

    def __call__(self, sample: zenoh.Sample) -> None:
        now = time.time_ns()
        try:
            msg = m.decode(sample.payload.to_bytes(), m.Detections)
        except m.DecodeError:
            return
        with self.lock:
            self.seen_any.add(msg.camera_id)
            if not self.on:
                return
            if msg.seq in self.seqs[msg.camera_id]:
                self.duplicates += 1
                return
            self.seqs[msg.camera_id].add(msg.seq)
            # From the camera's read, on the wall clock: a synthetic source's stamp is media time.
            self.latency_ms.append((now - (msg.frame_read_ns or msg.stamp_ns)) / 1e6)


class Mesh:
    """A private router and one client session on it, shared by every configuration."""

    def __init__(self, log_dir: Path):
        self.log_dir = log_dir
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.router = ManagedProcess(
            "router",
            visionmesh("router", "-l", self.endpoint, "--no-multicast-scouting", "--prefix", "benchrouter"),
            log_dir,
        )
        conf = closed_config(connect=[self.endpoint], mode="client")
        self.session = wait_for(lambda: self._open(conf), 20, 0.2, procs=[self.router], what="a router session")

    @staticmethod
    def _open(conf):
        try:
            return zenoh.open(conf)
        except Exception:  # the router is not listening yet
            return None

    def live(self, prefix: str, service: str) -> int:
        return sum(1 for r in self.session.liveliness().get(f"{prefix}/svc/{service}/*", timeout=1.0) if r.ok)

    def close(self) -> None:
        self.session.close()
        self.router.stop()


def measure(mesh: Mesh, cams: int, replicas: int, seconds: float) -> dict:
    prefix = f"bench{secrets.token_hex(3)}"
    common = ["--prefix", prefix, "-e", mesh.endpoint, "--no-multicast-scouting"]
    counter = Counter()
    sub = mesh.session.declare_subscriber(f"{prefix}/*/detections", counter)
    procs: list[ManagedProcess] = []
    tag = f"{prefix}-{cams}x{replicas}"
    try:
        procs.append(
            ManagedProcess(f"{tag}-tracker", visionmesh("tracker", "--instance", "tracker", *common), mesh.log_dir)
        )
        for i in range(replicas):
            procs.append(
                ManagedProcess(
                    f"{tag}-detector-{i}",
                    visionmesh(
                        "detector",
                        "--instance",
                        f"detector-{i}",
                        "--flow",
                        "live",
                        "--assets",
                        str(assets_dir()),
                        *common,
                    ),
                    mesh.log_dir,
                )
            )
        wait_for(
            lambda: mesh.live(prefix, "detector") == replicas and mesh.live(prefix, "tracker") == 1,
            90,
            0.2,
            procs=[procs[-1]],
            what="the detectors and the tracker",
        )
        for c in range(cams):
            procs.append(
                ManagedProcess(
                    f"{tag}-cam{c}",
                    visionmesh(
                        "camera",
                        "--source",
                        "synthetic",
                        "--camera-id",
                        f"cam{c}",
                        "--instance",
                        f"cam{c}",
                        "--fps",
                        str(FPS),
                        *common,
                    ),
                    mesh.log_dir,
                )
            )
        wait_for(lambda: len(counter.seen_any) == cams, 60, 0.2, procs=[procs[-1]], what="detections from every camera")
        time.sleep(2.0)  # replicas settle their split, queues reach their steady state
        with counter.lock:
            counter.on = True
        started = time.monotonic()
        time.sleep(seconds)
        with counter.lock:
            counter.on = False
            elapsed = time.monotonic() - started
            per_cam = {f"cam{c}": len(counter.seqs.get(f"cam{c}", ())) / elapsed for c in range(cams)}
            lat = np.array(counter.latency_ms) if counter.latency_ms else np.array([np.nan])
            duplicates = counter.duplicates
    finally:
        sub.undeclare()
        stop_all(procs)
    return {
        "total": sum(per_cam.values()),
        "per_cam": per_cam,
        "p50": float(np.percentile(lat, 50)),
        "p95": float(np.percentile(lat, 95)),
        "duplicates": duplicates,
    }


def run(quick: bool) -> list[Row]:
    seconds = 4.0 if quick else 8.0
    reps = 1 if quick else 2
    results: dict[str, list[dict]] = defaultdict(list)
    with tempfile.TemporaryDirectory(prefix="bench-scale-") as tmp:
        mesh = retry_port_clash(lambda: Mesh(Path(tmp)))
        try:

            def once(cams, replicas):
                def go():
                    r = measure(mesh, cams, replicas, seconds)
                    results[name(cams, replicas)].append(r)
                    print(
                        f"   {name(cams, replicas)}: {r['total']:.1f} det/s, p50 {r['p50']:.1f} ms",
                        file=sys.stderr,
                        flush=True,
                    )
                    return r["total"]

                return go

            totals = interleaved({name(c, r): once(c, r) for c, r in CONFIGS}, reps)
        finally:
            mesh.close()

    anchor = name(1, 1)
    rows = []
    for cams, replicas in CONFIGS:
        key = name(cams, replicas)
        rs = results[key]
        per_cam = {cam: median([r["per_cam"][cam] for r in rs]) for cam in rs[0]["per_cam"]}
        shown = ", ".join(f"{v:.1f}" for v in per_cam.values())
        dup = sum(r["duplicates"] for r in rs)
        rows.append(
            Row(
                BENCH,
                f"detections/s {key}",
                median(totals[key]),
                median(totals[anchor]),
                anchor,
                "1/s",
                note=f"offered {cams * FPS}/s; per camera {shown}"
                + (f"; {dup} duplicate detections" if dup else "")
                + (
                    "; every process shares the 2 cores: this is the overhead curve, not scaling"
                    if key == anchor
                    else ""
                ),
                samples={
                    "total": [round(v, 2) for v in totals[key]],
                    "per_cam": {c: [round(r["per_cam"][c], 2) for r in rs] for c in per_cam},
                },
            )
        )
    for cams, replicas in CONFIGS:
        key = name(cams, replicas)
        rs = results[key]
        rows.append(
            Row(
                BENCH,
                f"latency p50 {key}",
                median([r["p50"] for r in rs]),
                median([r["p50"] for r in results[anchor]]),
                anchor,
                "ms",
                note=f"p95 {median([r['p95'] for r in rs]):.1f} ms; the camera's read to"
                " detections at the bench process (via the router)",
                samples={"p50": [round(r["p50"], 2) for r in rs], "p95": [round(r["p95"], 2) for r in rs]},
            )
        )
    return rows + hosts.run(quick)
