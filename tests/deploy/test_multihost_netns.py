"""The services on separate hosts: one network namespace each, joined by a private bridge.

Router, camera, two detector replicas and the tracker with the monitor each get a host of
their own (10.231.0.x, inside namespaces this test makes and deletes). Each frame crosses the
network once on its way to the replica it is assigned to: the camera's host sends about one
frame's bytes per frame (not one per consumer), and the tracking host, where the tracker and the
monitor run, receives a small fraction of that (headers, detections, thumbnail crops). Every service runs with
``--no-shm``: processes in different network namespaces still share /dev/shm and could pass
frames through Zenoh shared memory, which separate machines cannot, so it is turned off to make
the frames cross TCP as they would between hosts.
"""

from __future__ import annotations

import json
import time
from collections import Counter
from pathlib import Path

from shared.procs import wait_for
from tests.deploy.netns import Hosts, Services, require_netns

FRAMES = 120
FRAME_BYTES = 768 * 432 * 3
"""One raw bgr8 frame of the demo video (768x432)."""
HOSTS = ["router", "camera", "det-a", "det-b", "tracking"]  # the tracker and the monitor share one
VIDEO = "videos/one-by-one-person-detection.mp4"


def test_lossless_across_hosts_splits_one_camera_between_two_replicas(shared_data: Path, tmp_path: Path):
    require_netns()
    with Hosts(HOSTS) as hosts, Services(hosts, tmp_path) as services:
        ready, result = tmp_path / "ready.json", tmp_path / "result.json"
        observer = services.observer("tracking", ready, result, 50, "detector=2", "tracker=1", "monitor=1")
        summary = tmp_path / "summary.json"
        services.start("tracking", "tracker", "tracker", "--flow", "lossless")
        monitor = services.start(
            "tracking", "monitor", "monitor", "--http", "", "--summary-json", str(summary), "--exit-at-end"
        )
        services.lossless_detectors(["det-a", "det-b"], "--threads", "1", "--assets", str(shared_data))
        wait_for(ready.exists, 45, 0.2, procs=services.procs, what="both replicas, the tracker and the monitor")
        print("live before the camera starts:", ready.read_text())
        before = {h: hosts.traffic(h) for h in HOSTS}
        camera = services.lossless_camera("camera", shared_data / VIDEO, FRAMES)
        started = time.monotonic()
        assert camera.wait(50) == 0, camera.log()[-3000:]  # it exits once nothing is in flight
        took = time.monotonic() - started
        assert observer.wait(30) == 0, observer.log()[-3000:]
        assert monitor.wait(30) == 0, monitor.log()[-3000:]  # it exits once it wrote the summary
        after = {h: hosts.traffic(h) for h in HOSTS}

    seen = json.loads(result.read_text())
    per_seq = Counter(seq for seq, _ in seen["detections"])
    per_replica = Counter(instance for _, instance in seen["detections"])
    cam = json.loads(summary.read_text())["cameras"]["cam0"]
    print(
        f"{FRAMES} frames across hosts, camera start to exit {took:.1f} s ({FRAMES / took:.1f} frames/s);"
        f" detections per replica {dict(per_replica)}; their frames_detected {seen['detector_stats']}"
    )
    print(
        "monitor summary on the tracking host:",
        {k: cam[k] for k in ("frames_in", "frames_detected", "frames_tracked", "lost", "unique")},
    )
    assert seen["last_seq"] == FRAMES - 1
    assert sorted(per_seq) == list(range(FRAMES)), "some seq was never detected"
    assert set(per_seq.values()) == {1}, f"detected twice: {[s for s, n in per_seq.items() if n > 1]}"
    assert seen["detector_stats"] == dict(per_replica), "replica counters disagree with what arrived"
    assert set(per_replica) == {"det-a", "det-b"}
    assert min(per_replica.values()) >= FRAMES / 2 / 3, f"one replica did almost nothing: {dict(per_replica)}"
    frame_bytes = FRAMES * FRAME_BYTES
    sent = {h: (after[h][1] - before[h][1]) / frame_bytes for h in HOSTS}
    received = {h: (after[h][0] - before[h][0]) / frame_bytes for h in HOSTS}
    print(
        "bytes per frame byte, sent:",
        {h: round(v, 3) for h, v in sent.items()},
        "received:",
        {h: round(v, 3) for h, v in received.items()},
    )
    assert 0.9 < sent["camera"] < 1.3, sent  # once, to the router; not once per consumer
    assert received["det-a"] + received["det-b"] < 1.3, received  # each frame to one replica only
    assert received["tracking"] < 0.10, received  # no full-rate frames for the tracker and monitor
    untracked = sorted(set(range(FRAMES)) - set(seen["tracked"]))
    print(f"seqs without tracks: {untracked}")
    assert cam["frames_in"] == FRAMES and cam["lost"]["frame"] == 0


LIVE_FRAMES = 90
LIVE_FPS = 10


def test_live_across_hosts_sends_each_frame_to_one_replica_only(shared_data: Path, tmp_path: Path):
    """Live flow, 2 replicas on 2 hosts: the camera sends each frame once, on the key of the replica
    that owns its seq, so its host sends about one frame's bytes per frame and the replicas' hosts
    receive one stream between them. When every replica subscribed to vm/cam0/frame and dropped
    the others' frames, the camera's host sent about 2 and each replica's host received 1 (the
    peers connect to each other directly: the router's host forwards almost nothing)."""
    require_netns()
    with Hosts(HOSTS) as hosts, Services(hosts, tmp_path) as services:
        ready, result = tmp_path / "ready.json", tmp_path / "result.json"
        observer = services.observer("tracking", ready, result, 60, "detector=2", settle=2)
        services.live_detectors(["det-a", "det-b"], "--threads", "1", "--workers", "1", "--assets", str(shared_data))
        wait_for(ready.exists, 45, 0.2, procs=services.procs, what="both live replicas")
        before = {h: hosts.traffic(h) for h in HOSTS}
        camera = services.live_camera("camera", shared_data / VIDEO, LIVE_FRAMES, LIVE_FPS)
        assert camera.wait(60) == 0, camera.log()[-3000:]  # it exits at the end of its frames
        after = {h: hosts.traffic(h) for h in HOSTS}
        assert observer.wait(30) == 0, observer.log()[-3000:]

    seen = json.loads(result.read_text())
    published = seen["camera_counters"]
    per_seq = Counter(seq for seq, _ in seen["detections"])
    per_replica = Counter(instance for _, instance in seen["detections"])
    frame_bytes = LIVE_FRAMES * FRAME_BYTES
    sent = {h: (after[h][1] - before[h][1]) / frame_bytes for h in HOSTS}
    received = {h: (after[h][0] - before[h][0]) / frame_bytes for h in HOSTS}
    print(f"live: camera counters {published}; detections per replica {dict(per_replica)}")
    print(f"frames received that were not a replica's own: {seen['detector_not_own']}")
    print(
        "bytes per frame byte, sent:",
        {h: round(v, 3) for h, v in sent.items()},
        "received:",
        {h: round(v, 3) for h, v in received.items()},
    )
    assert published["frames_published"] == LIVE_FRAMES
    # Nearly all on a replica's key: the first may go out before the camera has heard the replicas.
    assert published.get("frames_to_replica_keys", 0) >= LIVE_FRAMES * 3 // 4, published
    assert set(per_replica) == {"det-a", "det-b"}, "both replicas detect"
    assert set(per_seq.values()) == {1}, f"detected twice: {[s for s, n in per_seq.items() if n > 1]}"
    assert 0.5 < sent["camera"] < 1.5, sent  # each frame once, not once per replica
    assert received["det-a"] + received["det-b"] < 1.5, received  # one stream between them, not two
    # At most the frames of the moment before each replica heard the other (it then leaves vm/*/frame).
    assert sum(seen["detector_not_own"].values()) <= 10, seen["detector_not_own"]
