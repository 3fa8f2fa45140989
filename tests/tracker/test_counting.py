"""Counting by persistence, and ByteTrack's duplicate-track removal, on synthetic detections."""

from __future__ import annotations

import numpy as np
import pytest

from services.tracker.byte_tracker import ByteTracker, TrackerConfig
from services.tracker.events import EventBuilder

from .sim import box, feed, stamp


def count(frames, config=None):
    """Unique objects counted by the event builder, and every confirmed id."""
    tracker, builder, confirmed = ByteTracker(config or TrackerConfig()), EventBuilder(), []
    for seq, out in enumerate(feed(tracker, frames)):
        confirmed += out.confirmed
        builder.process(out, seq=seq)
    builder.flush(tracker.flush())
    return sum(builder.unique_counts().values()), confirmed


def faint_person(seed: int, fps: float, n: int = 50, score=(0.45, 0.50), seen=0.9, speed=60.0):
    """One person walking at ``speed`` px/s, detected at 0.45-0.50 in ``seen`` of ``n`` frames."""
    rng = np.random.default_rng(seed)
    missed = set(rng.choice(n, round(n * (1 - seen)), replace=False).tolist())
    return [
        (
            stamp(f, fps),
            []
            if f in missed
            else [
                (
                    box(300 + speed * f / fps + rng.normal(0, 1), 400 + rng.normal(0, 1), 50, 120),
                    float(rng.uniform(*score)),
                    0,
                )
            ],
        )
        for f in range(n)
    ]


@pytest.mark.parametrize("fps", [10.0, 25.0, 30.0])
@pytest.mark.parametrize("seed", range(4))
def test_person_below_high_threshold_seen_steadily_is_counted_once(seed, fps):
    """The persistence rule (off by default since #28: it did not help on held-out
    conditions, docs/tracker.md) counts a faint steady person when turned on."""
    frames = faint_person(seed, fps)
    assert max(d[1] for _, dets in frames for d in dets) < TrackerConfig().new_track
    total, confirmed = count(frames, TrackerConfig(persistence=True))
    assert total == 1 and len(confirmed) == 1
    # ByteTrack's rule alone (a track starts only at new_track) never counts it
    assert count(frames, TrackerConfig(persist_score=0.7, clear_hits=0))[0] == 0


@pytest.mark.parametrize("seed", range(4))
def test_scattered_single_frame_false_positives_are_not_counted(seed):
    rng = np.random.default_rng(seed)
    frames = []
    for f in range(50):  # 0-3 boxes a frame, each somewhere else, at the same faint score
        dets = [
            (box(*rng.uniform([50, 50], [1850, 1030]), 50, 120), float(rng.uniform(0.45, 0.5)), 0)
            for _ in range(rng.integers(0, 4))
        ]
        frames.append((stamp(f), dets))
    assert count(frames) == (0, [])


def test_a_faint_box_seen_briefly_is_not_counted():
    # shorter than persist_s: flicker on a poster, a reflection
    frames = faint_person(0, 30.0, n=int(0.6 * 30), seen=1.0)
    assert count(frames)[0] == 0
    # ... and a steady faint box that comes and goes, in under persist_ratio of the frames
    rng = np.random.default_rng(1)
    frames = [(stamp(f), [(box(500, 500, 50, 120), 0.45, 0)] if rng.random() < 0.35 else []) for f in range(90)]
    assert count(frames)[0] == 0


def test_lost_duplicate_of_a_tracked_track_is_removed_the_younger_goes():
    """A lost track whose prediction runs onto a tracked one: the younger is dropped
    (ByteTrack's remove_duplicate_stracks, IoU > 0.85)."""
    fps, v = 30.0, 300.0
    frames = []
    for f in range(40):
        dets = [(box(1000, 400, 100, 200), 0.9, 0)] if f >= 10 else []  # standing, from f=10
        if f < 15:  # another one walking right towards them, then occluded at f=15
            dets.append((box(1000 - v * (25 - f) / fps, 400, 100, 200), 0.9, 0))
        frames.append((stamp(f, fps), dets))
    config = TrackerConfig(ego_motion_min=0, coast_s=0)
    tracker = ByteTracker(config)
    outs = feed(tracker, frames)
    walker = outs[14].track_id[np.argmin(outs[14].box[:, 0])]
    stander = outs[14].track_id[np.argmax(outs[14].box[:, 0])]
    removed = [i for o in outs for i in o.removed]
    # the walker is older (seen from f=0); its prediction reached the stander (younger)
    assert stander in removed and walker not in removed
    assert walker in outs[-1].track_id.tolist()
    # without the removal both tracks live on
    outs = feed(ByteTracker(TrackerConfig(ego_motion_min=0, coast_s=0, duplicate_iou=1.1)), frames)
    assert not [i for o in outs for i in o.removed]
