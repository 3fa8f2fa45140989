"""Motion gating end to end: camera, motion stage, gated detector and tracker as real processes
on a scene built here (still, a person walking through, still), with the real YOLOX model."""

from __future__ import annotations

import queue

import msgspec

from shared.procs import wait_for
from tests.motion.scene import write_scene

FPS = 10  # a folder's own media rate: stamps, which the gate and the tracker go by, follow the wall clock
STILL_BEFORE, MOVING, STILL_AFTER = 20, 14, 30


def test_gated_detector_skips_still_frames_and_counts_the_person_once(mesh, shared_data, tmp_path):
    places = write_scene(shared_data, tmp_path / "scene", STILL_BEFORE, MOVING, STILL_AFTER)
    first_moving = STILL_BEFORE
    total = len(places)
    inbox: queue.SimpleQueue = queue.SimpleQueue()
    subs = [
        mesh.session.declare_subscriber(f"vm/cam0/{stream}", lambda s, k=stream: inbox.put((k, s.payload.to_bytes())))
        for stream in ("detections", "events")
    ]
    procs = {
        "motion": mesh.start("motion", "motion", "--instance", "motion"),
        "detector": mesh.start(
            "detector", "detector", "--instance", "det", "--motion-gate", "--threads", "1", "--assets", str(shared_data)
        ),
        "tracker": mesh.start("tracker", "tracker", "--instance", "trk", "--no-thumbnails"),
    }
    for service, instance in (("motion", "motion"), ("detector", "det"), ("tracker", "trk")):
        mesh.wait_ready(service, instance, proc=procs[service], timeout=60)
    camera = mesh.start(
        "camera", "camera", "--source", str(tmp_path / "scene"), "--fps", str(FPS), "--no-loop", "--camera-id", "cam0"
    )
    assert camera.wait(60) == 0, camera.log_tail()
    detections: dict[int, bool] = {}  # seq -> skipped
    events = []

    def take() -> None:
        while not inbox.empty():
            kind, payload = inbox.get()
            msg = msgspec.msgpack.decode(payload)
            if kind == "detections":
                detections[msg["seq"]] = msg.get("skipped", False)
            else:
                events.append(msg)

    def tracker_counters() -> dict:
        return mesh.stats("tracker", "trk").counters

    # Every frame detected (or skipped) and tracked, then every event the tracker published here.
    wait_for(lambda: take() or total - 1 in detections, 20, what="the last frame's detections")
    wait_for(lambda: tracker_counters().get("frames_tracked", 0) >= len(detections), 10, what="the tracker")
    published = tracker_counters().get("events_published", 0)
    wait_for(lambda: take() or len(events) >= published, 10, what=f"the tracker's {published} events")
    new_events = [e for e in events if e["kind"] == "new"]
    for sub in subs:
        sub.undeclare()
    counters = mesh.stats("detector", "det").counters
    inferred = sorted(seq for seq, skipped in detections.items() if not skipped)
    print(
        f"{len(detections)} of {total} frames seen, inferred {inferred}; detector counters"
        f" { {k: v for k, v in counters.items() if k.startswith(('gate_', 'frames_'))} }"
    )

    # Still at first: only keep-alive frames (one a second: at most 3 in 2 s) are inferred.
    still = [seq for seq in range(1, first_moving) if seq in detections]
    assert len(still) >= first_moving - 3, detections
    assert sum(not detections[s] for s in still) <= 3, inferred
    # Motion: inference resumes within one frame of the person's appearance and stays on.
    assert min(s for s in inferred if s >= first_moving) <= first_moving + 1, inferred
    walking = [s for s in range(first_moving + 1, first_moving + MOVING) if s in detections]
    assert walking and not any(detections[s] for s in walking), detections
    # Still again: once the track can have ended, frames are skipped again.
    tail = [s for s in range(total - 5, total) if s in detections]
    assert tail and sum(detections[s] for s in tail) >= len(tail) - 2, detections
    # Three separate counts: the gate's skips are not counted as detected (nor as dropped).
    skipped = sum(detections.values())
    assert counters.get("frames_gate_skipped.cam0", 0) == counters.get("frames_gate_skipped", 0) == skipped
    assert counters.get("frames_detected.cam0", 0) == counters.get("frames_detected", 0) == len(inferred)
    assert "frames_skipped.cam0" not in counters
    # Counted once: one person, one 'new' event.
    assert [e["label"] for e in new_events] == ["person"], new_events
