"""One count across cameras: services/tracker/fusion.py alone, then with the real tracker cores
on a scene rendered by two cameras with different extrinsics."""

from __future__ import annotations

import numpy as np
import pytest

from services.tracker.byte_tracker import ByteTracker, TrackerConfig
from services.tracker.events import EventBuilder
from services.tracker.fusion import CameraFusion
from services.tracker.motion3d import Motion3D, match_boxes
from services.tracker.spatial import Spatial
from shared import messages as m
from shared.geometry import localize
from tests import samples
from tests.depth.scene import CAMERAS, scene
from tests.samples import detections, person

MS = 1_000_000
PEOPLE = np.array([[4.0, 0.9, 0.85], [3.2, -0.4, 0.85], [5.0, -1.7, 0.85]])


def test_two_cameras_one_object_per_person_and_events_once():
    f = CameraFusion(tolerance_m=0.4)
    rng = np.random.default_rng(0)
    for step in range(5):
        t = step * 100 * MS
        for cam, ids in (("camA", [1, 2, 3]), ("camB", [7, 8, 9])):
            seen = PEOPLE + rng.normal(0, 0.05, PEOPLE.shape)
            objects = f.observe(cam, t + (3 * MS if cam == "camB" else 0), ids, [0, 0, 0], seen)
            assert objects == [0, 1, 2]
    assert f.unique_counts() == {("camA", 0): 3}
    assert f.event("camA", 1, "new").kind == "new"
    again = f.event("camB", 7, "new")
    assert (again.kind, again.object_id, again.cameras) == ("update", 0, ("camA", "camB"))
    assert f.event("camA", 1, "end").kind == "update"  # camB still sees it
    assert f.event("camB", 7, "end").kind == "end"
    assert f.unique_counts() == {("camA", 0): 3}


def test_label_distance_and_time_keep_objects_apart():
    f = CameraFusion(tolerance_m=0.4, max_dt_s=0.5)
    f.observe("camA", 0, [1, 2], [0, 2], PEOPLE[:2])
    assert f.observe("camB", 0, [5], [2], PEOPLE[:1]) != f.observe("camA", 0, [1], [0], PEOPLE[:1])
    assert f.observe("camB", 0, [6], [0], PEOPLE[:1] + [1.0, 0, 0])[0] not in (0, 1)  # 1 m away
    assert f.observe("camC", 900 * MS, [1], [0], PEOPLE[:1])[0] not in (0, 1)  # 0.9 s later
    assert len(f) == 5


def test_without_positions_each_camera_counts_its_own():
    f = CameraFusion()
    f.observe("camA", 0, [1, 2, 3], [0, 0, 0])
    f.observe("camB", 0, [1, 2, 3], [0, 0, 0])
    for cam in ("camA", "camB"):
        for tid in (1, 2, 3):
            assert f.event(cam, tid, "new").kind == "new"
    assert not f.active and f.unique_counts() == {("camA", 0): 3, ("camB", 0): 3}


def test_objects_counted_apart_merge_once_they_agree():
    f = CameraFusion(tolerance_m=0.4)
    f.observe("camA", 0, [1], [0], PEOPLE[:1])
    f.observe("camB", 0, [4], [0], None)  # no depth yet: an object of its own
    f.event("camA", 1, "new")
    f.event("camB", 4, "new")
    assert sum(f.unique_counts().values()) == 2
    f.observe("camA", 100 * MS, [1], [0], PEOPLE[:1])
    assert f.observe("camB", 100 * MS, [4], [0], PEOPLE[:1] + 0.1) == [0]
    assert f.unique_counts() == {("camA", 0): 1} and f.merges == 1
    f.reset()
    assert f.unique_counts() == {}
    f.observe("camA", 200 * MS, [1], [0], PEOPLE[:1])
    assert f.unique_counts() == {("camA", 0): 1}  # still in view: counted again


def test_velocity_in_metres_per_second():
    motion = Motion3D(tau_s=0.2)
    box = np.array([[100, 100, 150, 250]])
    for i in range(20):
        pos, vel = motion.update(i * 100 * MS, [3], np.array([[1.0 + 0.1 * i, 0.5 * 0.1 * i, 2.0]]))
    assert pos[0] == pytest.approx([2.9, 0.95, 2.0]) and vel[0] == pytest.approx([1.0, 0.5, 0.0], abs=1e-6)
    pos, vel = motion.update(2100 * MS, [3], np.full((1, 3), np.nan))  # missed: predicted
    assert pos[0] == pytest.approx([3.1, 1.05, 2.0], abs=1e-6)
    assert match_boxes(box, np.array([[0, 0, 10, 10], [101, 99, 151, 251]])).tolist() == [1]


def _detections(camera: str, seq: int, stamp: int, boxes, loc) -> m.Detections:
    dets = [
        person(
            b,
            0.9,
            position_m=p.tolist() if ok else None,
            size_m=s.tolist() if ok else None,
            position_frame=loc.frame if ok else "",
            depth_confidence=float(c),
        )
        for b, p, s, c, ok in zip(boxes, loc.position_m, loc.size_m, loc.confidence, loc.valid)
    ]
    return detections(dets, camera, seq, stamp, model="t", instance="t")


@pytest.mark.parametrize("with_depth", [True, False])
def test_rendered_scene_two_cameras_count_one_per_person(shared_data, with_depth):
    """Both cameras run the real tracker cores; with depth, every person is one object seen by
    both cameras; without, each camera counts its own, as before."""
    spatial = Spatial(tolerance_m=0.5)
    worlds = {cam: scene(shared_data / "images", cam) for cam in CAMERAS}
    trackers = {cam: ByteTracker(TrackerConfig()) for cam in CAMERAS}
    builders = {cam: EventBuilder(update_interval_s=0) for cam in CAMERAS}
    published = []
    for seq in range(8):
        for cam, world in worlds.items():
            stamp = 1_000_000_000 + seq * 100 * MS + (7 * MS if cam == "camB" else 0)
            _, depth, truth = world.render(seq * 0.1, seq)
            boxes = np.array([t.box for t in truth])
            if not with_depth:
                depth = np.zeros_like(depth)
            loc = localize(boxes, depth, world.intrinsics, scale_m=0.001, transform=world.pose)
            msg = _detections(cam, seq, stamp, boxes, loc)
            out = trackers[cam].update(
                boxes.astype(np.float32), np.full(len(boxes), 0.9, np.float32), np.zeros(len(boxes), np.int64), stamp
            )
            tracks = [
                samples.track(int(t.track_id), t.box, float(t.score), age_s=0.0, hits=int(t.hits), state=t.state)
                for t in out
            ]
            spatial.on_tracks(msg, tracks, out.removed)
            if with_depth and seq > 2:
                for t in tracks:
                    near = np.linalg.norm(PEOPLE - t.position_m, axis=1).min()
                    assert near < 0.05 and t.position_frame == "base_link" and t.object_id >= 0
            for ev in builders[cam].process(out, cam, seq, stamp):
                event = samples.event(ev.kind, ev.track_id, cam, seq, stamp, event_id=0, tracker="t")
                spatial.on_event(event)
                published.append(event)
    new = [e for e in published if e.kind == "new"]
    if with_depth:
        totals = [spatial.unique_counts(cam) for cam in CAMERAS]
        assert sum(c.get(0, 0) for c in totals) == 3
        assert len(new) == 3 and len({e.object_id for e in published}) == 3
        assert all(e.cameras == ["camA", "camB"] for e in published if e.camera_id == "camB")
    else:
        assert all(spatial.unique_counts(cam) is None for cam in CAMERAS)
        assert len(new) == 6 and all(e.object_id == -1 and e.cameras == [] for e in published)


def test_a_camera_whose_stream_lags_seconds_behind_still_joins():
    """Lossless streams reach the tracker apart: camB's frames of time t arrive after camA's of
    t + 4 s. Positions are compared at camB's stamps, from camA's history."""
    f = CameraFusion(tolerance_m=0.4)
    walk = np.array([0.5, 0.0, 0.0])  # m/s
    for step in range(50):
        t = step * 100 * MS
        f.observe("camA", t, [1], [0], PEOPLE[:1] + walk * t / 1e9, np.array([walk]))
    for step in range(5):
        t = step * 100 * MS
        assert f.observe("camB", t, [9], [0], PEOPLE[:1] + walk * t / 1e9) == [0]
    assert f.event("camA", 1, "new").kind == "new" and f.event("camB", 9, "new").kind == "update"
