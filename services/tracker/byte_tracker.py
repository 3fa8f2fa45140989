"""Time-aware ByteTrack: the tracker's pure core (no I/O, no wall clock).

ByteTrack (Zhang et al. 2022): high-score detections are matched first to every
confirmed track (tracked or lost), low-score ones then rescue the tracked tracks
left over, unconfirmed tracks take what high-score detections remain, and the
rest start tentative tracks. Hungarian assignment on 1 - IoU (x score in stages
1 and 3, ByteTrack's fuse_score). What differs, and why:

* **Real time, not frame counts.** Prediction uses the measured ``dt`` between
  updates (``stamp_ns``): ``x += v * dt`` with ``v`` in px/s, and the process
  noise variance grows linearly with ``dt`` (weights as ByteTrack's at
  ``ref_dt_s``). The lost buffer is in seconds. Live mode drops frames; a
  fixed-fps filter under-predicts motion across a gap and loses the match.
* **State (cx, cy, w, h) + velocities**, as BoT-SORT, rather than ByteTrack's
  (cx, cy, aspect, h): width gets its own noise scale; it scored higher on MOT17.
  Size velocities are kept while a track is lost (ByteTrack zeroes them): better
  IDF1 here, people approaching/receding keep scaling while occluded.
* **Camera motion from detections.** No frames reach this core, so no image
  registration; instead the median stage-1 innovation is taken as the global
  image shift and applied to all unmatched tracks before a second stage-1 pass.
* **Coasting under occlusion.** A confirmed track missed for at most ``coast_s``
  is still reported (state "lost", predicted box) while a tracked box covers
  ``coast_ioa`` of it: a miss behind someone is an occlusion, not a departure.
* **Struct-of-arrays.** Tracks are rows of numpy arrays; Kalman predict/update
  are a few elementwise ops over all rows (see _predict), no per-track loop.

Classes. A track's class is the majority vote of the labels of the detections it
was matched with (ties keep the current label). Gating uses that voted class:
in every ByteTrack stage a detection may only match a track of its own class
(similarity 0, i.e. cost past every threshold, otherwise), so objects of
different classes never swap or mix. A flickering label (car/truck on one
object) would otherwise fork the track, so one narrow extra stage runs after
stage 2: a *tracked* track that found nothing of its own class may take a
leftover high-score detection of another class whose IoU with its prediction is
at least ``relabel_iou`` (0.8: the same box, not a neighbour). That match adds a
vote; the reported class changes only when the majority does. ``relabel_iou >
1`` forbids any cross-class match.

Boxes reported for tracked rows are the Kalman posterior: it scored higher on
MOT17 than echoing the detection (``output_box="detection"``).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterator

import numpy as np
from scipy.optimize import linear_sum_assignment

__all__ = ["TrackerConfig", "TrackerOutput", "Track", "ByteTracker"]

TENTATIVE, TRACKED, LOST = 0, 1, 2
_STATE_NAMES = np.array(["tentative", "tracked", "lost"])


@dataclass(frozen=True)
class TrackerConfig:
    track_high: float = 0.6          # detections >= this take part in stage 1
    track_low: float = 0.1           # detections <= this are ignored entirely
    new_track: float = 0.7           # an unmatched high detection >= this starts a track
    match_iou: float = 0.2           # stage 1 min similarity (IoU, x score when fuse_score)
    low_match_iou: float = 0.5       # stage 2 (low-score detections) min IoU
    tentative_match_iou: float = 0.3 # stage 3 (unconfirmed tracks) min similarity
    relabel_iou: float = 0.8         # cross-class match for label flicker; > 1 disables
    fuse_score: bool = True          # stage 1/3 similarity = IoU * detection score
    min_hits: int = 2                # consecutive hits before a track is confirmed
    lost_buffer_s: float = 1.0       # a lost track is kept this long (ByteTrack: 30 f @ 30 fps)
    coast_s: float = 0.2             # an occluded confirmed track is reported this long
    coast_ioa: float = 0.5           # ... if a tracked box covers this much of it; 0: any miss
    ego_motion_min: int = 3          # matches needed to estimate the image shift; 0 disables
    output_box: str = "filtered"     # "filtered" (Kalman posterior) or "detection"
    include_lost: bool = False       # report every lost track, not just coasting ones
    std_position: float = 1.0 / 20   # noise std per reference frame, relative to box size
    std_velocity: float = 1.0 / 160
    ref_dt_s: float = 1.0 / 30       # the frame period the noise weights were tuned at

    def __post_init__(self) -> None:
        if not 0.0 <= self.track_low <= self.track_high <= 1.0:
            raise ValueError("need 0 <= track_low <= track_high <= 1")
        if self.min_hits < 1 or self.lost_buffer_s < 0 or self.ref_dt_s <= 0:
            raise ValueError("min_hits >= 1, lost_buffer_s >= 0, ref_dt_s > 0 required")
        if self.output_box not in ("filtered", "detection"):
            raise ValueError("output_box must be 'filtered' or 'detection'")


@dataclass(frozen=True)
class Track:
    """One row of a TrackerOutput, for callers that prefer records to columns."""
    track_id: int
    class_id: int
    score: float
    box: tuple[float, float, float, float]
    velocity: tuple[float, float]
    age_s: float
    hits: int
    first_seen_ns: int
    state: str


@dataclass(frozen=True)
class TrackerOutput:
    """Confirmed tracks after one update, as columns (row i is one track)."""
    stamp_ns: int
    track_id: np.ndarray = field(default_factory=lambda: np.empty(0, np.int64))
    class_id: np.ndarray = field(default_factory=lambda: np.empty(0, np.int64))
    score: np.ndarray = field(default_factory=lambda: np.empty(0))          # last matched det score
    box: np.ndarray = field(default_factory=lambda: np.empty((0, 4)))  # x1 y1 x2 y2
    velocity: np.ndarray = field(default_factory=lambda: np.empty((0, 2)))  # centre, px/s
    age_s: np.ndarray = field(default_factory=lambda: np.empty(0))          # since first detection
    hits: np.ndarray = field(default_factory=lambda: np.empty(0, np.int64))
    first_seen_ns: np.ndarray = field(default_factory=lambda: np.empty(0, np.int64))
    state: np.ndarray = field(default_factory=lambda: np.empty(0, "<U9"))  # tracked/lost
    confirmed: list[int] = field(default_factory=list)  # ids confirmed by this update
    removed: list[int] = field(default_factory=list)    # confirmed ids gone for good

    def __len__(self) -> int:
        return len(self.track_id)

    def __iter__(self) -> Iterator[Track]:
        for i in range(len(self.track_id)):
            yield Track(int(self.track_id[i]), int(self.class_id[i]), float(self.score[i]),
                        tuple(map(float, self.box[i])), tuple(map(float, self.velocity[i])),
                        float(self.age_s[i]), int(self.hits[i]), int(self.first_seen_ns[i]),
                        str(self.state[i]))


def iou_matrix(a: np.ndarray, b: np.ndarray, of_a: bool = False) -> np.ndarray:
    """Pairwise IoU of x1y1x2y2 boxes, (len(a), len(b)); with ``of_a``, intersection
    over the area of the ``a`` box (how much of ``a`` is covered by ``b``)."""
    iw = np.minimum(a[:, 2, None], b[:, 2]) - np.maximum(a[:, 0, None], b[:, 0])
    ih = np.minimum(a[:, 3, None], b[:, 3]) - np.maximum(a[:, 1, None], b[:, 1])
    inter = np.maximum(iw, 0.0, out=iw) * np.maximum(ih, 0.0, out=ih)
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    if of_a:
        return inter / area_a[:, None]
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    return inter / (area_a[:, None] + area_b - inter)


def assign(cost: np.ndarray, thresh: float) -> tuple[np.ndarray, np.ndarray]:
    """Optimal matching that may leave rows/columns unmatched at cost ``thresh``.

    Clipping the cost at ``thresh`` and dropping pairs that hit the clip has the
    same optimum as lapjv's ``cost_limit`` (leaving a pair unmatched costs the
    same as a clipped match), so scipy reproduces ByteTrack's assignment. scipy
    is used even where ``lap`` is installed: on 60x70 MOT17 matrices it measured
    ~3x faster than ``lap.lapjv(extend_cost=True)``. Rows and columns with no
    admissible pair are cut first; in crowds that shrinks the problem a lot.
    """
    ok = cost < thresh
    r_any, c_any = ok.any(axis=1).nonzero()[0], ok.any(axis=0).nonzero()[0]
    if not len(r_any):
        return r_any, c_any
    sub = cost[r_any[:, None], c_any]
    rows, cols = linear_sum_assignment(np.minimum(sub, thresh))
    keep = sub[rows, cols] < thresh
    return r_any[rows[keep]], c_any[cols[keep]]


def _xyxy_to_xywh(b: np.ndarray) -> np.ndarray:
    wh = b[:, 2:] - b[:, :2]
    return np.concatenate([b[:, :2] + wh / 2, wh], axis=1)


def _xywh_to_xyxy(m: np.ndarray) -> np.ndarray:
    half = m[:, 2:4] / 2
    return np.concatenate([m[:, :2] - half, m[:, :2] + half], axis=1)


class ByteTracker:
    """Online multi-object tracker. One instance per camera stream."""

    _ARRAYS = ("_mean", "_P", "_id", "_state", "_hits", "_first", "_last",
               "_score", "_det", "_votes", "_cls")

    def __init__(self, config: TrackerConfig = TrackerConfig()) -> None:
        self.config = config
        self._next_id = 1
        self._stamp: int | None = None
        self._classes: dict[int, int] = {}   # class id -> column of _votes
        self._class_of_col = np.empty(0, np.int64)
        self._buffer_ns = int(round(config.lost_buffer_s * 1e9))
        self._empty()

    def _empty(self) -> None:
        self._mean = np.empty((0, 8))
        self._P = np.empty((0, 3, 4))
        self._id = np.empty(0, np.int64)      # -1 while tentative
        self._state = np.empty(0, np.int8)
        self._hits = np.empty(0, np.int64)
        self._first = np.empty(0, np.int64)
        self._last = np.empty(0, np.int64)    # stamp of the last matched detection
        self._score = np.empty(0)
        self._det = np.empty((0, 4))
        self._votes = np.zeros((0, len(self._classes)))
        self._cls = np.empty(0, np.int64)

    def _keep(self, mask: np.ndarray) -> None:
        for name in self._ARRAYS:
            setattr(self, name, getattr(self, name)[mask])

    # -- Kalman filter, batched over rows ------------------------------------------
    # Q, R and the initial P are diagonal and F only couples a coordinate with its
    # own velocity, so the 8-state filter is exactly four independent (position,
    # velocity) filters: P is kept as its 2x2 blocks, _P[:, 0/1/2] = pp, pv, vv
    # per coordinate (cx, cy, w, h). No 8x8 algebra, no matrix inverse.
    def _predict(self, dt: float) -> None:
        c = self.config
        if dt <= 0 or not len(self._mean):
            return
        mean, P = self._mean, self._P
        wh = np.concatenate([mean[:, 2:4], mean[:, 2:4]], axis=1)  # w h w h
        scale = dt / c.ref_dt_s  # noise variance accumulates linearly with time
        mean[:, :4] += dt * mean[:, 4:]
        np.maximum(mean[:, 2:4], 1.0, out=mean[:, 2:4])  # a shrinking lost box stays a box
        pp, pv, vv = P[:, 0], P[:, 1], P[:, 2]
        pp += dt * (2.0 * pv + dt * vv) + (c.std_position * wh) ** 2 * scale
        pv += dt * vv
        vv += (c.std_velocity / c.ref_dt_s * wh) ** 2 * scale

    def _update(self, rows: np.ndarray, boxes: np.ndarray) -> None:
        mean, P = self._mean[rows], self._P[rows]
        wh = np.concatenate([mean[:, 2:4], mean[:, 2:4]], axis=1)
        pp, pv, vv = P[:, 0], P[:, 1], P[:, 2]
        s = pp + (self.config.std_position * wh) ** 2
        kp, kv = pp / s, pv / s
        innov = _xyxy_to_xywh(boxes) - mean[:, :4]
        mean[:, :4] += kp * innov
        mean[:, 4:] += kv * innov
        P = np.stack([(1.0 - kp) * pp, (1.0 - kp) * pv, vv - kv * pv], axis=1)
        self._mean[rows], self._P[rows] = mean, P

    def _new_tracks(self, boxes, scores, cols, stamp_ns) -> None:
        c, n = self.config, len(boxes)
        z = _xyxy_to_xywh(boxes)
        wh = np.concatenate([z[:, 2:], z[:, 2:]], axis=1)
        std = np.concatenate([2 * c.std_position * wh,
                              10 * c.std_velocity * wh / c.ref_dt_s], axis=1)
        P = np.stack([std[:, :4] ** 2, np.zeros((n, 4)), std[:, 4:] ** 2], axis=1)
        votes = np.zeros((n, self._votes.shape[1]))
        votes[np.arange(n), cols] = 1
        self._mean = np.concatenate([self._mean, np.concatenate([z, np.zeros((n, 4))], 1)])
        self._P = np.concatenate([self._P, P])
        self._id = np.concatenate([self._id, np.full(n, -1, np.int64)])
        self._state = np.concatenate([self._state, np.full(n, TENTATIVE, np.int8)])
        self._hits = np.concatenate([self._hits, np.ones(n, np.int64)])
        self._first = np.concatenate([self._first, np.full(n, stamp_ns, np.int64)])
        self._last = np.concatenate([self._last, np.full(n, stamp_ns, np.int64)])
        self._score = np.concatenate([self._score, scores])
        self._det = np.concatenate([self._det, boxes])
        self._votes = np.concatenate([self._votes, votes])
        self._cls = np.concatenate([self._cls, self._class_of_col[cols]])

    def _class_columns(self, class_ids: np.ndarray) -> np.ndarray:
        if len(class_ids) and class_ids[0] in self._classes and (class_ids == class_ids[0]).all():
            return np.full(len(class_ids), self._classes[int(class_ids[0])], np.int64)
        uniq, inverse = np.unique(class_ids, return_inverse=True)
        for k in uniq.tolist():            # loops over distinct labels, not detections
            if k not in self._classes:
                self._classes[k] = len(self._classes)
                self._class_of_col = np.append(self._class_of_col, k)
                self._votes = np.concatenate([self._votes, np.zeros((len(self._votes), 1))], 1)
        return np.array([self._classes[k] for k in uniq.tolist()], np.int64)[inverse]

    # -- the update ----------------------------------------------------------------
    def update(self, boxes: np.ndarray, scores: np.ndarray,
               class_ids: np.ndarray | None = None, stamp_ns: int = 0) -> TrackerOutput:
        """Feed one frame's detections (x1y1x2y2, score, class) taken at ``stamp_ns``."""
        c = self.config
        stamp_ns = int(stamp_ns)
        boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
        scores = np.asarray(scores, np.float64).reshape(-1)
        class_ids = (np.zeros(len(boxes), np.int64) if class_ids is None
                     else np.asarray(class_ids, np.int64).reshape(-1))
        if not len(boxes) == len(scores) == len(class_ids):
            raise ValueError("boxes, scores and class_ids must have the same length")
        ok = ((scores > c.track_low) & (boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1])
              & np.isfinite(boxes).all(axis=1) & np.isfinite(scores))
        boxes, scores, class_ids = boxes[ok], scores[ok], class_ids[ok]
        det_col = self._class_columns(class_ids)

        # Out-of-order or repeated stamps: associate without moving anything.
        dt = 0.0 if self._stamp is None else max(stamp_ns - self._stamp, 0) / 1e9
        self._stamp = stamp_ns if self._stamp is None else max(self._stamp, stamp_ns)
        self._predict(dt)

        # Expire lost tracks before association so a stale track is never revived.
        expired = (self._state == LOST) & (stamp_ns - self._last > self._buffer_ns)
        removed = self._id[expired].tolist()
        if expired.any():
            self._keep(~expired)

        state, ntr = self._state, len(self._state)
        gate = self._cls[:, None] != class_ids[None, :]   # classes never mix
        iou = iou_matrix(_xywh_to_xyxy(self._mean), boxes)
        iou[gate] = 0.0
        sim = iou * scores if c.fuse_score else iou
        high = scores >= c.track_high
        free_det = np.ones(len(boxes), bool)
        matched = np.zeros(ntr, bool)

        def stage(track_mask, det_mask, s, min_sim):
            tr = (track_mask & ~matched).nonzero()[0]
            de = (det_mask & free_det).nonzero()[0]
            r, k = assign(1.0 - s[tr][:, de], 1.0 - min_sim)
            r, k = tr[r], de[k]
            matched[r] = True
            free_det[k] = False
            return r, k

        confirmed_rows = state != TENTATIVE
        m1 = stage(confirmed_rows, high, sim, c.match_iou)
        # Camera motion from the detections alone: the median innovation of tracks
        # matched in stage 1 is the image shift no per-track velocity predicted
        # (a pan, a shake; ~0 for a static camera). Shift everything still
        # unmatched by it, lost tracks included, and give stage 1 a second go.
        steady = m1[0][state[m1[0]] == TRACKED]
        if c.ego_motion_min and len(steady) >= c.ego_motion_min:
            dets = boxes[m1[1][state[m1[0]] == TRACKED]]
            d = np.sort((dets[:, :2] + dets[:, 2:]) / 2 - self._mean[steady, :2], axis=0)
            shift = (d[(len(d) - 1) // 2] + d[len(d) // 2]) / 2          # the median
            rest = (~matched).nonzero()[0]
            self._mean[rest, :2] += shift
            iou[rest] = np.where(gate[rest], 0.0,
                                 iou_matrix(_xywh_to_xyxy(self._mean[rest]), boxes))
            sim = iou * scores if c.fuse_score else iou
            m1b = stage(confirmed_rows, high, sim, c.match_iou)
            m1 = (np.concatenate([m1[0], m1b[0]]), np.concatenate([m1[1], m1b[1]]))
        m2 = stage(state == TRACKED, ~high, iou, c.low_match_iou)
        # Label flicker: same box, other class, track found nothing of its own class.
        m3 = (np.empty(0, np.intp),) * 2
        if c.relabel_iou <= 1.0 and len(self._classes) > 1:
            raw = iou_matrix(_xywh_to_xyxy(self._mean), boxes)
            m3 = stage(state == TRACKED, high, np.where(raw >= c.relabel_iou, raw, 0.0),
                       c.relabel_iou)
        m4 = stage(state == TENTATIVE, high, sim, c.tentative_match_iou)

        rows = np.concatenate([m1[0], m2[0], m3[0], m4[0]])
        cols = np.concatenate([m1[1], m2[1], m3[1], m4[1]])
        if len(rows):
            self._update(rows, boxes[cols])
            self._state[rows] = np.where(self._state[rows] == TENTATIVE, TENTATIVE, TRACKED)
            self._hits[rows] += 1
            self._last[rows] = stamp_ns
            self._score[rows] = scores[cols]
            self._det[rows] = boxes[cols]
            self._votes[rows, det_col[cols]] += 1
            if len(m3[0]):  # only a cross-class match can change the majority
                v = self._votes[m3[0]]
                cur = np.array([self._classes[k] for k in self._cls[m3[0]].tolist()])
                v[np.arange(len(v)), cur] += 0.5           # ties keep the current label
                self._cls[m3[0]] = self._class_of_col[v.argmax(axis=1)]

        # Unmatched: confirmed tracked -> lost; tentative -> gone (never reported).
        self._state[(self._state == TRACKED) & ~matched] = LOST
        keep = np.ones(ntr, bool)
        keep[(self._state == TENTATIVE) & ~matched] = False
        promote = (self._state == TENTATIVE) & matched & (self._hits >= c.min_hits)
        new_ids = np.arange(self._next_id, self._next_id + int(promote.sum()))
        self._next_id += len(new_ids)
        self._id[promote] = new_ids
        self._state[promote] = TRACKED
        if not keep.all():
            self._keep(keep)

        new = free_det & high & (scores >= c.new_track)
        if new.any():
            self._new_tracks(boxes[new], scores[new], det_col[new], stamp_ns)
        if c.min_hits <= 1 and new.any():  # confirmed on sight
            fresh = self._id == -1
            ids = np.arange(self._next_id, self._next_id + int(fresh.sum()))
            self._next_id += len(ids)
            self._id[fresh], self._state[fresh] = ids, TRACKED
            new_ids = np.concatenate([new_ids, ids])
        return self._output(stamp_ns, new_ids.tolist(), removed)

    def _output(self, stamp_ns: int, confirmed: list[int], removed: list[int]) -> TrackerOutput:
        c, state = self.config, self._state
        mask = state == TRACKED
        # Coasting: a miss right behind another object is an occlusion, not a
        # departure, so keep reporting the prediction for a moment (DeepSORT
        # reports one missed frame blindly; gating on occlusion is what pays off).
        coast = (state == LOST) & (stamp_ns - self._last <= c.coast_s * 1e9)
        if coast.any() and c.coast_ioa > 0:
            boxes = _xywh_to_xyxy(self._mean)
            cover = iou_matrix(boxes[coast], boxes[mask], of_a=True)
            coast[coast] = cover.max(axis=1, initial=0.0) >= c.coast_ioa
        mask |= coast
        if c.include_lost:
            mask |= state == LOST
        idx = mask.nonzero()[0]
        mean = self._mean[idx]
        box = _xywh_to_xyxy(mean)
        if self.config.output_box == "detection":
            box = np.where((self._state[idx] == TRACKED)[:, None], self._det[idx], box)
        return TrackerOutput(
            stamp_ns=stamp_ns, track_id=self._id[idx], class_id=self._cls[idx],
            score=self._score[idx], box=box, velocity=mean[:, 4:6].copy(),
            age_s=(stamp_ns - self._first[idx]) / 1e9, hits=self._hits[idx],
            first_seen_ns=self._first[idx], state=_STATE_NAMES[self._state[idx]],
            confirmed=confirmed, removed=removed)

    def flush(self) -> TrackerOutput:
        """End of stream: drop every track; confirmed ones are reported as removed."""
        removed = self._id[self._state != TENTATIVE].tolist()
        self._empty()
        return TrackerOutput(stamp_ns=self._stamp or 0, removed=removed)

    def active_ids(self) -> list[int]:
        """Ids of confirmed tracks still alive (tracked or lost within the buffer)."""
        return self._id[self._state != TENTATIVE].tolist()

    def __len__(self) -> int:
        """Live tracks, tentative ones included."""
        return len(self._id)
