"""Each part of the detector service alone, in process, without Zenoh or a model: its
collaborators are the stand-ins of tests/detector/fakes.py."""

from __future__ import annotations

import numpy as np
import pytest

from services.detector.gating import MotionGate
from services.detector.lossless_credits import Credits, LosslessIntake
from services.detector.motion_gate import GateBook, GateConfig
from services.detector.publish import DetectionPublisher, PostOptions
from services.detector.replicas import LiveIntake, ReplicaSplit
from services.detector.workers import WorkerPool
from shared import messages as m
from shared.handlers import BoundedMap, LatestPerKey, ReplicaSet
from tests.detector.fakes import (
    Bytes,
    FakeModel,
    FakeSample,
    FakeService,
    Publishers,
    frame,
    frame_sample,
    token_sample,
)

OPTIONS = PostOptions(score=0.3, iou=0.45, agnostic=True)


class RecordingLocalizer:
    def __init__(self):
        self.filled: list[int] = []

    def fill(self, msg: m.Detections) -> None:
        self.filled.append(msg.seq)


def _publisher(svc, model=None, **kw):
    pubs = Publishers()
    return DetectionPublisher(svc, model or FakeModel(), OPTIONS, kw.pop("localizer", None), pubs, **kw), pubs


def _split(svc, *others: str) -> ReplicaSplit:
    members = ReplicaSet(svc.instance)
    for other in others:
        members.on_token(other, True, 0.0)
    split = ReplicaSplit(svc, members, lambda instance, answer: answer())
    for other in others:  # their tokens came and their Status answered: they share the stream
        split.on_token(token_sample("detector", other))
    return split


# -- the publisher ----------------------------------------------------------------------------
def test_post_options_follow_the_family_unless_set():
    defaults = {"score": 0.25, "iou": 0.7, "agnostic": False}
    assert PostOptions.of(defaults) == PostOptions(0.25, 0.7, False)
    assert PostOptions.of(defaults, score=0.5, per_class_nms=False, classes={0}) == PostOptions(
        0.5, 0.7, True, classes=frozenset({0})
    )


def test_publisher_publishes_detections_with_3d_and_counts_them():
    svc, localizer, inferred = FakeService(), RecordingLocalizer(), []
    pub, pubs = _publisher(svc, localizer=localizer, on_inferred=lambda *a: inferred.append(a))
    f = frame(3)
    pub.detected(f, np.zeros(1), FakeModel().preprocessor()(np.zeros((120, 160, 3)))[1], 1.0, 2.0)
    (msg,) = pubs.messages()
    assert (msg.seq, msg.width, msg.model, msg.instance, msg.inference_ms) == (3, 160, "fake", "det", 2.0)
    assert [d.box for d in msg.detections] == [[10.0, 20.0, 50.0, 110.0]] and msg.detections[0].label == "person"
    assert localizer.filled == [3] and inferred == [("cam0", f.stamp_ns, pytest.approx(0.9))]
    assert svc.counters["frames_detected"] == 1 and "frames_gate_skipped" not in svc.counters


def test_publisher_counts_gate_skips_apart_from_detections():
    svc = FakeService()
    pub, pubs = _publisher(svc)
    skipped = m.Detections(
        camera_id="cam1", seq=4, stamp_ns=1, width=1, height=1, model="fake", instance="det",
        preprocess_ms=0.0, inference_ms=0.0, postprocess_ms=0.0, publish_ns=0, skipped=True, detections=[],
    )  # fmt: skip
    pub.skipped(skipped)
    pub.empty(frame(5))
    assert [(x.seq, x.skipped) for x in pubs.messages()] == [(4, True), (5, False)]
    c = svc.counters
    assert (c["frames_gate_skipped"], c["frames_gate_skipped.cam1"], c["frames_detected"]) == (1, 1, 1)


def test_publisher_keeps_a_bounded_number_of_publishers():
    svc = FakeService()
    pubs = Publishers()
    pub = DetectionPublisher(svc, FakeModel(), OPTIONS, None, pubs, max_cameras=2)
    for cam in ("a", "b", "c", "a"):
        pub.empty(frame(camera_id=cam))
    assert svc.counters["evicted.publishers"] == 2 and len(pubs.opened) == 4
    assert [p.undeclared for p in pubs.opened] == [True, True, False, False]


def test_a_failing_put_is_counted_not_raised():
    svc = FakeService()

    class Broken:
        def put(self, payload):
            raise RuntimeError("session closed")

    DetectionPublisher(svc, FakeModel(), OPTIONS, None, lambda cam: Broken()).empty(frame())
    assert svc.counters["publish_errors"] == 1


# -- the replica split and the live intake ----------------------------------------------------
def test_split_alone_owns_everything_and_counts_gaps_as_dropped():
    svc = FakeService()
    split = _split(svc)
    assert all(split.admit("cam0", "s1", seq) for seq in (0, 1, 4, 5))
    assert svc.counters["frames_dropped"] == 2  # 2 and 3
    assert split.admit("cam0", "s2", 0) and svc.counters["frames_dropped"] == 2  # a new run


def test_split_with_a_second_replica_takes_every_other_frame():
    svc = FakeService("det-a")
    split = _split(svc, "det-b")
    assert [split.admit("cam0", "s1", seq) for seq in range(6)] == [True, False] * 3
    assert svc.counters["frames_for_other_replicas"] == 3 and svc.counters["frames_dropped"] == 0
    split.admit("cam0", "s1", 8)  # ours were 0, 2, 4, then 8: 6 was dropped
    assert svc.counters["frames_dropped"] == 1
    split.update_gauges()
    assert svc.gauges["replicas"] == 2


def test_split_forgets_the_oldest_camera_beyond_its_bound():
    svc = FakeService()
    split = ReplicaSplit(svc, ReplicaSet(svc.instance), lambda i, a: a(), max_cameras=3)
    for i in range(5):
        split.admit(f"cam{i}", "s", 0)
    assert svc.counters["evicted.drop_counts"] == 2


def test_live_intake_drops_other_replicas_frames_in_the_callback():
    svc = FakeService("det-a")
    latest = LatestPerKey()
    intake = LiveIntake(svc, latest, _split(svc, "det-b"), lambda cam: True)
    intake.offer(frame_sample(frame(1)))  # det-b's
    assert latest.pending() == 0 and svc.counters["frames_for_other_replicas"] == 1
    intake.offer(frame_sample(frame(2)))
    assert intake.take(0.01).seq == 2


def test_live_intake_decodes_frames_without_an_attachment_and_serves_only_its_cameras():
    svc = FakeService()
    intake = LiveIntake(svc, LatestPerKey(), _split(svc), lambda cam: cam == "cam0")
    intake.offer(frame_sample(frame(7), attachment=False))
    assert intake.take(0.01).seq == 7
    intake.offer(frame_sample(frame(8, camera_id="cam9")))
    assert intake.take(0.01) is None
    intake.offer(FakeSample("vm/cam0/frame", Bytes(b"junk"), Bytes(m.encode_header(m.FrameHeader(9, 1)))))
    assert intake.take(0.01) is None and svc.counters["decode_errors"] == 1
    assert intake.take(0.01) is None  # nothing waiting


def test_live_intake_asks_the_gate_before_decoding():
    svc = FakeService()

    class SkipOdd:
        asked: list = []

        def skips(self, camera_id, header):
            self.asked.append(header.seq)
            return header.seq % 2 == 1

    gate = SkipOdd()
    intake = LiveIntake(svc, LatestPerKey(), _split(svc), lambda cam: True, gate)
    got = []
    for seq in range(4):
        intake.offer(frame_sample(frame(seq)))
        got.append(intake.take(0.01))
    assert [f.seq if f else None for f in got] == [0, None, 2, None] and gate.asked == [0, 1, 2, 3]
    assert svc.counters["frames_dropped"] == 0  # a skipped frame is not a dropped one


# -- the motion gate --------------------------------------------------------------------------
def test_gate_publishes_a_skip_and_counts_why_it_infers():
    svc, skipped = FakeService(), []
    book = GateBook(GateConfig(keepalive_fps=0.0, wait_s=0.0))
    gate = MotionGate(svc, book, skipped.append, "fake")
    still = m.Motion(
        camera_id="cam0", seq=1, stamp_ns=2, stream="s1", width=64, height=48, boxes=[], moving_fraction=0.0
    )
    moving = m.Motion(
        camera_id="cam0", seq=2, stamp_ns=3, stream="s1", width=64, height=48, boxes=[[1, 1, 5, 5]], moving_fraction=0.1
    )
    for msg in (still, moving):
        gate.on_motion(FakeSample("vm/cam0/motion", Bytes(m.encode(msg))))
    assert gate.skips("cam0", m.FrameHeader(1, 2, "", "s1"))
    assert not gate.skips("cam0", m.FrameHeader(2, 3, "", "s1"))
    assert [(d.seq, d.skipped, d.width, d.height, d.model) for d in skipped] == [(1, True, 64, 48, "fake")]
    assert svc.counters["gate_motion"] == 1


def test_gate_book_keeps_a_bounded_number_of_cameras():
    book = GateBook(max_cameras=2)
    for cam in ("a", "b", "c"):
        book.on_inferred(cam, 1, 0.99)
    assert book.evicted == 1 and list(book.cameras) == ["b", "c"]


# -- the credits and the lossless intake ------------------------------------------------------
def test_credits_follow_a_camera_and_its_frames():
    svc, pubs = FakeService(), Publishers("credit")
    credits = Credits(svc, window=2, workers=2, open_publisher=pubs, serves=lambda cam: cam != "other")
    credits.on_camera(token_sample("camera", "cam0"))
    credits.on_camera(token_sample("camera", "other"))
    (first,) = pubs.messages(m.Credit)
    assert (first.camera_id, first.consumer, first.free) == ("cam0", "det", 3)  # window: workers + 1
    f = frame(0)
    credits.on_frame(f)
    assert credits.holding() == 1
    credits.done(f)
    last = pubs.messages(m.Credit)[-1]
    assert credits.holding() == 0 and last.done == [0]
    credits.on_camera(token_sample("camera", "cam0", alive=False))
    credits.refresh()
    assert len(pubs.messages(m.Credit)) == 2  # nothing more once the camera went


def test_credits_for_invented_cameras_are_bounded():
    svc = FakeService()
    credits = Credits(svc, 2, 1, Publishers("credit"), lambda cam: True, max_cameras=4)
    for i in range(10):
        credits.on_frame(frame(camera_id=f"cam{i}"))
    assert svc.counters["evicted.credit_cameras"] == 6


def test_lossless_intake_counts_each_frame_with_its_credits():
    svc = FakeService()
    credits = Credits(svc, 2, 1, Publishers("credit"), lambda cam: True)
    intake = LosslessIntake(svc, credits)
    intake.offer(frame_sample(frame(4)))
    intake.offer(FakeSample("vm/cam0/frame/det", Bytes(b"junk")))
    assert intake.take(0.01).seq == 4 and intake.pending() == 1
    assert intake.take(0.01) is None and svc.counters["decode_errors"] == 1
    assert intake.take(0.01) is None


# -- the worker pool --------------------------------------------------------------------------
class ListIntake:
    def __init__(self, frames):
        self.frames = list(frames)

    def take(self, timeout):
        return self.frames.pop(0) if self.frames else None


def test_live_workers_detect_what_the_intake_gives():
    svc, model = FakeService(), FakeModel()
    publisher, pubs = _publisher(svc, model)
    pool = WorkerPool(svc, model, ListIntake([frame(1), frame(2)]), publisher, workers=2, lossless=False)
    pool.start()
    assert sorted(svc.steps) == ["detect-0", "detect-1"]
    for _ in range(3):
        svc.steps["detect-0"]()
    assert [d.seq for d in pubs.messages()] == [1, 2] and model.inferred == 2


def test_lossless_workers_prepare_ahead_and_report_every_frame_done():
    svc, model, done = FakeService(), FakeModel(), []
    publisher, pubs = _publisher(svc, model)
    bad = m.Frame(camera_id="cam0", seq=1, stamp_ns=1, width=2, height=2, encoding="jpeg", data=b"\xff\xd8junk")
    intake = ListIntake([frame(0), bad, frame(2)])
    pool = WorkerPool(svc, model, intake, publisher, workers=1, lossless=True, done=lambda f: done.append(f.seq))
    pool.start()
    for _ in range(3):
        svc.steps["prepare"]()
    for _ in range(3):
        svc.steps["detect-0"]()
    # The undecodable frame is said empty (the tracker waits for every seq) and done at once.
    assert [(d.seq, len(d.detections)) for d in pubs.messages()] == [(1, 0), (0, 1), (2, 1)]
    assert sorted(done) == [0, 1, 2] and svc.counters["decode_errors"] == 1


def test_a_frame_that_breaks_the_model_is_counted_and_done():
    svc, model, done = FakeService(), FakeModel(fail=True), []
    publisher, pubs = _publisher(svc, model)
    pool = WorkerPool(svc, model, ListIntake([frame(0)]), publisher, workers=1, lossless=False, done=done.append)
    pool.start()
    svc.steps["detect-0"]()
    assert svc.counters["handler_errors"] == 1 and pubs.messages() == [] and len(done) == 1


# -- the bounded map --------------------------------------------------------------------------
def test_bounded_map_evicts_the_least_recently_used():
    evicted = []
    bm: BoundedMap[str, int] = BoundedMap(2, on_evict=lambda k, v: evicted.append((k, v)))
    bm["a"], bm["b"] = 1, 2
    assert bm.get("a") == 1  # a is now the most recent
    bm["c"] = 3
    assert evicted == [("b", 2)] and bm.evicted == 1 and list(bm) == ["a", "c"]
    assert bm.setdefault_with("a", lambda: 9) == 1 and bm.setdefault_with("d", lambda: 4) == 4
    with pytest.raises(ValueError):
        BoundedMap(0)
