"""One parameter set for every frame rate: the tracker is stated in seconds, not frames."""

from __future__ import annotations

import numpy as np
import pytest

from services.tracker.byte_tracker import ByteTracker, TrackerConfig

from .sim import box, feed, stamp

LANES = [(150, 200, 120.0), (1700, 450, -90.0), (300, 700, 60.0), (1500, 950, -150.0)]


def lanes_scene(fps: float, seconds: float, seed: int, drop: float = 0.0, occlude=None):
    """Four people on separate lanes (x0, y, px/s); a detector miss rate ``drop``;
    ``occlude`` = (lane, t0, t1): that person is hidden from t0 to t1 seconds."""
    rng = np.random.default_rng(seed)
    frames = []
    for f in range(int(seconds * fps)):
        t = f / fps
        dets = []
        for i, (x0, y, v) in enumerate(LANES):
            hidden = occlude is not None and occlude[0] == i and occlude[1] <= t < occlude[2]
            if not hidden and rng.random() >= drop:
                dets.append(
                    (
                        box(x0 + v * t + rng.normal(0, 2), y + rng.normal(0, 2), 50, 110),
                        float(rng.uniform(0.6, 0.95)),
                        0,
                    )
                )
        frames.append((stamp(f, fps), dets))
    return frames


def lane_ids(outs, frames_lanes):
    """Ids reported on each lane (by y)."""
    ids = {i: set() for i in range(len(LANES))}
    for out in outs:
        for tid, b in zip(out.track_id.tolist(), out.box.tolist()):
            lane = int(np.argmin([abs((b[1] + b[3]) / 2 - y) for _, y, _ in LANES]))
            ids[lane].add(tid)
    return ids


@pytest.mark.parametrize("fps", [5.0, 8.0, 10.0, 15.0, 25.0, 30.0, 60.0])
def test_each_person_keeps_one_id_at_any_rate(fps):
    frames = lanes_scene(fps, 8.0, seed=int(fps), drop=0.1)
    ids = lane_ids(feed(ByteTracker(), frames), LANES)
    assert all(len(v) == 1 for v in ids.values()), ids
    assert len(set().union(*ids.values())) == 4


@pytest.mark.parametrize("fps", [5.0, 10.0, 30.0, 60.0])
def test_an_occlusion_inside_the_lost_buffer_keeps_the_id_at_any_rate(fps):
    hidden = 0.8 * TrackerConfig().lost_buffer_s
    frames = lanes_scene(fps, 8.0, seed=1, occlude=(0, 3.0, 3.0 + hidden))
    ids = lane_ids(feed(ByteTracker(), frames), LANES)
    assert len(ids[0]) == 1, ids


@pytest.mark.parametrize("seed", range(4))
def test_irregular_gaps_like_live_mode(seed):
    # a 30 fps camera of which the tracker sees 1 frame in 1..6 at random (a slow detector)
    rng = np.random.default_rng(seed)
    frames = lanes_scene(30.0, 8.0, seed)
    kept, f = [], 0
    while f < len(frames):
        kept.append(frames[f])
        f += int(rng.integers(1, 7))
    ids = lane_ids(feed(ByteTracker(), kept), LANES)
    assert all(len(v) == 1 for v in ids.values()), ids


def panning_scene(fps: float = 30.0, seconds: float = 6.0):
    """People standing still, seen by a camera that pans: still, then abruptly at 750 px/s,
    then back at -750 px/s, then still. Near people (large boxes) and far ones (small)."""
    people = [(200 + 220 * i, 300, 100, 220) for i in range(4)] + [(250 + 220 * i, 800, 30, 60) for i in range(4)]
    frames, pan = [], 0.0
    for f in range(int(seconds * fps)):
        t = f / fps
        speed = 750.0 if 1.0 <= t < 2.5 else -750.0 if 3.0 <= t < 4.5 else 0.0
        pan += speed / fps
        frames.append((stamp(f, fps), [(box(x - pan + 400, y, w, h), 0.9, 0) for x, y, w, h in people]))
    return frames


def test_ego_motion_compensation_keeps_ids_through_a_sudden_pan():
    """Off by default since #28 (no help on the held-out conditions, docs/tracker.md); on, it
    carries the tracks through a sudden pan."""
    frames = panning_scene()
    n_ids = len({i for o in feed(ByteTracker(TrackerConfig(ego_motion_min=3)), frames) for i in o.track_id.tolist()})
    assert n_ids == 8
    # without it, the far (small) people are lost when the pan starts or turns and re-born
    off = feed(ByteTracker(TrackerConfig(ego_motion_min=0)), frames)
    assert len({i for o in off for i in o.track_id.tolist()}) > 8
