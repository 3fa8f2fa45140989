"""Detector replicas and workers: the work is split, nothing is done twice, a death is absorbed."""

import collections
import queue
import time

import msgspec

from shared.procs import wait_for

VIDEO = "videos/one-by-one-person-detection.mp4"


def collect_detections(session, key="vm/cam0/detections"):
    inbox = queue.SimpleQueue()
    sub = session.declare_subscriber(key, lambda s: inbox.put((time.monotonic(), s.payload.to_bytes())))
    return sub, inbox


def drain(inbox):
    out = []
    while True:
        try:
            t, payload = inbox.get_nowait()
        except queue.Empty:
            return out
        msg = msgspec.msgpack.decode(payload)
        out.append((t, msg["seq"], msg["instance"]))


def start_replicas(mesh, shared_data, names, workers=2):
    procs = [
        mesh.start(
            n,
            "detector",
            "--instance",
            n,
            "--flow",
            "lossless",
            "--threads",
            "1",
            "--workers",
            str(workers),
            "--assets",
            str(shared_data),
        )
        for n in names
    ]
    for n, p in zip(names, procs):
        mesh.wait_ready("detector", n, proc=p)
    return procs


def gather(inbox, seen: list) -> list:
    """``seen``, with what has arrived since moved into it."""
    seen.extend(drain(inbox))
    return seen


def start_camera(mesh, shared_data, frames: int):
    """A finite lossless run of ``frames`` frames of the video."""
    argv = ["--source", str(shared_data / VIDEO), "--flow", "lossless", "--no-loop", "--max-frames", str(frames)]
    return mesh.start("camera", "camera", *argv)


def finish(cam, sub, inbox, frames: int, seen: list) -> list:
    """``seen`` and the rest of the detections, once the camera has ended its run and a detection
    of each of its ``frames`` seqs is here (the camera ends when every frame is done, but a
    detection may still be on its way then)."""
    assert cam.wait(120) == 0, cam.log()
    wait_for(lambda: len({seq for _, seq, _ in gather(inbox, seen)}) >= frames, 10)
    sub.undeclare()
    return gather(inbox, seen)


def lossless_run(mesh, shared_data, frames):
    """(arrival, seq, instance) of every detection of a finite lossless camera run."""
    sub, inbox = collect_detections(mesh.session)
    return finish(start_camera(mesh, shared_data, frames), sub, inbox, frames, [])


def test_two_replicas_split_the_frames_exactly_once(mesh, shared_data):
    start_replicas(mesh, shared_data, ["det-a", "det-b"])
    got = lossless_run(mesh, shared_data, 200)
    seqs = collections.Counter(seq for _, seq, _ in got)
    share = collections.Counter(inst for _, _, inst in got)
    print(f"200 frames, two replicas: share {dict(share)}")
    assert sorted(seqs) == list(range(200)) and set(seqs.values()) == {1}
    assert min(share.values()) >= 60, share


def test_killing_a_replica_hands_its_frames_to_the_other(mesh, shared_data):
    a, b = start_replicas(mesh, shared_data, ["det-a", "det-b"])
    sub, inbox = collect_detections(mesh.session)
    cam = start_camera(mesh, shared_data, 240)
    seen = []
    wait_for(lambda: len(gather(inbox, seen)) >= 80, 60, 0.02, what="80 detections before the kill")
    a.kill9()
    killed_at = time.monotonic()
    seen = finish(cam, sub, inbox, 240, seen)
    after = [(t, seq, inst) for t, seq, inst in seen if t > killed_at]
    assert after and all(inst == "det-b" for t, _, inst in after if t > killed_at + 0.2)
    seqs = collections.Counter(seq for _, seq, _ in seen)
    assert sorted(seqs) == list(range(240)), "every frame detected"
    repeats = [s for s, n in seqs.items() if n > 1]
    print(
        f"kill -9 det-a after {sum(1 for x in seen if x[0] <= killed_at)} detections; "
        f"det-b took over; frames done twice (in flight at the kill): {repeats}"
    )
    assert len(repeats) <= 3  # at most the dead replica's window: 2 workers + 1 on its way
    # Frames the dead replica held were re-sent: the survivor had them well within 1 s.
    gap = max(t2 - t1 for (t1, _, _), (t2, _, _) in zip(after, after[1:])) if len(after) > 1 else 0
    print(
        f"longest pause in detections after the kill: {gap * 1000:.0f} ms; "
        f"first detection after the kill: {(after[0][0] - killed_at) * 1000:.0f} ms"
    )
    assert after[0][0] - killed_at < 1.0
    assert "end of stream after 240 frames" in cam.log()
    assert b.alive()


def test_one_detector_with_three_workers_detects_each_frame_once(mesh, shared_data):
    """Three frames in the model at once, out of one process: none lost, none twice."""
    start_replicas(mesh, shared_data, ["det-w"], workers=3)
    seqs = collections.Counter(seq for _, seq, _ in lossless_run(mesh, shared_data, 120))
    assert sorted(seqs) == list(range(120)) and set(seqs.values()) == {1}
    status = mesh.stats("detector", "det-w")
    assert status.info["workers"] == "3" and status.counters["frames_detected"] == 120
    assert status.counters.get("handler_errors", 0) == 0


def test_live_workers_take_the_newest_frames_and_never_the_same_one(mesh, shared_data):
    det = mesh.start(
        "det-live",
        "detector",
        "--instance",
        "det-live",
        "--workers",
        "2",
        "--threads",
        "1",
        "--assets",
        str(shared_data),
    )
    mesh.wait_ready("detector", "det-live", proc=det)
    sub, inbox = collect_detections(mesh.session)
    mesh.start("camera", "camera", "--source", "synthetic", "--fps", "60")
    deadline = time.monotonic() + 30
    got = []
    while len(got) < 40 and time.monotonic() < deadline:
        got += drain(inbox)
        time.sleep(0.05)
    sub.undeclare()
    seqs = collections.Counter(seq for _, seq, _ in got)
    assert len(seqs) >= 40 and set(seqs.values()) == {1}, seqs
    status = mesh.stats("detector", "det-live")
    assert status.info["workers"] == "2" and status.counters.get("handler_errors", 0) == 0
