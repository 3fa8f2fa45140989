"""The gating decision: what makes a frame inferred, and the book's waiting for Motion."""

from __future__ import annotations

import threading
import time

from services.detector.motion_gate import (
    CameraGate,
    GateBook,
    GateConfig,
    MotionInfo,
    decide,
    motion_for,
    skipped_detections,
)
from shared import messages as m
from tests import samples

S = 1_000_000_000
STILL = MotionInfo(0, False)
MOVING = MotionInfo(0, True, ((10.0, 10.0, 50.0, 50.0),))


def at(fps: float, i: int) -> int:
    return int(i * S / fps)


def test_still_scene_infers_at_the_keepalive_rate_only():
    cam, cfg = CameraGate(), GateConfig(keepalive_fps=1.0)
    reasons = [decide(cam, cfg, at(30, i), STILL) for i in range(90)]  # 3 s at 30 fps
    assert [i for i, r in enumerate(reasons) if r] == [0, 30, 60]
    assert set(reasons) == {None, "keepalive"}
    assert all(decide(CameraGate(), GateConfig(keepalive_fps=0), 0, STILL) is None for _ in range(3))


def test_motion_infers_at_once_and_unknown_motion_fails_open():
    cam, cfg = CameraGate(), GateConfig()
    decide(cam, cfg, 0, STILL)
    assert decide(cam, cfg, at(30, 1), STILL) is None
    assert decide(cam, cfg, at(30, 2), MOVING) == "motion"
    assert decide(cam, cfg, at(30, 3), None) == "unknown"


def test_a_track_or_a_confident_detection_holds_inference_on():
    cfg = GateConfig(hold_s=1.5)
    cam = CameraGate(last_inferred_ns=0, last_track_ns=at(30, 10))
    assert decide(cam, cfg, at(30, 11), STILL) == "track"
    assert decide(cam, cfg, at(30, 10) + int(1.5 * S), STILL) == "track"
    assert decide(cam, cfg, at(30, 10) + int(1.6 * S), STILL) is None  # past the hold, same period
    cam = CameraGate(last_inferred_ns=0, last_confident_ns=at(30, 3))
    assert decide(cam, cfg, at(30, 4), STILL) == "detection"


def test_replicas_each_infer_a_consecutive_keepalive_frame():
    """Two replicas split seqs odd/even; each sees the period change on its next frame."""
    cfg = GateConfig(keepalive_fps=1.0)
    even, odd = CameraGate(), CameraGate()
    inferred = [i for i in range(60) if decide(even if i % 2 == 0 else odd, cfg, at(10, i), STILL)]
    assert inferred == [0, 1, 10, 11, 20, 21, 30, 31, 40, 41, 50, 51]


def test_motion_for_takes_the_frame_or_the_next_one():
    recent = [MotionInfo(5, False), MotionInfo(7, True), MotionInfo(9, False)]
    assert motion_for(recent, 5).seq == 5
    assert motion_for(recent, 6).seq == 7
    assert motion_for(recent, 10) is None


def header(seq: int, stamp_ns: int, stream: str = "s1") -> m.FrameHeader:
    return m.FrameHeader(seq, stamp_ns, "", stream)


def motion(seq: int, boxes=(), stream: str = "s1") -> m.Motion:
    return m.Motion(
        camera_id="cam0",
        seq=seq,
        stamp_ns=seq,
        stream=stream,
        width=64,
        height=48,
        boxes=[list(b) for b in boxes],
        moving_fraction=0.1 if boxes else 0.0,
    )


def test_book_waits_for_the_frames_motion():
    book = GateBook(GateConfig(wait_s=2.0))
    book.on_motion(motion(0), time.monotonic())
    assert book.decide("cam0", header(0, 0), time.monotonic())[0] == "keepalive"
    later = threading.Timer(0.05, lambda: book.on_motion(motion(1, [(1, 1, 9, 9)]), time.monotonic()))
    later.start()
    t0 = time.monotonic()
    reason, info = book.decide("cam0", header(1, 1000), t0)
    assert reason == "motion" and info.seq == 1 and info.size == (64, 48) and time.monotonic() - t0 < 1.5


def test_book_does_not_wait_for_a_silent_motion_stage():
    book = GateBook(GateConfig(wait_s=5.0, stale_s=2.0))
    t0 = time.monotonic()
    assert book.decide("cam0", header(0, 0), t0)[0] == "unknown"  # never heard of one: no wait
    assert time.monotonic() - t0 < 1.0
    book.on_motion(motion(0), t0 - 10)  # heard of one, 10 s ago
    assert book.decide("cam0", header(1, 1), t0)[0] == "unknown" and time.monotonic() - t0 < 1.0


def test_book_tracks_and_detections_outlive_a_new_camera_run():
    book = GateBook(GateConfig(hold_s=0.5))
    now = time.monotonic()
    book.on_motion(motion(0), now)
    book.decide("cam0", header(0, 0), now)
    book.on_motion(motion(1), now)
    book.on_tracks(samples.tracks([samples.track(1, [1, 1, 5, 5])], stream="s1", tracking_ms=0.1))
    assert book.decide("cam0", header(1, S // 10), now)[0] == "track"
    # A looping file starts a new run: seqs restart, so its Motions are new, but the tracker
    # keeps its tracks (wall-clock stamps) and the keep-alive period goes on.
    book.on_motion(motion(0, stream="s2"), now)
    assert book.decide("cam0", header(0, 4 * S // 10, "s2"), now)[0] == "track"
    book.on_motion(motion(1, stream="s2"), now)
    assert book.decide("cam0", header(1, 6 * S // 10, "s2"), now)[0] is None  # past the hold
    book.on_inferred("cam0", 6 * S // 10, 0.9)
    book.on_motion(motion(2, stream="s2"), now)
    assert book.decide("cam0", header(2, 7 * S // 10, "s2"), now)[0] == "detection"
    assert motion_for(book.cameras["cam0"].motion, 0).seq == 0  # only s2's Motions are kept
    assert len(book.cameras["cam0"].motion) == 3


def test_skipped_message():
    msg = skipped_detections("cam0", header(3, 42), (64, 48), "yolox_nano", "detector-0", 99)
    back = m.decode(m.encode(msg), m.Detections, m.Detections.wire_encoding())
    assert back.skipped and back.detections == [] and (back.seq, back.stamp_ns, back.stream) == (3, 42, "s1")
    assert (back.width, back.height) == (64, 48)
    # Counted by the publisher as frames_gate_skipped (total and per camera): see
    # tests/detector/test_det_parts.py and tests/detector/test_det_counts.py.
