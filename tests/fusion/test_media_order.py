"""Lossless fusion is deterministic (#27): the cameras' frames are put in media-time order
(services/tracker/reorder.py MediaTimeOrder) before fusion, so the fused events do not depend
on the order the cameras' streams reach the tracker. MediaTimeOrder alone, then with the real
tracker cores on the handover scene."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from services.tracker.byte_tracker import ByteTracker, TrackerConfig
from services.tracker.events import EventBuilder
from services.tracker.reorder import FusionOrder, MediaTimeOrder
from services.tracker.spatial import Spatial
from shared import messages as m
from shared.geometry import localize
from tests import samples
from tests.fusion import handover_scene as hs

MS = 1_000_000


def test_released_in_media_time_once_every_camera_has_spoken():
    order = MediaTimeOrder(max_wait_s=5.0)
    order.expect("camB")
    assert order.push("camA", 100, "a100", now=0.0) == []  # camB may still send something older
    assert order.push("camA", 200, "a200", now=0.1) == []
    assert order.held("camA") == ["a100", "a200"]
    assert order.push("camB", 150, "b150", now=0.2) == ["a100", "b150"]
    assert order.push("camB", 250, "b250", now=0.3) == ["a200"]
    assert order.end("camA", now=0.4) == ["b250"]  # camA sends no more: camB waits for none
    assert order.pending() == 0


def test_equal_stamps_go_in_camera_order_and_the_wait_is_bounded():
    order = MediaTimeOrder(max_wait_s=1.0)
    order.expect("camA")
    order.expect("camB")
    assert order.push("camB", 100, "b", now=0.0) == []
    assert order.push("camA", 100, "a", now=0.1) == ["a"]  # (stamp, camera): camA first
    assert order.push("camA", 300, "a2", now=0.2) == ["b"]
    assert order.pop_ready(now=0.5) == []  # camB is silent: wait ...
    assert order.pop_ready(now=1.3) == ["a2"]  # ... but no longer than max_wait_s
    assert order.stats.waited_out == 1
    assert order.push("camB", 200, "late", now=1.4) == ["late"]  # older than released: applied, counted
    assert order.stats.late == 1


def test_a_full_buffer_releases_and_flush_keeps_the_order():
    order = MediaTimeOrder(max_wait_s=100.0, max_count=2)
    order.expect("camB")
    assert order.push("camA", 1, 1, 0.0) == [] and order.push("camA", 2, 2, 0.0) == []
    assert order.push("camA", 3, 3, 0.0) == [1]
    assert order.push("camC", 0, 0, 0.0) == [0] and order.stats.late == 1  # older than released
    assert order.push("camC", 5, 5, 0.0) == [2]  # three held: one more than max_count
    assert order.flush() == [3, 5] and order.pending() == 0
    assert order.forget("camC") == []


def test_a_camera_started_later_is_waited_for_at_the_start():
    order = MediaTimeOrder(max_wait_s=1.0, start_wait_s=3.0)
    assert order.push("camB", 100, "b100", now=0.0) == []
    assert order.pop_ready(now=2.0) == []  # camA is not known yet, but the run has just begun
    assert order.push("camA", 50, "a50", now=2.5) == [] and order.push("camA", 150, "a150", now=2.6) == []
    assert order.pop_ready(now=3.1) == ["a50", "b100"]  # camA came in time: fused in media order
    assert order.pop_ready(now=3.7) == ["a150"]  # then camB is silent past max_wait_s


def test_the_start_wait_ends_once_every_expected_camera_has_sent():
    order = MediaTimeOrder(max_wait_s=1.0, start_wait_s=30.0)
    order.expect("camA")
    order.expect("camB")
    assert order.push("camB", 100, "b100", now=0.0) == []
    assert order.push("camA", 50, "a50", now=0.5) == ["a50"]  # both heard from: no more start wait
    assert order.held("camB") == ["b100"]  # camA may still send something older than 100


def test_fusion_order_tells_what_is_applied():
    applied = []
    order = FusionOrder(lambda msg: applied.append(msg.seq), max_wait_s=5.0)
    order.expect("camB")
    frame = samples.detections([], "camA", 7, 1_000)
    assert order.take(frame, now=0.0) == 0 and order.holds("camA")
    assert order.applied_below("camA", released_below=8) == 7  # released by its Reorderer, not applied
    assert order.take(samples.detections([], "camB", 3, 2_000), now=0.1) == 1 and applied == [7]
    assert order.applied_below("camA", released_below=8) == 8 and not order.holds("camA")
    assert order.tick(now=10.0) == 1 and applied == [7, 3]  # camA silent: the wait ran out
    assert order.stats.waited_out == 1


@pytest.fixture(scope="module")
def observations(shared_data):
    """Each camera's Detections of the handover scene, with 3D from its depth: boxes are the
    truth's outlines (the model's own are checked end to end), in frame order."""
    out = {}
    for cam in hs.CAMERAS:
        world = hs.scene(shared_data / "images", cam)
        frames = []
        for seq, t in enumerate(hs.frame_times(cam)):
            _, depth, truth = world.render(t, seq)
            boxes = np.array([tr.box for tr in truth], np.float64).reshape(-1, 4)
            loc = localize(boxes, depth, world.intrinsics, scale_m=0.001, transform=world.pose)
            dets = [
                samples.person(b.tolist(), 0.9, position_m=p.tolist(), size_m=s.tolist(), position_frame=loc.frame)
                if ok
                else samples.person(b.tolist(), 0.9)
                for b, p, s, ok in zip(boxes, loc.position_m, loc.size_m, loc.valid)
            ]
            stamp = round((hs.MEDIA_START_S + t) * 1e9)
            frames.append(samples.detections(dets, cam, seq, stamp, model="t", instance="t"))
        out[cam] = frames
    return out


def _fused_events(observations, arrivals, ordered: bool) -> list[tuple]:
    """The tracker's cores on the cameras' Detections as they arrive (``arrivals``: (camera,
    index) in arrival order), through a MediaTimeOrder or straight to tracking."""
    spatial = Spatial(tolerance_m=0.5)
    trackers = {cam: ByteTracker(TrackerConfig()) for cam in observations}
    builders = {cam: EventBuilder(update_interval_s=0) for cam in observations}
    published: list[m.TrackEvent] = []

    def apply(msg: m.Detections) -> None:
        cam = msg.camera_id
        boxes = np.array([d.box for d in msg.detections], np.float32).reshape(-1, 4)
        n = len(boxes)
        out = trackers[cam].update(boxes, np.full(n, 0.9, np.float32), np.zeros(n, np.int64), msg.stamp_ns)
        tracks = [
            samples.track(int(t.track_id), t.box, float(t.score), age_s=0.0, hits=int(t.hits), state=t.state)
            for t in out
        ]
        spatial.on_tracks(msg, tracks, out.removed)
        for ev in builders[cam].process(out, cam, msg.seq, msg.stamp_ns):
            event = samples.event(ev.kind, ev.track_id, cam, msg.seq, msg.stamp_ns, event_id=0, tracker="t")
            spatial.on_event(event)
            published.append(event)

    order = FusionOrder(apply, max_wait_s=1e9)  # as the tracker service composes it
    for cam in observations:
        order.expect(cam)
    for now, (cam, i) in enumerate(arrivals):
        msg = observations[cam][i]
        if not ordered:
            apply(msg)
            continue
        order.take(msg, float(now))
        if i == len(observations[cam]) - 1:
            order.end(cam, float(now))
    assert order.flush() == 0  # every frame was applied once its cameras had spoken
    for cam in observations:
        for ev in builders[cam].flush(trackers[cam].flush(), cam):
            event = samples.event(ev.kind, ev.track_id, cam, ev.seq, ev.stamp_ns, event_id=0, tracker="t")
            spatial.on_event(event)
            published.append(event)
    return [(e.kind, e.object_id, e.camera_id, e.track_id, e.seq, tuple(e.cameras)) for e in published]


def _lagging(observations, behind: str, frames: int) -> list[tuple[str, int]]:
    """Arrival order where camera ``behind`` reaches the tracker ``frames`` frames late."""
    other = next(c for c in observations if c != behind)
    n = len(observations[other])
    out = []
    for i in range(n + frames):
        if i < n:
            out.append((other, i))
        if 0 <= i - frames < len(observations[behind]):
            out.append((behind, i - frames))
    return out


def test_fused_events_do_not_depend_on_arrival_order(observations):
    layouts = [
        _lagging(observations, "camA", 15),
        _lagging(observations, "camB", 15),
        _lagging(observations, "camA", 0),
    ]
    runs = [_fused_events(observations, arrivals, ordered=True) for arrivals in layouts]
    assert runs[0] == runs[1] == runs[2]
    kinds = Counter(kind for kind, *_ in runs[0])
    assert (kinds["new"], kinds["end"]) == (hs.PEOPLE, hs.PEOPLE)
    assert len({oid for _, oid, *_ in runs[0]}) == hs.PEOPLE
    handed_over = {oid for _, oid, *_, cams in runs[0] if len(cams) == 2}
    assert len(handed_over) == hs.PEOPLE  # each walker was seen by both cameras, as one object
    new_end = {(kind, oid): cam for kind, oid, cam, *_ in runs[0] if kind != "update"}
    assert any(new_end[("new", oid)] != new_end[("end", oid)] for oid in handed_over)  # a real handover
