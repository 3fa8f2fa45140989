"""Hostile but valid frames (#26): 2048 boxes, each with its own class id, three times.

The old core held a vote column per class ever seen and compared every track with every
box, so three such frames took minutes. The tracker must give the right tracks for them
(checked here against the frames it was fed, not against a run of the product); how long
it takes is a bench row (``python -m bench.tracker``), not an assertion.
"""

from __future__ import annotations

import numpy as np
import pytest

from services.tracker.byte_tracker import ByteTracker

N = 2048  # shared.messages.MAX_OBJECTS: the most boxes one Detections may hold


def _grid() -> np.ndarray:
    """N boxes of 20 x 40 px on a 64 x 32 grid, none overlapping another."""
    i = np.arange(N)
    x, y = 30.0 * (i % 64), 50.0 * (i // 64)
    return np.column_stack([x, y, x + 20, y + 40])


def _pile() -> np.ndarray:
    """N boxes on one spot, 0.01 px apart: every box overlaps every other."""
    x = 100.0 + 0.01 * np.arange(N)
    return np.column_stack([x, x, x + 50, x + 100])


@pytest.mark.parametrize("layout", [_grid, _pile])
def test_2048_class_ids_three_times_give_one_track_per_box_of_its_class(layout):
    boxes, classes = layout(), np.arange(N) * 7 + 3  # each box its own class id
    scores = np.full(N, 0.9)
    t = ByteTracker()
    outs = [t.update(boxes, scores, classes, k * 33_333_333) for k in range(3)]
    assert len(outs[0]) == 0  # one sighting confirms nothing
    for out in outs[1:]:
        assert len(out) == N and len(set(out.track_id.tolist())) == N
        order = np.argsort(out.class_id)
        np.testing.assert_array_equal(out.class_id[order], classes)  # every box, its own class
        np.testing.assert_allclose(out.box[order], boxes, atol=1e-9)  # on its own box
    np.testing.assert_array_equal(np.sort(outs[1].track_id), np.sort(outs[2].track_id))  # same ids
    assert outs[1].confirmed and not outs[2].confirmed and not outs[2].removed
    assert t.shed_detections == 0 and len(t) == N


def test_a_pile_of_one_class_is_bounded_and_tracking_goes_on():
    """2048 boxes of one class on one spot: every box overlaps every track. The lowest-score
    boxes sit such a frame out (counted); the tracker then tracks an ordinary scene."""
    rng = np.random.default_rng(4)
    t = ByteTracker()
    pile = _pile()
    for k in range(3):
        t.update(pile, rng.uniform(0.5, 1.0, N), None, k * 33_333_333)
    assert t.shed_detections > 0
    person = np.array([[1000.0, 500.0, 1040.0, 580.0]])
    outs = [t.update(person + 3 * k, np.array([0.9]), None, (10 + k) * 33_333_333) for k in range(40)]
    assert len(outs[-1]) == 1 and outs[-1].box[0] == pytest.approx(person[0] + 3 * 39, abs=2.0)
