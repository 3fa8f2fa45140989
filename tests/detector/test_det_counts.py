"""The detector's three frame counts stay separate (#27): frames detected, frames the motion
gate skipped, frames the live flow dropped, each a total and per camera, and together every
frame of the camera's, once. The parts of the live path with their collaborators faked."""

from __future__ import annotations

import time

from services.detector.motion_gate import skipped_detections
from services.detector.publish import DetectionPublisher, PostOptions
from services.detector.replicas import LiveIntake, ReplicaSplit
from shared.handlers import CameraCounts, LatestPerKey, ReplicaSet
from tests.detector.fakes import FakeModel, FakeService, Publishers, frame, frame_sample


class SkipSome:
    """A gate that skips the seqs it is given, publishing each skip as the real one does."""

    def __init__(self, publisher: DetectionPublisher, seqs: set[int]):
        self.publisher, self.seqs = publisher, seqs

    def skips(self, camera_id, header) -> bool:
        if header.seq not in self.seqs:
            return False
        self.publisher.skipped(skipped_detections(camera_id, header, (160, 120), "fake", "det", time.time_ns()))
        return True


def test_detected_gate_skipped_and_dropped_are_three_counts_that_add_up():
    svc = FakeService()
    counts = CameraCounts(svc.counters)
    pubs = Publishers()
    publisher = DetectionPublisher(svc, FakeModel(), PostOptions(0.3, 0.45, True), None, pubs, counts=counts)
    split = ReplicaSplit(svc, ReplicaSet(svc.instance), lambda i, a: a(), counts=counts)
    intake = LiveIntake(svc, LatestPerKey(), split, lambda cam: True, SkipSome(publisher, {2, 3, 11}))
    for cam in ("camA", "camB"):
        for seq in range(12):
            intake.offer(frame_sample(frame(seq, camera_id=cam)))
            if seq in (5, 6) and cam == "camA":
                continue  # a worker busy: 6 replaces 5 in the camera's slot, then 7 replaces 6
            while (f := intake.take(0.0)) is not None:
                publisher.empty(f)  # stands for a detection: counted the same
    c = svc.counters
    # camA: 0 1 4 7 8 9 10 detected, 2 3 11 skipped, 5 6 dropped (the newest won).
    assert (c["frames_detected.camA"], c["frames_gate_skipped.camA"], c["frames_dropped.camA"]) == (7, 3, 2)
    assert (c["frames_detected.camB"], c["frames_gate_skipped.camB"], c.get("frames_dropped.camB", 0)) == (9, 3, 0)
    assert (c["frames_detected"], c["frames_gate_skipped"], c["frames_dropped"]) == (16, 6, 2)
    assert c["frames_detected"] + c["frames_gate_skipped"] + c["frames_dropped"] == 2 * 12
    published = [(d.camera_id, d.seq, d.skipped) for d in pubs.messages()]
    assert sum(s for *_, s in published) == 6 and len(published) == 22  # the dropped one is not published


def test_per_camera_counts_of_invented_cameras_are_bounded():
    counters: dict = __import__("collections").defaultdict(int)
    counts = CameraCounts(counters, max_cameras=3)
    for i in range(10):
        counts.add("frames_detected", f"cam{i}")
    assert counters["frames_detected"] == 10 and counters["evicted.camera_counts"] == 7
    assert sorted(k for k in counters if k.startswith("frames_detected.")) == [
        "frames_detected.cam7",
        "frames_detected.cam8",
        "frames_detected.cam9",
    ]
