"""Time-aware ByteTrack: the tracker's pure core (no I/O, no wall clock).

ByteTrack (Zhang et al. 2022): high-score detections are matched first to every confirmed
track (tracked or lost), low-score ones then rescue the tracked tracks left over,
unconfirmed tracks take what high-score detections remain, and the rest start tentative
tracks. Hungarian assignment on 1 - IoU (x score in the high stages, ByteTrack's
fuse_score); a lost track that overlaps a tracked one is a duplicate and the younger of the
two goes (ByteTrack's remove_duplicate_stracks). What differs, and why:

* **Seconds, not frames.** Everything is stated per second: the Kalman noise (kalman.py),
  the lost buffer, persistence, coasting. Prediction uses the measured ``dt`` between
  updates (``stamp_ns``), so irregular and lower rates (live mode drops frames, a stride)
  see the same model.
* **Counting by persistence.** ByteTrack starts a track only from a detection >=
  ``new_track``, then confirms it on a second high-score hit. That rule stays, and beside
  it any unmatched detection >= ``persist_score`` starts a tentative track that is
  confirmed once seen for ``persist_s`` in at least ``persist_ratio`` of the updates since
  its birth, at a mean score >= ``persist_score``. It dies when missed for more than
  ``persist_gap_s`` (and more than one update). A person seen steadily at 0.45 is counted;
  a scattered one-frame false positive, or a faint box seen for under ``persist_s``, is
  not. Lost tracks that never scored high are revived by low-score boxes (step 3), or a
  track confirmed this way would end at its first miss and be counted again.
* **Rates.** New tracks (velocity unknown) match with an uncertainty-buffered IoU, so a
  fast object is picked up at 5 fps too.
* **State (cx, cy, w, h) + velocities**, as BoT-SORT; size velocities are kept while lost.
* **Camera motion from detections.** No frames reach this core; the median stage-1
  innovation of tracked tracks is taken as the global image shift and applied to the
  unmatched tracks before a second stage-1 pass; a shift past ``pan_shift`` of a box is a
  pan and moves the matched tracks too, so no velocity learns the camera's motion
  (``ego_motion_min``; 0 disables). On by default: on MOT17-02/04/05 + TUD it adds 0.3-0.9
  IDF1 and 0.1-0.5 HOTA at every stride (bench/README.md).
* **Coasting under occlusion.** A confirmed track missed for at most ``coast_s`` is still
  reported (state "lost", predicted box) while a tracked box covers ``coast_ioa`` of it.
* **Struct-of-arrays, compiled.** Tracks are rows of numpy arrays, and one update is one
  call into machine code (byte_update.py, numba): no fixed cost of many small numpy calls.

Classes: a track's class is the majority vote of its detections' labels; every stage
matches a detection only to a track of its class, except one narrow stage for label
flicker (a tracked track with nothing of its own class may take a leftover high-score box
of another class with IoU >= ``relabel_iou``; > 1 disables).
"""

from __future__ import annotations

import time
from dataclasses import asdict

import numpy as np

from . import byte_update as bu
from .config import TrackerConfig
from .protocol import Track, TrackerOutput, check_state, pack_array, unpack_array

__all__ = ["ByteTracker", "Track", "TrackerConfig", "TrackerOutput", "warm"]

_STATE_NAMES = np.array(["tentative", "tracked", "lost"])
_STATE_VERSION = 1
# Per-track columns, in the order byte_update.py takes them: Kalman mean (n, 8) and
# covariance blocks (n, 3, 4), id (-1 while tentative), state, hits, stamps of the first and
# last matched detection, last and best and summed matched score, ByteTrack's hit count (from
# the first hit >= new_track, the hits >= track_high; 0 before), last matched box, class
# votes, voted class, update index at birth.
TRACK_FIELDS = ("mean", "P", "id", "state", "hits", "first", "last", "score", "peak", "sum", "strong", "det", "votes",
                "cls", "born")  # fmt: skip


def params_of(c: TrackerConfig) -> np.ndarray:
    """The config as byte_update.py's parameter vector (its index constants)."""
    p = np.zeros(bu.N_PARAMS)
    for name in ("track_high", "track_low", "new_track", "persist_score", "persist_s", "persist_ratio",
                 "persist_gap_s", "match_iou", "low_match_iou", "tentative_match_iou", "relabel_iou",
                 "duplicate_iou", "fuse_score", "gate_sigma", "low_rescues_lost", "min_hits", "lost_buffer_s",
                 "coast_s", "coast_ioa", "ego_motion_min", "pan_shift"):  # fmt: skip
        p[getattr(bu, name.upper())] = float(getattr(c, name))
    p[bu.DETECTION_BOX] = float(c.output_box == "detection")
    return p


def _no_tracks(n_classes: int) -> tuple:
    f, i = np.empty(0), np.empty(0, np.int64)
    return (np.empty((0, 8)), np.empty((0, 3, 4)), i, np.empty(0, np.int8), i, i, i, f, f, f, i,
            np.empty((0, 4)), np.zeros((0, n_classes)), i, i)  # fmt: skip


class ByteTracker:
    """Online multi-object tracker. One instance per camera stream (implements protocol.Tracker)."""

    def __init__(self, config: TrackerConfig | None = None) -> None:
        self.config = config = TrackerConfig() if config is None else config
        self._params = params_of(config)
        self._noise = config.noise.vector()
        self.reset()

    def reset(self) -> None:
        """Forget every track and start ids from 1 again."""
        self._next_id = 1
        self._stamp: int | None = None
        self._updates = 0
        self._classes: dict[int, int] = {}  # class id -> column of the votes
        self._class_of_col = np.empty(0, np.int64)
        self._tracks = _no_tracks(0)

    # -- checkpoints ---------------------------------------------------------------
    def to_state(self) -> dict:
        """Everything update() depends on, as builtins (msgspec-encodable as it is)."""
        return {
            "kind": "ByteTracker",
            "version": _STATE_VERSION,
            "config": asdict(self.config),
            "next_id": self._next_id,
            "stamp": self._stamp,
            "updates": self._updates,
            "class_of_col": self._class_of_col.tolist(),
            "tracks": {name: pack_array(a) for name, a in zip(TRACK_FIELDS, self._tracks)},
        }

    @classmethod
    def from_state(cls, state: dict) -> ByteTracker:
        """A tracker that gives exactly the outputs the one that wrote ``state`` would have."""
        check_state(state, "ByteTracker", _STATE_VERSION)
        t = cls(TrackerConfig(**state["config"]))
        t._next_id, t._stamp, t._updates = state["next_id"], state["stamp"], state["updates"]
        t._class_of_col = np.array(state["class_of_col"], np.int64)
        t._classes = {int(k): i for i, k in enumerate(t._class_of_col.tolist())}
        t._tracks = tuple(np.ascontiguousarray(unpack_array(state["tracks"][name])) for name in TRACK_FIELDS)
        return t

    def _class_columns(self, class_ids: np.ndarray) -> np.ndarray:
        if not len(class_ids):
            return np.empty(0, np.int64)
        first = int(class_ids[0])
        if first in self._classes and (class_ids == first).all():
            return np.full(len(class_ids), self._classes[first], np.int64)
        uniq, inverse = np.unique(class_ids, return_inverse=True)
        for k in uniq.tolist():  # loops over distinct labels, not detections
            if k not in self._classes:
                self._classes[k] = len(self._classes)
                self._class_of_col = np.append(self._class_of_col, k)
                votes = self._tracks[12]
                votes = np.concatenate([votes, np.zeros((len(votes), 1))], 1)
                self._tracks = (*self._tracks[:12], votes, *self._tracks[13:])
        return np.array([self._classes[k] for k in uniq.tolist()], np.int64)[inverse]

    # -- the update ----------------------------------------------------------------
    def update(
        self, boxes: np.ndarray, scores: np.ndarray, class_ids: np.ndarray | None = None, stamp_ns: int = 0
    ) -> TrackerOutput:
        """Feed one frame's detections (x1y1x2y2, score, class) taken at ``stamp_ns``.

        Returns the confirmed tracks after this frame: tracked ones, and lost ones while they
        coast under an occlusion. Ids are never reused; ``confirmed`` lists the ids this
        update confirmed and ``removed`` the confirmed ids gone for good.
        """
        stamp_ns = int(stamp_ns)
        boxes = np.ascontiguousarray(boxes, np.float64).reshape(-1, 4)
        scores = np.ascontiguousarray(scores, np.float64).reshape(-1)
        if class_ids is None:
            class_ids = np.zeros(len(boxes), np.int64)
        else:
            class_ids = np.ascontiguousarray(class_ids, np.int64).reshape(-1)
        if not len(boxes) == len(scores) == len(class_ids):
            raise ValueError("boxes, scores and class_ids must have the same length")
        boxes, scores, class_ids = bu.valid(boxes, scores, class_ids, self.config.track_low)
        det_col = self._class_columns(class_ids)
        prev = stamp_ns if self._stamp is None else self._stamp
        self._stamp = stamp_ns if self._stamp is None else max(self._stamp, stamp_ns)
        self._updates += 1
        self._tracks, self._next_id, confirmed, removed, report = bu.step(
            self._tracks, boxes, scores, class_ids, det_col, self._class_of_col, stamp_ns, prev,
            self._updates, self._next_id, self._params, self._noise,
        )  # fmt: skip
        ids, cls, score, box, velocity, first, hits, state = report
        return TrackerOutput(
            stamp_ns=stamp_ns,
            track_id=ids,
            class_id=cls,
            score=score,
            box=box,
            velocity=velocity,
            age_s=(stamp_ns - first) / 1e9,
            hits=hits,
            first_seen_ns=first,
            state=_STATE_NAMES[state],
            confirmed=confirmed.tolist(),
            removed=removed.tolist(),
        )

    def flush(self) -> TrackerOutput:
        """End of stream: drop every track; confirmed ones are reported as removed."""
        removed = self.active_ids()
        self._tracks = _no_tracks(len(self._classes))
        return TrackerOutput(stamp_ns=self._stamp or 0, removed=removed)

    def active_ids(self) -> list[int]:
        """Ids of confirmed tracks still alive (tracked or lost within the buffer)."""
        return self._tracks[2][self._tracks[3] != bu.TENTATIVE].tolist()

    def __len__(self) -> int:
        """Live tracks, tentative ones included."""
        return len(self._tracks[2])


def warm() -> float:
    """Compile the update step now, or load it from numba's cache: tens of seconds the first
    time after an install, a fraction of one after that. Start-up pays for it, not the first
    frame. Returns the seconds it took."""
    start = time.perf_counter()
    tracker = ByteTracker()
    tracker.update(np.array([[0.0, 0.0, 10.0, 10.0]]), np.array([0.9]), None, 0)
    return time.perf_counter() - start
