"""Behaviour of the tracker core on synthetic scenes with known ground truth."""

from __future__ import annotations

import numpy as np
import pytest

from services.tracker.byte_tracker import ByteTracker, TrackerConfig
from services.tracker.matching import assign, iou_matrix

from .sim import FPS, box, feed, ids_near, random_scene, stamp


def test_empty_and_shapes():
    t = ByteTracker()
    out = t.update(np.empty((0, 4)), np.empty(0), np.empty(0, int), 0)
    assert len(out) == 0 and out.box.shape == (0, 4) and out.confirmed == [] == out.removed
    with pytest.raises(ValueError):
        t.update(np.zeros((2, 4)), np.zeros(1), np.zeros(2, int), 1)
    # degenerate and non-finite boxes are ignored, not fatal
    out = t.update(np.array([[5, 5, 5, 9], [0, 0, np.nan, 1]]), np.array([0.9, 0.9]), None, 2)
    assert len(t) == 0


def test_assign_matches_thresholded_optimum():
    cost = np.array([[0.1, 0.5], [0.2, 0.9], [0.95, 0.95]])
    r, c = assign(cost, 0.8)
    assert sorted(zip(r.tolist(), c.tolist())) == [(0, 1), (1, 0)]  # 0.5+0.2 < 0.1+0.8(unmatched)
    assert len(assign(np.empty((0, 3)), 0.8)[0]) == 0


def test_iou_matrix():
    a = np.array([[0, 0, 10, 10.0]])
    b = np.array([[0, 0, 10, 10.0], [5, 0, 15, 10], [20, 20, 30, 30]])
    np.testing.assert_allclose(iou_matrix(a, b)[0], [1.0, 50 / 150, 0.0])
    np.testing.assert_allclose(iou_matrix(a, b, of_a=True)[0], [1.0, 0.5, 0.0])


def test_confirmed_after_min_hits_and_single_box_never():
    t = ByteTracker(TrackerConfig(min_hits=3))
    outs = feed(t, [(stamp(f), [(box(100 + 3 * f, 100), 0.9, 0)]) for f in range(4)])
    assert [len(o) for o in outs] == [0, 0, 1, 1]
    assert outs[2].confirmed == [1]
    # one spurious box, even at score 1.0, is never confirmed
    t = ByteTracker()
    outs = feed(t, [(stamp(0), [(box(500, 500), 1.0, 0)])] + [(stamp(f), []) for f in range(1, 40)])
    assert all(len(o) == 0 and not o.confirmed for o in outs) and t.flush().removed == []


def test_crossing_objects_keep_their_ids():
    rng = np.random.default_rng(1)
    frames, paths = [], []
    for f in range(90):  # two people walking through each other, 300 px/s
        a = (200 + 10 * f, 300 + 0.5 * f)
        b = (1100 - 10 * f, 310 - 0.5 * f)
        paths.append((a, b))
        frames.append(
            (
                stamp(f),
                [(box(*(np.add(a, rng.normal(0, 1, 2)))), 0.9, 0), (box(*(np.add(b, rng.normal(0, 1, 2)))), 0.85, 0)],
            )
        )
    outs = feed(ByteTracker(), frames)
    seen_a, seen_b = set(), set()
    for out, (a, b) in zip(outs, paths):
        if abs(a[0] - b[0]) > 40:  # away from the moment they overlap completely
            seen_a.update(ids_near(out, *a))
            seen_b.update(ids_near(out, *b))
    assert len(seen_a) == 1 and len(seen_b) == 1 and seen_a != seen_b


@pytest.mark.parametrize("gap_s, same", [(0.6, True), (1.5, False)])
def test_occlusion_shorter_than_buffer_keeps_id(gap_s, same):
    t, v = ByteTracker(TrackerConfig(lost_buffer_s=1.0)), 120.0
    gap = range(30, 30 + round(gap_s * FPS))
    frames = [
        (stamp(f), [] if f in gap else [(box(100 + v * f / FPS, 200), 0.9, 0)]) for f in range(30 + len(gap) + 20)
    ]
    outs = feed(t, frames)
    before = set(outs[29].track_id.tolist())
    after = set(outs[-1].track_id.tolist())
    assert len(before) == 1 and len(after) == 1
    assert (before == after) is same
    removed = [i for o in outs for i in o.removed]
    assert removed == ([] if same else list(before))


def _drop_frames(seed: int, n: int = 90, v: float = 300.0):
    """One object crossing at v px/s, seen at irregular times (live mode drops frames):
    a few consecutive frames, then one in every 1, 2, 4 or 6."""
    rng, frames, f = np.random.default_rng(seed), [], 0
    while f < n:
        frames.append((stamp(f), [(box(60 + v * f / FPS, 400 + 0.2 * f, 60, 120), 0.9, 0)]))
        f += 1 if f < 3 else int(rng.choice([1, 2, 4, 6]))
    return frames


@pytest.mark.parametrize("seed", range(5))
def test_dropped_frames_with_real_timestamps_keep_ids(seed):
    frames = _drop_frames(seed)
    outs = feed(ByteTracker(), frames)
    assert {i for o in outs for i in o.track_id.tolist()} == {1}
    assert all(len(o) == 1 for o in outs[1:])  # confirmed on the 2nd frame, never lost
    # Same detections, but a fixed-fps clock (one frame period per update, what a
    # frame-counting tracker assumes): motion across the long gaps is under-predicted
    # and the object is lost and re-born under new ids.
    fixed = [(stamp(k), dets) for k, (_, dets) in enumerate(frames)]
    outs = feed(ByteTracker(), fixed)
    assert len({i for o in outs for i in o.track_id.tolist()}) > 1


def test_velocity_is_pixels_per_second():
    outs = feed(
        ByteTracker(), [(stamp(f, 10), [(box(100 + 8 * f, 300 - 4 * f), 0.9, 0)]) for f in range(30)]
    )  # 8 px, -4 px per frame at 10 fps
    np.testing.assert_allclose(outs[-1].velocity[0], [80.0, -40.0], atol=2.0)
    assert outs[-1].age_s[0] == pytest.approx(2.9)


def test_lost_buffer_is_in_seconds_not_frames():
    for fps in (10.0, 60.0):
        t = ByteTracker(TrackerConfig(lost_buffer_s=1.0))
        seen = [(stamp(f, fps), [(box(300, 300), 0.9, 0)]) for f in range(5)]
        after = [(stamp(f, fps), []) for f in range(5, 5 + int(2 * fps))]
        outs = feed(t, seen + after)
        gone = next(k for k, o in enumerate(outs) if o.removed)
        assert (gone - 4) / fps == pytest.approx(1.0, abs=1.5 / fps)


def test_classes_never_mix():
    # a person (0) and a dog (16) on the same path, crossing exactly, same box size
    frames = []
    for f in range(60):
        frames.append((stamp(f), [(box(100 + 8 * f, 300), 0.9, 0), (box(580 - 8 * f, 300), 0.9, 16)]))
    outs = feed(ByteTracker(), frames)
    cls_of = {}
    for o in outs:
        for tid, c in zip(o.track_id.tolist(), o.class_id.tolist()):
            assert cls_of.setdefault(tid, c) == c
    assert sorted(cls_of.values()) == [0, 16]
    # a detection of another class on top of a track that has its own detection: new track
    t = ByteTracker()
    feed(t, [(stamp(f), [(box(300, 300), 0.9, 0)]) for f in range(5)])
    outs = feed(t, [(stamp(f), [(box(300, 300), 0.9, 0), (box(301, 300), 0.9, 2)]) for f in range(5, 10)])
    assert sorted(zip(outs[-1].track_id.tolist(), outs[-1].class_id.tolist())) == [(1, 0), (2, 2)]
    # with relabel disabled a lone other-class box never feeds the track
    t = ByteTracker(TrackerConfig(relabel_iou=1.01, coast_s=0))
    feed(t, [(stamp(f), [(box(300, 300), 0.9, 0)]) for f in range(5)])
    out = feed(t, [(stamp(5), [(box(300, 300), 0.9, 2)])])[0]
    assert len(out) == 0


def test_label_flicker_settled_by_majority_vote():
    labels = [2, 2, 2, 7, 2, 2, 7, 2, 7, 2, 2, 2, 7, 2, 2, 2]  # car, sometimes "truck"
    outs = feed(ByteTracker(), [(stamp(f), [(box(100 + 4 * f, 300), 0.9, c)]) for f, c in enumerate(labels)])
    assert {i for o in outs for i in o.track_id.tolist()} == {1}
    assert {c for o in outs for c in o.class_id.tolist()} == {2}
    # the majority can change: 3 x car then truck from then on -> one track, becomes truck
    labels = [2] * 3 + [7] * 8
    outs = feed(ByteTracker(), [(stamp(f), [(box(100 + 4 * f, 300), 0.9, c)]) for f, c in enumerate(labels)])
    assert {i for o in outs for i in o.track_id.tolist()} == {1}
    assert outs[4].class_id.tolist() == [2] and outs[-1].class_id.tolist() == [7]


def test_ids_unique_and_never_reused():
    rng = np.random.default_rng(3)
    t = ByteTracker()
    confirmed, removed, live = [], set(), set()
    for out in feed(t, random_scene(rng, 400, 40, classes=(0, 1))):
        confirmed += out.confirmed
        for tid in out.track_id.tolist():
            assert tid not in removed
        removed.update(out.removed)
        live.update(out.track_id.tolist())
    assert len(confirmed) == len(set(confirmed)) > 10
    assert live <= set(confirmed)
    final = t.flush().removed
    assert sorted(removed | set(final)) == sorted(confirmed) and not removed & set(final)
    assert len(t) == 0 and t.active_ids() == []


def test_repeated_or_backward_stamp_does_not_move_tracks():
    t = ByteTracker()
    feed(t, [(stamp(f), [(box(100 + 10 * f, 100), 0.9, 0)]) for f in range(10)])
    a = t.update(np.empty((0, 4)), np.empty(0), None, stamp(9)).box  # same stamp, no dets
    b = t.update(np.empty((0, 4)), np.empty(0), None, stamp(5)).box  # earlier stamp
    np.testing.assert_allclose(a, b)


def test_coasting_only_under_occlusion():
    t = ByteTracker(TrackerConfig(coast_s=0.2, coast_ioa=0.5))
    both = [(box(300, 300), 0.9, 0), (box(315, 300), 0.9, 0), (box(900, 300), 0.9, 0)]
    feed(t, [(stamp(f), both) for f in range(5)])
    # the occluded one (behind 300) and the isolated one (900) are both missed
    out = feed(t, [(stamp(5), [both[0]])])[0]
    assert sorted(out.state.tolist()) == ["lost", "tracked"]
    assert 290 < out.box[out.state == "lost"][0, :2].mean() + 20 < 340
    assert len(t.active_ids()) == 3
    out = feed(t, [(stamp(f), [both[0]]) for f in range(6, 13)])[-1]
    assert out.state.tolist() == ["tracked"]  # past coast_s only the tracked one is reported
