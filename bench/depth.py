"""What 3D costs per frame, 20 detections: ours with depth against the same frame without it.

Detector: building and encoding a frame's Detections (the anchor), against the same plus the
3D hook (``services/detector/localize.py``: pair by stamp, decode the DepthFrame held from a
real Zenoh session, robust depth for every box, undistort, back-project, extrinsics); and the
hook side by side with the bare localisation core (``shared.geometry.localize`` on the same
boxes and depth image), so that what the hook adds around the core shows. Tracker: the 3D step
(``services/tracker/spatial.py``: positions and velocities of 20 tracks, the cross-camera
fusion) on its own, as the time it adds to a frame. Times are this thread's CPU time
(``time.thread_time``): on a shared, loaded machine wall time mostly measures the wait for a
core. Interleaved reps; medians; target: 3D adds at most 0.5 ms a frame, detector and tracker
together.

    python -m bench --only depth
"""

from __future__ import annotations

import time

import numpy as np
import zenoh

from bench.common import Row, interleaved, median
from services.detector.localize import DepthLocalizer
from services.tracker.spatial import Spatial
from shared import messages as m
from shared.geometry import Intrinsics, StaticTransform, localize
from shared.procs import free_port, wait_for
from shared.service import Service
from shared.settings import CommonSettings
from shared.zsession import closed_config
from tests.samples import detections, person

BENCH = "depth"
N_DETECTIONS = 20
STAMP = 1_700_000_000_000_000_000
INTR = Intrinsics(640, 480, 525.0, 525.0, 319.5, 239.5, "plumb_bob", (-0.18, 0.04, 0.0007, -0.0005, 0.0))
EXTRINSICS = "0.1 0.5 1.2 -0.5 0.5 -0.5 0.5"


def _boxes(n: int) -> np.ndarray:
    rng = np.random.default_rng(0)
    x, y = rng.uniform(0, 560, n), rng.uniform(0, 300, n)
    return np.column_stack((x, y, x + rng.uniform(20, 80, n), y + rng.uniform(60, 180, n)))


def _detections(boxes: np.ndarray, stamp: int) -> m.Detections:
    return detections([person(b) for b in boxes.tolist()], stamp_ns=stamp, model="yolox_nano")


def _session() -> zenoh.Session:
    return zenoh.open(closed_config(listen=[f"tcp/127.0.0.1:{free_port()}"]))


def _send(session: zenoh.Session, depth: np.ndarray) -> None:
    info = m.CameraInfo.of("cam0", STAMP, INTR, "cam0_optical_frame")
    session.put("vm/cam0/camera_info", m.encode(info), encoding=m.CameraInfo.wire_encoding())
    msg = m.DepthFrame(
        camera_id="cam0",
        seq=0,
        stamp_ns=STAMP,
        width=640,
        height=480,
        encoding="16UC1",
        data=depth.data.cast("B"),
    )
    session.put(
        "vm/cam0/depth",
        m.encode(msg),
        encoding=m.DepthFrame.wire_encoding(),
        attachment=m.encode_header(m.FrameHeader(0, STAMP, "", "")),
    )


def run(quick: bool = False) -> list[Row]:
    reps, inner = (7, 50) if quick else (15, 200)
    boxes = _boxes(N_DETECTIONS)
    depth = np.random.default_rng(1).integers(500, 6000, (480, 640)).astype(np.uint16)
    session = _session()
    svc = Service(session, "tool", CommonSettings(instance="bench-depth"))
    loc = DepthLocalizer(session, svc, [f"cam0={EXTRINSICS}"])
    try:
        _send(session, depth)
        wait_for(lambda: "cam0" in loc.infos and len(loc.pairers.get("cam0") or ()), 5, 0.01, what="the depth")
        probe = _detections(boxes, STAMP)
        loc.fill(probe)
        assert all(d.position_m is not None for d in probe.detections), "3D hook did not run"

        def detector(with_3d: bool):
            def once() -> float:
                t0 = time.thread_time()
                for _ in range(inner):
                    msg = _detections(boxes, STAMP)
                    if with_3d:
                        loc.fill(msg)
                    m.encode(msg)
                return (time.thread_time() - t0) / inner * 1e3

            return once

        transform = StaticTransform.parse(EXTRINSICS, "base_link", "cam0_optical_frame")

        def core() -> float:
            """The bare localisation core on the same boxes and depth: no pairing, no decode."""
            t0 = time.thread_time()
            for _ in range(inner):
                localize(boxes, depth, INTR, scale_m=0.001, transform=transform)
            return (time.thread_time() - t0) / inner * 1e3

        det = interleaved({"with 3D": detector(True), "without 3D": detector(False), "core": core}, reps)
        located = _detections(boxes, STAMP)
        loc.fill(located)
        tracker_ms = _tracker_step_ms(located, reps, inner)
    finally:
        loc.close()
        svc.close()
        session.close()
    ours, anchor, bare = median(det["with 3D"]), median(det["without 3D"]), median(det["core"])
    added = ours - anchor + median(tracker_ms)
    rows = [
        Row(
            BENCH,
            f"detector frame, {N_DETECTIONS} dets, with 3D",
            ours,
            anchor,
            "the same without 3D",
            "ms",
            note="3D: pair + decode depth + robust depth + undistort + extrinsics",
            samples={k: [round(v, 4) for v in vs] for k, vs in det.items()},
        ),
        Row(
            BENCH,
            f"detector 3D hook, {N_DETECTIONS} dets",
            ours - anchor,
            bare,
            "the bare localisation core (shared.geometry.localize)",
            "ms",
            note="the hook's share beyond the core: pairing, decoding the DepthFrame, filling the detections",
        ),
        Row(
            BENCH,
            f"tracker 3D step, {N_DETECTIONS} tracks",
            median(tracker_ms),
            unit="ms",
            samples={"ours": [round(v, 4) for v in tracker_ms]},
        ),
        Row(BENCH, "3D added per frame (detector + tracker)", added, unit="ms", target="<= +0.5 ms", met=added <= 0.5),
    ]
    return rows


def _tracker_step_ms(msg: m.Detections, reps: int, inner: int) -> list[float]:
    """Spatial.on_tracks for 20 tracks per frame, each frame a little later, moving."""
    spatial = Spatial()
    tracks = [
        m.Track(
            track_id=i,
            class_id=0,
            label="person",
            score=0.8,
            box=d.box,
            velocity=[0.0, 0.0],
            age_s=1.0,
            hits=5,
            state="tracked",
        )
        for i, d in enumerate(msg.detections)
    ]
    out, stamp = [], STAMP
    for _ in range(reps):
        t0 = time.thread_time()
        for _ in range(inner):
            stamp += 33_000_000
            msg.stamp_ns = stamp
            spatial.on_tracks(msg, tracks)
        out.append((time.thread_time() - t0) / inner * 1e3)
    return out


if __name__ == "__main__":
    from bench.__main__ import table

    print(table(run(quick=True)))
