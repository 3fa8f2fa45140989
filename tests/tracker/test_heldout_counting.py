"""Counting what a person would count (#28), on clips cut from real MOT sequences.

A person seen clearly (score >= 0.5) in several frames of a short clip is one person; a
box seen in one frame is no one. The clips take the real detections (det.txt) of real
people (gt.txt identities) of TUD-Campus and MOT17-05, keep a few scattered frames of each,
and the expected counts come from how the clip was cut, not from a run of the tracker.
"""

from __future__ import annotations

import numpy as np
import pytest

from services.mot import track_mot as mot
from services.tracker.byte_tracker import ByteTracker
from services.tracker.events import EventBuilder
from services.tracker.matching import iou_matrix

PERSON = 0


def _person_boxes(shared_data, seq: str, length: int, people: int):
    """For ``people`` gt identities seen in every frame of one ``length``-frame window: their
    det.txt boxes there (the detection overlapping each gt box best, IoU >= 0.5)."""
    path = shared_data / "mot" / seq
    gt = mot.read_gt(path / "gt.txt").rows
    dets = mot.read_detections(path / "det.txt")
    gt = gt[(gt[:, 6] != 0) & (gt[:, 7] == 1)]  # pedestrians that count
    for start in range(int(gt[:, 0].min()), int(gt[:, 0].max()) - length):
        window = range(start, start + length)
        ids = [i for i in np.unique(gt[:, 1]) if {*window} <= set(gt[gt[:, 1] == i, 0].astype(int).tolist())]
        found = {}
        for pid in ids:
            boxes = []
            for f in window:
                g = gt[(gt[:, 0] == f) & (gt[:, 1] == pid), 2:6]
                g = np.column_stack([g[:, :2], g[:, :2] + g[:, 2:]])
                d = dets.get(f)
                if d is None or not len(d.boxes) or iou_matrix(g, d.boxes)[0].max() < 0.5:
                    break
                boxes.append(d.boxes[int(iou_matrix(g, d.boxes)[0].argmax())])
            if len(boxes) == length:
                found[pid] = np.array(boxes)
            if len(found) == people:
                return list(found.values()), mot.sequence_fps(path / "det.txt")
    raise AssertionError(f"no window of {length} frames with {people} people fully detected in {seq}")


def _count(frames, fps: float) -> int:
    """Unique people over a clip: frames is a list of (boxes, scores)."""
    tracker, events = ByteTracker(), EventBuilder("cam0")
    for k, (boxes, scores) in enumerate(frames):
        stamp = round(k * 1e9 / fps)
        events.process(tracker.update(boxes, scores, np.full(len(scores), PERSON), stamp), "cam0", k, stamp)
    events.flush(tracker.flush())
    return events.unique_counts().get(PERSON, 0)


@pytest.mark.parametrize("seq", ["TUD-Campus", "MOT17-05"])
@pytest.mark.parametrize("seen", [[0, 5, 9, 15, 22], [2, 3, 11, 12, 20], [0, 2, 5]])
def test_people_seen_clearly_in_scattered_frames_of_a_short_clip_are_counted_once(shared_data, seq, seen):
    paths, fps = _person_boxes(shared_data, seq, 23, 2)
    rng = np.random.default_rng(len(seen))
    frames = []
    for k in range(23):
        boxes = [p[k] for p in paths if k in seen]
        frames.append((np.array(boxes).reshape(-1, 4), rng.uniform(0.5, 0.56, len(boxes))))
    assert _count(frames, fps) == 2


@pytest.mark.parametrize("seq", ["TUD-Campus", "MOT17-05"])
def test_a_one_frame_flicker_is_not_counted_and_a_clear_person_once(shared_data, seq):
    (path,), fps = _person_boxes(shared_data, seq, 23, 1)
    one = [(path[k : k + 1], np.array([0.95])) if k == 7 else (np.empty((0, 4)), np.empty(0)) for k in range(23)]
    assert _count(one, fps) == 0  # even at 0.95
    twice = [(path[k : k + 1], np.array([0.9])) if k in (3, 15) else (np.empty((0, 4)), np.empty(0)) for k in range(23)]
    assert _count(twice, fps) == 0  # two flickers far apart are not a sighting
    steady = [(path[k : k + 1], np.array([0.52])) for k in range(23)]
    assert _count(steady, fps) == 1
