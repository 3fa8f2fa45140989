"""Live replicas on their own keys, with real processes on a private router: two live detector
replicas and a live camera. The camera sends each frame to its owner's key only, so neither
replica receives the other's frames; ``vm/cam0/frame`` carries frames only while somebody else
subscribes there."""

from __future__ import annotations

import queue

from shared import messages as m
from shared.procs import wait_for
from tests.integration.test_detector_replicas import collect_detections, drain

REPLICAS = ("det-a", "det-b")


def _replica(mesh, shared_data, name: str):
    argv = ["--instance", name, "--workers", "1", "--threads", "1", "--assets", str(shared_data)]
    return mesh.start(name, "detector", *argv)


def _not_for_us(mesh, name: str) -> int:
    """Frames a replica received that were not its own: zero once the camera routes."""
    counters = mesh.stats("detector", name).counters
    return counters.get("frames_for_other_replicas", 0) + counters.get("frames_for_other_consumers", 0)


def _published(mesh) -> dict[str, int]:
    return mesh.stats("camera", "cam0").counters


def test_two_live_replicas_each_receive_only_their_own_frames(mesh, shared_data):
    procs = [_replica(mesh, shared_data, name) for name in REPLICAS]
    for name, proc in zip(REPLICAS, procs):
        mesh.wait_ready("detector", name, proc=proc)
    sub, inbox = collect_detections(mesh.session)
    camera = mesh.start("camera", "camera", "--source", "synthetic:320x240", "--fps", "15")
    mesh.wait_ready("camera", "cam0", proc=camera)
    wait_for(
        lambda: mesh.stats("camera", "cam0").gauges.get("live_replicas") == 2,
        30,
        0.2,
        what="the camera to count two live replicas",
        procs=[camera, *procs],
    )
    # Steady from here: the replicas left vm/*/frame (each sees the other), the camera routes.
    wait_for(lambda: drain(inbox), 60, 0.1, what="a first detection", procs=[camera, *procs])
    before = {name: _not_for_us(mesh, name) for name in REPLICAS}
    start = _published(mesh)["frames_to_replica_keys"]
    got: list[tuple[float, int, str]] = []

    def both_replicas_and_30_routed_frames() -> bool:
        got.extend(drain(inbox))
        routed = _published(mesh)["frames_to_replica_keys"]
        return {inst for _, _, inst in got} == set(REPLICAS) and routed >= start + 30

    wait_for(
        both_replicas_and_30_routed_frames,
        90,
        0.2,
        what="detections from both replicas and 30 routed frames",
        procs=[camera, *procs],
    )
    got += drain(inbox)
    sub.undeclare()
    after = {name: _not_for_us(mesh, name) for name in REPLICAS}
    counters = _published(mesh)
    print(f"routed {counters['frames_to_replica_keys']}, on vm/cam0/frame {counters.get('frames_on_frame_key', 0)}")
    print(f"detections {len(got)}; frames a replica received but did not own: {before} -> {after}")
    assert after == before, "a replica received frames that were not its own"
    seqs = [seq for _, seq, _ in got]
    assert len(seqs) == len(set(seqs)), "a frame detected twice"
    # The camera applied the replicas' own rule: det-a (first by name) owns the even seqs.
    assert {inst for _, seq, inst in got if seq % 2 == 0} <= {"det-a"}, got
    assert {inst for _, seq, inst in got if seq % 2 == 1} <= {"det-b"}, got


def test_the_frame_key_carries_frames_only_while_somebody_else_subscribes(mesh, shared_data):
    procs = [_replica(mesh, shared_data, name) for name in REPLICAS]
    for name, proc in zip(REPLICAS, procs):
        mesh.wait_ready("detector", name, proc=proc)
    camera = mesh.start("camera", "camera", "--source", "synthetic:320x240", "--fps", "15")
    mesh.wait_ready("camera", "cam0", proc=camera)
    wait_for(lambda: _published(mesh).get("frames_to_replica_keys", 0) > 10, 30, 0.2, procs=[camera, *procs])

    def frame_key_grows(by: int) -> bool:
        first = _published(mesh)
        wait_for(
            lambda: _published(mesh)["frames_to_replica_keys"] >= first["frames_to_replica_keys"] + by,
            30,
            0.2,
            what=f"{by} more routed frames",
            procs=[camera],
        )
        return _published(mesh).get("frames_on_frame_key", 0) > first.get("frames_on_frame_key", 0)

    # Nobody but the replicas: routed frames only (the replicas left vm/cam0/frame).
    assert wait_for(lambda: not frame_key_grows(10), 30, 0.1), "frames on vm/cam0/frame with nobody there"
    viewer: queue.SimpleQueue[m.Frame] = queue.SimpleQueue()
    watch = mesh.session.declare_subscriber(
        "vm/cam0/frame", lambda s: viewer.put(m.decode(s.payload.to_bytes(), m.Frame, str(s.encoding)))
    )
    try:
        first = viewer.get(timeout=30)  # a viewer (the monitor, the recorder) gets every frame again
        second = viewer.get(timeout=10)
        assert first.camera_id == "cam0" and second.seq > first.seq
        wait_for(lambda: viewer.qsize() >= 10, 30, 0.1, what="10 frames for the viewer", procs=[camera])
        seqs = [viewer.get_nowait().seq for _ in range(10)]
        assert seqs == sorted(seqs) and len(set(seqs)) == 10  # newest first, none twice
    finally:
        watch.undeclare()
    assert wait_for(lambda: not frame_key_grows(10), 30, 0.1), "frames on vm/cam0/frame after the viewer left"


def test_when_a_replica_dies_the_other_takes_every_frame_again(mesh, shared_data):
    procs = [_replica(mesh, shared_data, name) for name in REPLICAS]
    for name, proc in zip(REPLICAS, procs):
        mesh.wait_ready("detector", name, proc=proc)
    sub, inbox = collect_detections(mesh.session)
    camera = mesh.start("camera", "camera", "--source", "synthetic:320x240", "--fps", "10")
    mesh.wait_ready("camera", "cam0", proc=camera)
    wait_for(lambda: _published(mesh).get("frames_to_replica_keys", 0) > 5, 30, 0.2, procs=[camera, *procs])
    procs[0].kill9()  # det-a: its token goes with its session
    killed = _published(mesh)["frames_published"]
    got: list[tuple[float, int, str]] = []

    def both_parities_from_det_b() -> bool:
        got.extend(drain(inbox))
        return {seq % 2 for _, seq, inst in got if inst == "det-b" and seq > killed + 10} == {0, 1}

    # Alone again, det-b takes vm/*/frame once more and the camera publishes there alone.
    wait_for(both_parities_from_det_b, 60, 0.2, what="det-b detecting even and odd seqs", procs=[camera, procs[1]])
    sub.undeclare()
    assert mesh.stats("camera", "cam0").gauges["live_replicas"] == 1
