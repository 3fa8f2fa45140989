"""N cameras and K detector replicas on one router, at its smallest: 2 cameras, 2 replicas, live.

Each replica serves every camera it discovers, and takes the frames of each whose
``seq % K`` is its index among the live replicas (sorted by name): no coordinator. Each camera
applies the same rule and sends a frame only to its owner, on the owner's own key.
"""

from __future__ import annotations

import threading
import time
from collections import Counter

from shared import messages as m
from tests.harness import Mesh

CAMERAS = ("cam-a", "cam-b")
REPLICAS = ("det-0", "det-1")
ENOUGH = 6  # detections of each camera by each replica


def test_two_cameras_two_replicas_live(mesh: Mesh, shared_data):
    detections: list[tuple[str, int, str]] = []
    tracks: Counter = Counter()
    lock = threading.Lock()

    def on_detections(sample):
        msg = m.decode(sample.payload.to_bytes(), m.Detections, str(sample.encoding))
        with lock:
            detections.append((msg.camera_id, msg.seq, msg.instance))

    def on_tracks(sample):
        msg = m.decode(sample.payload.to_bytes(), m.Tracks, str(sample.encoding))
        with lock:
            tracks[msg.camera_id] += 1

    session = mesh.session
    assert session is not None  # the mesh opened it, or its fixture failed
    subs = [
        session.declare_subscriber(f"{mesh.prefix}/*/detections", on_detections),
        session.declare_subscriber(f"{mesh.prefix}/*/tracks", on_tracks),
    ]
    try:
        replicas = [
            mesh.start(r, "detector", "--instance", r, "--threads", "1", "--assets", str(shared_data)) for r in REPLICAS
        ]
        tracker = mesh.start("tracker", "tracker")
        for name, proc in zip(REPLICAS, replicas):
            mesh.wait_ready("detector", name, timeout=60, proc=proc)
        mesh.wait_ready("tracker", "*", timeout=30, proc=tracker)
        # Cameras join a running deployment, as a camera added at run time does.
        for cam in CAMERAS:
            mesh.start(cam, "camera", "--source", "synthetic:320x240", "--camera-id", cam, "--fps", "5")
        deadline = time.monotonic() + 40
        while time.monotonic() < deadline:
            with lock:
                pairs = Counter((cam, inst) for cam, _, inst in detections)
                done = all(pairs[(c, r)] >= ENOUGH for c in CAMERAS for r in REPLICAS)
                done = done and all(tracks[c] >= 2 * ENOUGH for c in CAMERAS)
            if done:
                break
            time.sleep(0.2)
        stats = {r: mesh.stats("detector", r).counters for r in REPLICAS}
    finally:
        for sub in subs:
            sub.undeclare()

    with lock:
        pairs = Counter((cam, inst) for cam, _, inst in detections)
        per_seq = Counter((cam, seq) for cam, seq, _ in detections)
        off_split = [(cam, seq, inst) for cam, seq, inst in detections if seq % len(REPLICAS) != REPLICAS.index(inst)]
    print("detections per (camera, replica):", dict(sorted(pairs.items())))
    print("tracks per camera:", dict(tracks))
    print(
        "replica counters:",
        {
            r: {k: c.get(k, 0) for k in ("frames_detected", "frames_for_other_replicas", "frames_skipped")}
            for r, c in stats.items()
        },
    )
    for cam in CAMERAS:
        assert tracks[cam] > 0, f"no tracks for {cam}"
        for replica in REPLICAS:
            assert pairs[(cam, replica)] > 0, f"{replica} detected nothing of {cam}"
    assert not off_split, f"frames taken against the seq % {len(REPLICAS)} split: {off_split[:5]}"
    assert max(per_seq.values()) == 1, "a frame was detected by both replicas"
