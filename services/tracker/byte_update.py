"""One ByteTracker update, in numpy and plain Python: the algorithm itself.

byte_tracker.py holds the state between calls, the checkpoints and the output; what this
step does, and where it differs from ByteTrack, is documented there. Why it is fast without
a compiler (bench/tracker.py measures it against the peers): on a sparse scene an update is
bound by the fixed cost of each numpy call (~1 us), not by arithmetic, so the step is
written to make few of them:

* **Two arrays per tracker.** Every track is one row of a float block ``F`` and one row of
  an integer block ``Z`` (the column constants below): adding or dropping tracks, or
  taking the matched ones, is two array operations, not one per field.
* **Candidate pairs, not matrices.** The overlaps are computed once, as the pairs (track
  row, detection) that can match at all (IoU > 0, same class); the association stages then
  walk that short list in plain Python, and the optimal assignment is solved only where a
  track or a detection has two admissible partners. Past ``PAIR_LIMIT`` tracks x
  detections, the pairs come from a sweep over classes and x positions, so a frame's cost
  follows the pairs that can match: a thousand classes of one box each, or boxes far apart,
  stay cheap.
* **Bounded.** No valid message costs more than ``MAX_PAIRS`` overlapping pairs (and
  ``MAX_SWEEP`` looked at): a frame that would weigh more (thousands of boxes piled on one
  spot: forged, never a camera) has its lowest-score detections sit that frame out
  (``Frame.shed`` counts them); below the bounds nothing changes.
* **Work only where there is some.** No lost track: no expiry, duplicate or coasting
  check; no tentative track: no grown boxes and no persistence rule; no free detection: no
  further stage.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import kalman
from .config import TrackerConfig
from .matching import assign_pairs, iou_and_ioa, pair_iou

TENTATIVE, TRACKED, LOST = 0, 1, 2
VOTE_SLOTS = 4  # labels a track keeps votes for (the majority vote is exact up to this many)
NO_CLASS = np.iinfo(np.int64).min  # an unused vote slot
PAIR_LIMIT = 1 << 12  # tracks x detections above this: candidates by class and position (a sweep)
MAX_SWEEP = 1 << 15  # pairs a sweep may look at in one update (see shed)
MAX_PAIRS = 1 << 13  # overlapping pairs one update weighs at most (see shed)

# Columns of F (float64): Kalman mean (cx cy w h and their velocities), covariance blocks
# pp pv vv (4 each, kalman.py), last / best / summed matched score, last matched box, vote
# counts (slot 0 is the voted class).
MEAN, P0, SCORE, PEAK, SUM, DET, VOTES = 0, 8, 20, 21, 22, 23, 27
NF = VOTES + VOTE_SLOTS
# Columns of Z (int64): id (-1 while tentative), state, hits, stamps of the first and last
# matched detection, ByteTrack's hit count (from the first hit >= new_track, the hits >=
# track_high; 0 before), voted class, update index at birth, clear sightings (hits >=
# clear_score), class of each vote slot.
ID, STATE, HITS, FIRST, LAST, STRONG, CLS, BORN, CLEAR, VCLS = range(10)
NI = VCLS + VOTE_SLOTS

_NONE = np.empty(0, np.int64)
_SIZES = [2, 3, 2, 3]  # the size each of cx, cy, w, h scales with
Pairs = list[tuple[int, int, float, float]]


@dataclass(frozen=True)
class Params:
    """TrackerConfig as the numbers the step compares with (Python floats, stamps in ns)."""

    c: TrackerConfig
    noise: np.ndarray
    lost_buffer_ns: float
    persist_ns: float
    persist_gap_ns: float
    clear_gap_ns: float
    coast_ns: float
    born_score: float

    @classmethod
    def of(cls, c: TrackerConfig) -> Params:
        return cls(
            c, c.noise.vector(), c.lost_buffer_s * 1e9, c.persist_s * 1e9, c.persist_gap_s * 1e9,
            c.clear_gap_s * 1e9, c.coast_s * 1e9,
            min([c.new_track] + [c.persist_score] * c.persistence + [c.clear_score] * (c.clear_hits > 0)),
        )  # fmt: skip


def no_tracks() -> tuple[np.ndarray, np.ndarray]:
    return np.empty((0, NF)), np.empty((0, NI), np.int64)


def valid(boxes: np.ndarray, scores: np.ndarray, class_ids: np.ndarray, track_low: float):
    """The detections that take part: score > track_low, a finite box of positive size."""
    ok = (scores > track_low) & (scores < np.inf) & (boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1])
    if np.count_nonzero(ok) == len(ok) and np.isfinite(boxes).all():
        return boxes, scores, class_ids
    ok &= np.isfinite(boxes).all(axis=1)
    return boxes[ok], scores[ok], class_ids[ok]


def track_boxes(F: np.ndarray) -> np.ndarray:
    """x1 y1 x2 y2 of every track's predicted box."""
    half = F[:, 2:4] / 2
    return np.concatenate((F[:, 0:2] - half, F[:, 0:2] + half), axis=1)


class Frame:
    """One frame's detections, and which of them the association has taken so far."""

    def __init__(
        self, boxes: np.ndarray, scores: np.ndarray, class_ids: np.ndarray, high: float, prev: int = 0
    ) -> None:
        self.boxes, self.scores, self.class_ids, self.prev = boxes, scores, class_ids, prev
        self.size = boxes[:, 2:] - boxes[:, :2]
        self.area = self.size[:, 0] * self.size[:, 1]
        self.high_at = high
        self.high = (scores >= high).tolist()
        self.free = [True] * len(scores)
        self.shed = 0  # detections left out by the bound on candidate pairs

    def keeping(self, keep: np.ndarray) -> Frame:
        """This frame with only the detections ``keep`` (in their order), the rest shed."""
        out = Frame(self.boxes[keep], self.scores[keep], self.class_ids[keep], self.high_at, self.prev)
        out.shed = self.shed + len(self.scores) - len(out.scores)
        return out

    def overlaps(self, boxes: np.ndarray, pad: np.ndarray | None) -> np.ndarray:
        """matching.padded_iou of ``boxes`` with these detections (their sizes kept)."""
        wh = np.minimum(boxes[:, None, 2:], self.boxes[None, :, 2:]) - np.maximum(
            boxes[:, None, :2], self.boxes[None, :, :2]
        )
        size_a = boxes[:, 2:] - boxes[:, :2]
        if pad is None:
            area_b = self.area
        else:
            grow = 2.0 * pad
            wh += grow[:, None, :]
            size_a += grow
            grown = self.size[None, :, :] + grow[:, None, :]
            area_b = grown[..., 0] * grown[..., 1]
        np.maximum(wh, 0.0, out=wh)
        inter = wh[..., 0] * wh[..., 1]
        return inter / ((size_a[:, 0] * size_a[:, 1])[:, None] + area_b - inter)


class Association:
    """The candidate pairs of one update and the matches made from them, stage by stage.

    ``pairs`` lists (row, detection, IoU, similarity) with IoU > 0 within a class; the
    similarity is the IoU times the detection's score where ``fuse_score``.
    """

    def __init__(self, F: np.ndarray, Z: np.ndarray, frame: Frame, p: Params, gated: bool) -> None:
        self.frame, self.p, self.gated = frame, p, gated
        self.state = state = Z[:, STATE].tolist()
        self.confirmed = [x != TENTATIVE for x in state]
        self.matched = [False] * len(F)
        self.pad = _pads(F, Z, p, frame.prev)
        self.pairs = self.candidates(track_boxes(F), None, Z[:, CLS]) if len(frame.free) else []
        self.rows: list[int] = []
        self.cols: list[int] = []

    def candidates(self, boxes: np.ndarray, rows: np.ndarray | None, cls: np.ndarray) -> Pairs:
        f = self.frame
        pad = self.pad if self.pad is None or rows is None else self.pad[rows]
        if len(boxes) * len(f.free) <= PAIR_LIMIT:
            iou = f.overlaps(boxes, pad)
            if self.gated:
                iou[cls[:, None] != f.class_ids[None, :]] = 0.0
            a, b = np.nonzero(iou)
            v = iou[a, b]
        else:
            a, b = Sweep(f, self.gated).pairs(boxes, pad, cls)
            v = pair_iou(boxes[a], f.boxes[b], None if pad is None else pad[a])
            keep = v > 0
            a, b, v = a[keep], b[keep], v[keep]
        s = v * f.scores[b] if self.p.c.fuse_score else v
        return list(zip((a if rows is None else rows[a]).tolist(), b.tolist(), v.tolist(), s.tolist()))

    def stage(
        self, track_ok: list[bool], det_ok: list[bool], fused: bool, min_sim: float, pairs: Pairs | None = None
    ) -> list[int]:
        """Optimal matching of unmatched tracks where ``track_ok`` to free detections where
        ``det_ok`` at similarity >= min_sim (1 - sim < 1 - min_sim, ByteTrack's cost), over
        this update's pairs or ``pairs``; marks both as taken. Returns the rows."""
        matched, free, thresh = self.matched, self.frame.free, 1.0 - min_sim
        k = 3 if fused else 2
        cand = [
            (q[0], q[1], 1.0 - q[k])
            for q in (self.pairs if pairs is None else pairs)
            if free[q[1]] and det_ok[q[1]] and track_ok[q[0]] and not matched[q[0]] and 1.0 - q[k] < thresh
        ]
        if not cand:
            return []
        rows, cols, _ = zip(*cand)
        if len(set(rows)) < len(rows) or len(set(cols)) < len(cols):  # a real assignment problem
            r, c, cost = (np.array(x) for x in zip(*cand))
            rows, cols = (x.tolist() for x in assign_pairs(r, c, cost, thresh))
        for i in rows:
            matched[i] = True
        for j in cols:
            free[j] = False
        self.rows += rows
        self.cols += cols
        return list(rows)

    def left(self) -> bool:
        """Whether a free detection and an unmatched track still overlap."""
        free, matched = self.frame.free, self.matched
        return any(free[q[1]] and not matched[q[0]] for q in self.pairs)


def _pads(F: np.ndarray, Z: np.ndarray, p: Params, prev: int) -> np.ndarray | None:
    """Tentative tracks' boxes are grown by ``gate_sigma`` position stds beyond a
    measurement's (their velocity is unknown), and those waiting through a gap after a clear
    sighting by ``clear_gate_sigma``; None when no row is grown."""
    tentative = Z[:, STATE] == TENTATIVE
    if not np.count_nonzero(tentative):
        return None
    sigma = np.where(tentative, p.c.gate_sigma, 0.0)
    if p.c.clear_hits and p.c.clear_gate_sigma > 0:
        waiting = tentative & (Z[:, CLEAR] > 0) & (Z[:, LAST] < prev)
        sigma[waiting] = np.maximum(sigma[waiting], p.c.clear_gate_sigma)
    if not np.count_nonzero(sigma):
        return None
    meas = np.square(p.noise[kalman.MEAS] * F[:, 2:4])
    return sigma[:, None] * np.sqrt(np.maximum(F[:, P0 : P0 + 2] - meas, 0.0))


class Sweep:
    """The detections sorted by (class, x1), to find for each track the run of those that can
    overlap it (same class, x ranges that meet) without a tracks x detections matrix."""

    def __init__(self, frame: Frame, gated: bool) -> None:
        m, x1 = len(frame.scores), frame.boxes[:, 0]
        by_x = np.argsort(x1, kind="stable")
        self.xs, rank = x1[by_x], np.empty(m, np.int64)
        rank[by_x] = np.arange(m)
        if gated:
            self.labels, label = np.unique(frame.class_ids, return_inverse=True)
        else:
            self.labels, label = np.zeros(1, np.int64), np.zeros(m, np.int64)
        key = label * m + rank  # unique: class first, then x1
        self.order = np.argsort(key)
        self.keys, self.m, self.gated = key[self.order], m, gated
        self.widest = float(frame.size[:, 0].max()) if m else 0.0
        self.y1, self.y2 = frame.boxes[:, 1], frame.boxes[:, 3]

    def runs(self, boxes: np.ndarray, pad: np.ndarray | None, cls: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Each track's first position in ``order`` and the number of detections from there."""
        grow = 0.0 if pad is None else 2.0 * pad[:, 0]
        lo = np.searchsorted(self.xs, boxes[:, 0] - grow - self.widest, "left")
        hi = np.searchsorted(self.xs, boxes[:, 2] + grow, "right")
        at = np.zeros(len(boxes), np.int64)
        has = np.ones(len(boxes), bool)
        if self.gated:
            at = np.minimum(np.searchsorted(self.labels, cls), len(self.labels) - 1)
            has = self.labels[at] == cls
        start = np.searchsorted(self.keys, at * self.m + lo, "left")
        count = np.searchsorted(self.keys, at * self.m + hi, "left") - start
        return start, np.where(has, count, 0)

    def pairs(self, boxes: np.ndarray, pad: np.ndarray | None, cls: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(track, detection) of every pair the sweep finds whose y ranges meet too (a
        superset of those with IoU > 0)."""
        start, count = self.runs(boxes, pad, cls)
        a = np.repeat(np.arange(len(boxes)), count)
        pos = np.repeat(start - (np.cumsum(count) - count), count) + np.arange(len(a))
        b = self.order[pos]
        grow = 0.0 if pad is None else 2.0 * pad[a, 1]
        meet = np.minimum(boxes[a, 3], self.y2[b]) - np.maximum(boxes[a, 1], self.y1[b]) + grow > 0
        return a[meet], b[meet]

    def per_detection(self, boxes: np.ndarray, pad: np.ndarray | None, cls: np.ndarray) -> np.ndarray:
        """How many tracks' runs each detection is in."""
        start, count = self.runs(boxes, pad, cls)
        edges = np.zeros(self.m + 1, np.int64)
        np.add.at(edges, start, 1)
        np.add.at(edges, start + count, -1)
        out = np.empty(self.m, np.int64)
        out[self.order] = np.cumsum(edges)[: self.m]
        return out


def _best(scores: np.ndarray, cost: np.ndarray, budget: int) -> np.ndarray:
    """The highest-score detections whose costs add up to at most ``budget`` (in order)."""
    best = np.argsort(-scores, kind="stable")
    return np.sort(best[: int(np.searchsorted(np.cumsum(cost[best]), budget, "right"))])


def shed(F: np.ndarray, Z: np.ndarray, frame: Frame, p: Params, gated: bool) -> Frame:
    """The frame bounded to MAX_SWEEP pairs to look at and MAX_PAIRS that overlap: past
    either, the lowest-score detections sit this frame out, so no message costs more."""
    if len(F) * len(frame.scores) <= PAIR_LIMIT:
        return frame
    boxes, pad, cls = track_boxes(F), _pads(F, Z, p, frame.prev), Z[:, CLS]
    sweep = Sweep(frame, gated)
    per = sweep.per_detection(boxes, pad, cls)
    if per.sum() > MAX_SWEEP:
        frame = frame.keeping(_best(frame.scores, per, MAX_SWEEP))
        sweep = Sweep(frame, gated)
    a, b = sweep.pairs(boxes, pad, cls)
    overlap = pair_iou(boxes[a], frame.boxes[b], None if pad is None else pad[a]) > 0
    real = np.bincount(b[overlap], minlength=len(frame.scores))
    if real.sum() > MAX_PAIRS:
        frame = frame.keeping(_best(frame.scores, real, MAX_PAIRS))
    return frame


def _median(x: list[float]) -> float:
    s = sorted(x)
    return (s[(len(s) - 1) // 2] + s[len(s) // 2]) / 2


def camera_shift(F: np.ndarray, Z: np.ndarray, a: Association, rows: list[int]) -> None:
    """Camera motion: the median stage-1 innovation of tracked tracks is the image shift no
    velocity predicted (a pan, a shake; ~0 for a static camera). Everything still unmatched
    is shifted by it and stage 1 gets a second go; a shift well beyond detection noise is a
    pan and moves the tracks matched at once too, so no velocity learns the camera's motion."""
    c, state, matched = a.p.c, a.state, a.matched
    steady = [(r, j) for r, j in zip(rows, a.cols) if state[r] == TRACKED]
    if c.ego_motion_min == 0 or len(steady) < c.ego_motion_min:
        return
    if all(matched[r] or state[r] == TENTATIVE for r in range(len(matched))):
        return
    track = F[[r for r, _ in steady], 0:4].tolist()
    det = a.frame.boxes[[j for _, j in steady]].tolist()
    dx = _median([(b[0] + b[2]) / 2 - t[0] for b, t in zip(det, track)])
    dy = _median([(b[1] + b[3]) / 2 - t[1] for b, t in zip(det, track)])
    w, h = sum(t[2] for t in track) / len(track), sum(t[3] for t in track) / len(track)  # mean box size
    rest = np.array([r for r in range(len(matched)) if not matched[r]], np.int64)
    moved = rest if abs(dx) <= c.pan_shift * w and abs(dy) <= c.pan_shift * h else np.concatenate((rest, rows))
    F[moved, 0:2] += (dx, dy)
    if not any(a.frame.free):  # no later stage can match: skip the new overlaps
        return
    kept = [q for q in a.pairs if matched[q[0]]]
    a.pairs = kept + a.candidates(track_boxes(F[rest]), rest, Z[rest, CLS])
    a.stage(a.confirmed, a.frame.high, True, c.match_iou)


def associate(F: np.ndarray, Z: np.ndarray, frame: Frame, p: Params, gated: bool, rank):
    """Steps 2-5: the matches (rows, detections) and the rows the relabel stage matched."""
    c = p.c
    a = Association(F, Z, frame, p, gated)
    # Step 2: confirmed tracks with high-score detections, then again after the camera shift.
    rows = a.stage(a.confirmed, frame.high, True, c.match_iou)
    camera_shift(F, Z, a, rows)
    # Step 3: low-score detections rescue tracked tracks, and lost ones that never scored
    # high: a track confirmed by persistence is matched at its own confidence, or its first
    # miss would end it.
    if a.left():
        if c.low_rescues_lost:
            rescued = [s == TRACKED or (s == LOST and v < c.track_high) for s, v in zip(a.state, F[:, PEAK].tolist())]
        else:
            rescued = [s == TRACKED for s in a.state]
        a.stage(rescued, [not h for h in frame.high], False, c.low_match_iou)
    # Step 4: label flicker, same box, other class, the track found nothing of its own.
    relabelled = _relabel_stage(F, a) if c.relabel_iou <= 1.0 and gated else []
    # Step 5: tentative tracks take what is left, high-score first, then the rest.
    if a.left():
        tentative = [not x for x in a.confirmed]
        a.stage(tentative, frame.high, True, c.tentative_match_iou)
        a.stage(tentative, [True] * len(frame.free), False, c.low_match_iou)
    return a, relabelled


def _relabel_stage(F: np.ndarray, a: Association) -> list[int]:
    """Tracked tracks left over may take a high-score box of another class that they cover
    almost exactly (IoU >= relabel_iou, unbuffered, any class)."""
    frame, state, matched = a.frame, a.state, a.matched
    if all(matched[r] or state[r] != TRACKED for r in range(len(state))):
        return []
    if not any(h and f for h, f in zip(frame.high, frame.free)):
        return []
    raw = frame.overlaps(track_boxes(F), None)
    r, d = np.nonzero(raw >= a.p.c.relabel_iou)
    strict = [(i, j, v, v) for i, j, v in zip(r.tolist(), d.tolist(), raw[r, d].tolist())]
    return a.stage([x == TRACKED for x in state], frame.high, False, a.p.c.relabel_iou, strict)


def apply(
    F: np.ndarray, Z: np.ndarray, rows: np.ndarray, cols: np.ndarray, frame: Frame, stamp: int, p: Params
) -> None:
    """Step 6: each matched track takes its detection (Kalman update, hits, scores, votes)."""
    c = p.c
    f, i = F[rows], Z[rows]
    boxes, sc, labels = frame.boxes[cols], frame.scores[cols], frame.class_ids[cols]
    kalman.update_packed(f, boxes, p.noise)
    np.minimum(i[:, STATE], TRACKED, out=i[:, STATE])  # lost -> tracked, tentative stays
    i[:, HITS] += 1
    i[:, LAST] = stamp
    f[:, SCORE] = sc
    np.maximum(f[:, PEAK], sc, out=f[:, PEAK])
    f[:, SUM] += sc
    strong = i[:, STRONG]
    i[:, STRONG] = np.where(strong > 0, strong + (sc >= c.track_high), sc >= c.new_track)
    i[:, CLEAR] += clear_sighting(p, sc, labels)
    f[:, DET : DET + 4] = boxes
    same = labels == i[:, CLS]
    f[:, VOTES] += same
    F[rows], Z[rows] = f, i
    if np.count_nonzero(same) < len(same):  # only the relabel stage matches across classes
        for r, k in zip(rows[~same].tolist(), labels[~same].tolist()):
            _vote(F[r], Z[r], k)


def _vote(f: np.ndarray, i: np.ndarray, k: int) -> None:
    """One vote for class ``k`` in a track's slots; a new label takes a free slot, or the
    slot of the least-voted label other than the voted one."""
    slots = i[VCLS:NI]
    at = np.flatnonzero(slots == k)
    if len(at):
        f[VOTES + at[0]] += 1.0
        return
    free = np.flatnonzero(slots == NO_CLASS)
    j = int(free[0]) if len(free) else 1 + int(np.argmin(f[VOTES + 1 : NF]))
    slots[j], f[VOTES + j] = k, 1.0


def relabel(F: np.ndarray, Z: np.ndarray, rows: list[int], rank: dict[int, int]) -> None:
    """After a cross-class match the majority vote may change; ties keep the current label,
    then go to the label the tracker saw first (the order of the reference's vote columns)."""
    for r in rows:
        votes, slots = F[r, VOTES:NF].tolist(), Z[r, VCLS:NI].tolist()
        votes[0] += 0.5
        used = [j for j in range(VOTE_SLOTS) if slots[j] != NO_CLASS]
        best = max(used, key=lambda j: (votes[j], -rank.get(slots[j], 1 << 62)))
        if best:  # the new label's votes go to slot 0
            F[r, [VOTES, VOTES + best]] = F[r, [VOTES + best, VOTES]]
            Z[r, [VCLS, VCLS + best]] = Z[r, [VCLS + best, VCLS]]
            Z[r, CLS] = slots[best]


def clear_sighting(p: Params, scores: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Which detections are clear sightings: of a counted class, at clear_score or more."""
    sure = scores >= p.c.clear_score
    if len(p.c.clear_classes) == 1:
        return sure & (labels == p.c.clear_classes[0])
    return sure & np.isin(labels, p.c.clear_classes)


def settle(F, Z, tentative, matched, stamp, prev, updates, next_id, p: Params):
    """Step 7: tentative tracks are confirmed by a high score, by persistence or by clear
    sightings, and die when missed for longer than persist_gap_s (clear_gap_s once seen
    clearly). Returns (F, Z, next id, ids confirmed)."""
    c = p.c
    hits, last, strong, clear = Z[:, HITS], Z[:, LAST], Z[:, STRONG], Z[:, CLEAR]
    # (one that scored new_track is ByteTrack's tentative track: its first miss ends it); a
    # single missed update is always forgiven, whatever the rate
    gap = (stamp - last <= p.persist_gap_ns) | (last >= prev)
    keep = ~tentative | matched | (gap & (strong == 0))
    if c.clear_hits:  # a person seen clearly is waited for through a short gap; a missed
        # one has had its ByteTrack chance (two high hits in a row), so its count restarts
        waited = tentative & ~matched & (clear > 0) & (stamp - last <= p.clear_gap_ns)
        strong[waited] = 0
        keep |= waited
    promote = tentative & matched
    if np.count_nonzero(promote):
        persisted = np.zeros(len(promote), bool)
        if c.persistence:
            persisted = hits >= c.persist_ratio * (updates - Z[:, BORN] + 1)
            persisted &= (hits >= c.min_hits) & (stamp - Z[:, FIRST] >= p.persist_ns)
            persisted &= F[:, SUM] >= c.persist_score * hits
        if c.clear_hits:
            persisted |= (clear >= c.clear_hits) & (hits >= c.min_hits)
        promote &= (strong >= c.min_hits) | persisted
    promote = np.flatnonzero(promote)
    new_ids = np.arange(next_id, next_id + len(promote))
    Z[promote, ID] = new_ids
    Z[promote, STATE] = TRACKED
    if np.count_nonzero(keep) < len(keep):
        F, Z = F[keep], Z[keep]
    return F, Z, next_id + len(promote), new_ids


def born(F, Z, frame: Frame, new: np.ndarray, stamp: int, updates: int, p: Params):
    """Step 8: tentative tracks from the detections nobody took."""
    n, boxes, scores = len(new), frame.boxes[new], frame.scores[new]
    f, i = np.zeros((n, NF)), np.empty((n, NI), np.int64)
    kalman.initiate_packed(f, boxes, p.noise)
    f[:, SCORE : SUM + 1] = scores[:, None]
    f[:, DET : DET + 4] = boxes
    f[:, VOTES] = 1.0
    i[:] = (-1, TENTATIVE, 1, stamp, stamp, 0, 0, updates, 0) + (NO_CLASS,) * VOTE_SLOTS
    i[:, STRONG] = scores >= p.c.new_track
    i[:, CLEAR] = clear_sighting(p, scores, frame.class_ids[new])
    i[:, CLS] = i[:, VCLS] = frame.class_ids[new]
    return np.concatenate((F, f)), np.concatenate((Z, i))


def report(F, Z, stamp: int, p: Params):
    """Step 9: the rows to report. A lost track on top of a tracked one is a duplicate and
    the one followed for less time goes (ByteTrack's remove_duplicate_stracks); a confirmed
    track missed for at most coast_s is still reported while a tracked box covers coast_ioa
    of it (an occlusion, not a departure). Returns (F, Z, ids dropped, rows)."""
    dropped = _NONE
    while True:
        state = Z[:, STATE]
        lost_mask = state == LOST
        if not np.count_nonzero(lost_mask):
            return F, Z, dropped, np.flatnonzero(state == TRACKED)
        lost, tracked = np.flatnonzero(lost_mask), np.flatnonzero(state == TRACKED)
        coast = lost_mask & (stamp - Z[:, LAST] <= p.coast_ns)
        if not len(tracked):
            return F, Z, dropped, np.flatnonzero(coast) if p.c.coast_ioa <= 0 else _NONE
        boxes = track_boxes(F)
        iou, cover = iou_and_ioa(boxes[lost], boxes[tracked])
        li, ti = np.nonzero(iou > p.c.duplicate_iou)
        if not len(li):
            if p.c.coast_ioa > 0:
                coast[lost[cover.max(axis=1) < p.c.coast_ioa]] = False
            return F, Z, dropped, np.flatnonzero((state == TRACKED) | coast)
        lo, tr = lost[li], tracked[ti]  # rare: drop, then look again
        age = stamp - Z[:, FIRST]
        drop = np.zeros(len(F), bool)
        drop[np.where(age[tr] < age[lo], tr, lo)] = True
        dropped = np.concatenate((dropped, Z[drop, ID]))
        F, Z = F[~drop], Z[~drop]


def step(F, Z, frame: Frame, stamp: int, prev: int, updates: int, next_id: int, p: Params, gated: bool, rank):
    """One update: valid detections (``valid``) in ``frame`` at ``stamp``, the previous stamp
    ``prev``.

    Returns (F, Z, next id, ids confirmed, confirmed ids removed, the rows to report of F
    and of Z, their boxes, the detections shed).
    """
    # Step 1: predict to this stamp (out-of-order or repeated: nothing moves); expire lost
    # tracks before association so a stale track is never revived.
    removed = _NONE
    if len(F):
        kalman.predict_packed(F, max(stamp - prev, 0) / 1e9, p.noise)
        expired = Z[:, STATE] == LOST
        if np.count_nonzero(expired):
            expired &= stamp - Z[:, LAST] > p.lost_buffer_ns
            removed = Z[expired, ID]
            if len(removed):
                F, Z = F[~expired], Z[~expired]
    frame = shed(F, Z, frame, p, gated)
    a, relabelled = associate(F, Z, frame, p, gated, rank)
    tentative = Z[:, STATE] == TENTATIVE
    matched = np.array(a.matched, bool)
    # Step 6: every confirmed track is lost, then the matched ones take their detections.
    Z[~tentative, STATE] = LOST
    if a.rows:
        apply(F, Z, np.array(a.rows), np.array(a.cols), frame, stamp, p)
        if relabelled:
            relabel(F, Z, relabelled, rank)
    # Step 7: confirmed, dropped.
    confirmed = _NONE
    if np.count_nonzero(tentative):
        F, Z, next_id, confirmed = settle(F, Z, tentative, matched, stamp, prev, updates, next_id, p)
    # Step 8: new tentative tracks; confirmed on sight with min_hits 1 if they score new_track.
    new = np.flatnonzero(np.array(frame.free, bool) & (frame.scores >= p.born_score))
    if len(new):
        F, Z = born(F, Z, frame, new, stamp, updates, p)
        if p.c.min_hits <= 1:
            fresh = np.flatnonzero((Z[:, ID] == -1) & (Z[:, STRONG] > 0))
            ids = np.arange(next_id, next_id + len(fresh))
            Z[fresh, ID], Z[fresh, STATE] = ids, TRACKED
            next_id += len(fresh)
            confirmed = np.concatenate((confirmed, ids))
    # Step 9: what to report.
    F, Z, dropped, rows = report(F, Z, stamp, p)
    f, i = F[rows], Z[rows]
    box = track_boxes(f)
    if p.c.output_box == "detection":
        on = i[:, STATE] == TRACKED
        box[on] = f[on, DET : DET + 4]
    return F, Z, next_id, confirmed, np.concatenate((removed, dropped)), f, i, box, frame.shed
