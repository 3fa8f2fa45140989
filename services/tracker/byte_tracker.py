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
* **Counting by persistence** (``persistence``; off by default since #28: no help on the
  held-out conditions). ByteTrack starts a track only from a detection >=
  ``new_track``, then confirms it on a second high-score hit. That rule stays, and beside
  it any unmatched detection >= ``persist_score`` starts a tentative track that is
  confirmed once seen for ``persist_s`` in at least ``persist_ratio`` of the updates since
  its birth, at a mean score >= ``persist_score``. It dies when missed for more than
  ``persist_gap_s`` (and more than one update). A person seen steadily at 0.45 is counted;
  a scattered one-frame false positive, or a faint box seen for under ``persist_s``, is
  not. Lost tracks that never scored high are revived by low-score boxes (step 3), or a
  track confirmed this way would end at its first miss and be counted again.
* **Counting clear sightings (#28).** A person (``clear_classes``) seen clearly (score >=
  ``clear_score``) in ``clear_hits`` frames of a short clip is one person: a tentative track
  with a clear sighting waits through gaps of up to ``clear_gap_s`` and is confirmed at its
  ``clear_hits``-th; a box seen once, or twice far apart, is no one (a missed tentative
  track's ByteTrack count restarts). The persistence rule above, when on, also covers the
  faint steady person (0.45-0.5), which this one does not.
* **Rates.** New tracks (velocity unknown) may match with an uncertainty-buffered IoU
  (``gate_sigma``; off by default since #28: no help on held-out conditions); a tentative
  track waiting through a gap after a clear sighting always does (``clear_gate_sigma``).
* **State (cx, cy, w, h) + velocities**, as BoT-SORT; size velocities are kept while lost.
* **Camera motion from detections.** No frames reach this core; the median stage-1
  innovation of tracked tracks is taken as the global image shift and applied to the
  unmatched tracks before a second stage-1 pass; a shift past ``pan_shift`` of a box is a
  pan and moves the matched tracks too, so no velocity learns the camera's motion
  (``ego_motion_min``; 0 disables). Off by default since #28: no help on the held-out
  conditions (docs/tracker.md); it does carry tracks through a sudden pan.
* **Coasting under occlusion.** A confirmed track missed for at most ``coast_s`` is still
  reported (state "lost", predicted box) while a tracked box covers ``coast_ioa`` of it.
* **Plain numpy, nothing to compile.** Tracks are rows of two arrays, candidate matches a
  short list of pairs (byte_update.py): nothing is compiled at start, and a frame's cost
  follows the pairs that can match, not tracks x detections x classes, within a bound
  (docs/tracker.md).

Classes: a track's class is the majority vote of its detections' labels (over up to
``VOTE_SLOTS`` labels per track; ties keep the current label, then the label the tracker
saw first); every stage matches a detection only to a track of its class, except one narrow
stage for label flicker (a tracked track with nothing of its own class may take a leftover
high-score box of another class with IoU >= ``relabel_iou``; > 1 disables). The labels seen
are remembered for that tie-break only, at most ``MAX_LABELS`` of them: past that, the ones
no live track holds are forgotten, so a stream of ever-new class ids costs no memory.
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
_STATE_VERSION = 2
MAX_LABELS = 4096  # labels remembered for the vote's tie-break (see the module's docstring)
# Version 1's per-track columns (one array each, votes as one column per label ever seen).
V1_FIELDS = ("mean", "P", "id", "state", "hits", "first", "last", "score", "peak", "sum", "strong", "det", "votes",
             "cls", "born")  # fmt: skip


class ByteTracker:
    """Online multi-object tracker. One instance per camera stream (implements protocol.Tracker)."""

    def __init__(self, config: TrackerConfig | None = None) -> None:
        self.config = config = TrackerConfig() if config is None else config
        self._p = bu.Params.of(config)
        self.reset()

    def reset(self) -> None:
        """Forget every track and start ids from 1 again."""
        self._next_id = 1
        self.shed_detections = 0  # left out by the bound on one frame's cost (byte_update.shed)
        self._stamp: int | None = None
        self._updates = 0
        self._rank: dict[int, int] = {}  # label -> order first seen (the vote's tie-break)
        self._next_rank = 0
        self._gated = False  # more than one label seen: classes never mix from then on
        self._F, self._Z = bu.no_tracks()

    # -- checkpoints ---------------------------------------------------------------
    def to_state(self) -> dict:
        """Everything update() depends on, as builtins (msgspec-encodable as it is)."""
        return {
            "kind": "ByteTracker",
            "version": _STATE_VERSION,
            "config": {**asdict(self.config), "clear_classes": list(self.config.clear_classes)},
            "next_id": self._next_id,
            "stamp": self._stamp,
            "updates": self._updates,
            "labels": [[k, r] for k, r in self._rank.items()],
            "next_rank": self._next_rank,
            "gated": self._gated,
            "tracks": {"F": pack_array(self._F), "Z": pack_array(self._Z)},
        }

    @classmethod
    def from_state(cls, state: dict) -> ByteTracker:
        """A tracker that gives exactly the outputs the one that wrote ``state`` would have
        (a version 1 state is migrated)."""
        if isinstance(state, dict) and state.get("kind") == "ByteTracker" and state.get("version") == 1:
            state = _migrate_v1(state)
        check_state(state, "ByteTracker", _STATE_VERSION)
        t = cls(TrackerConfig(**state["config"]))
        t._next_id, t._stamp, t._updates = state["next_id"], state["stamp"], state["updates"]
        t._rank = {int(k): int(r) for k, r in state["labels"]}
        t._next_rank, t._gated = int(state["next_rank"]), bool(state["gated"])
        F, Z = unpack_array(state["tracks"]["F"]), unpack_array(state["tracks"]["Z"])
        if F.shape[1:] != (bu.NF,) or Z.shape[1:] != (bu.NI,) or len(F) != len(Z):
            raise ValueError(f"ByteTracker state: track arrays of shape {F.shape} and {Z.shape}")
        t._F, t._Z = np.ascontiguousarray(F, np.float64), np.ascontiguousarray(Z, np.int64)
        return t

    def _see_labels(self, class_ids: np.ndarray) -> None:
        """Remember the order labels are first seen in (bounded: MAX_LABELS)."""
        if not len(class_ids):
            return
        first = int(class_ids[0])
        if first in self._rank and (len(class_ids) == 1 or np.count_nonzero(class_ids != first) == 0):
            return
        for k in np.unique(class_ids).tolist():  # loops over distinct labels, not detections
            if k not in self._rank:
                self._rank[k] = self._next_rank
                self._next_rank += 1
        self._gated = self._gated or len(self._rank) > 1
        if len(self._rank) > MAX_LABELS:
            held = set(self._Z[:, bu.VCLS :].ravel().tolist()) | set(class_ids.tolist())
            self._rank = {k: r for k, r in self._rank.items() if k in held}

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
        boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
        scores = np.asarray(scores, np.float64).reshape(-1)
        if class_ids is None:
            class_ids = np.zeros(len(boxes), np.int64)
        else:
            class_ids = np.asarray(class_ids, np.int64).reshape(-1)
        if not len(boxes) == len(scores) == len(class_ids):
            raise ValueError("boxes, scores and class_ids must have the same length")
        boxes, scores, class_ids = bu.valid(boxes, scores, class_ids, self.config.track_low)
        self._see_labels(class_ids)
        prev = stamp_ns if self._stamp is None else self._stamp
        self._stamp = stamp_ns if self._stamp is None else max(self._stamp, stamp_ns)
        self._updates += 1
        frame = bu.Frame(boxes, scores, class_ids, self.config.track_high, prev)
        self._F, self._Z, self._next_id, confirmed, removed, f, i, box, shed = bu.step(
            self._F, self._Z, frame, stamp_ns, prev, self._updates, self._next_id, self._p, self._gated, self._rank
        )
        self.shed_detections += shed
        first = i[:, bu.FIRST]
        return TrackerOutput(
            stamp_ns=stamp_ns,
            track_id=i[:, bu.ID],
            class_id=i[:, bu.CLS],
            score=f[:, bu.SCORE],
            box=box,
            velocity=f[:, 4:6],
            age_s=(stamp_ns - first) / 1e9,
            hits=i[:, bu.HITS],
            first_seen_ns=first,
            state=_STATE_NAMES[i[:, bu.STATE]],
            confirmed=confirmed.tolist(),
            removed=removed.tolist(),
        )

    def flush(self) -> TrackerOutput:
        """End of stream: drop every track; confirmed ones are reported as removed."""
        removed = self.active_ids()
        self._F, self._Z = bu.no_tracks()
        return TrackerOutput(stamp_ns=self._stamp or 0, removed=removed)

    def active_ids(self) -> list[int]:
        """Ids of confirmed tracks still alive (tracked or lost within the buffer)."""
        return self._Z[self._Z[:, bu.STATE] != bu.TENTATIVE, bu.ID].tolist()

    def __len__(self) -> int:
        """Live tracks, tentative ones included."""
        return len(self._Z)


def _migrate_v1(state: dict) -> dict:
    """A version 1 state (one array per field, a vote column per label ever seen) as version 2."""
    t = {name: unpack_array(state["tracks"][name]) for name in V1_FIELDS}
    n, labels = len(t["id"]), [int(k) for k in state["class_of_col"]]
    F, Z = np.zeros((n, bu.NF)), np.zeros((n, bu.NI), np.int64)
    F[:, 0:8], F[:, bu.P0 : bu.P0 + 12] = t["mean"], t["P"].reshape(n, 12)
    F[:, bu.SCORE], F[:, bu.PEAK], F[:, bu.SUM], F[:, bu.DET : bu.DET + 4] = t["score"], t["peak"], t["sum"], t["det"]
    for col, name in ((bu.ID, "id"), (bu.STATE, "state"), (bu.HITS, "hits"), (bu.FIRST, "first"), (bu.LAST, "last"),
                      (bu.STRONG, "strong"), (bu.CLS, "cls"), (bu.BORN, "born")):  # fmt: skip
        Z[:, col] = t[name]
    Z[:, bu.CLEAR] = 0  # version 1 had no clear-sighting rule (the migrated config turns it off)
    Z[:, bu.VCLS :] = bu.NO_CLASS
    for r in range(n):  # the voted label first, then the most-voted others
        votes = t["votes"][r]
        own = labels.index(int(Z[r, bu.CLS]))
        others = [c for c in np.argsort(-votes, kind="stable").tolist() if c != own and votes[c] > 0]
        for slot, c in enumerate([own, *others][: bu.VOTE_SLOTS]):
            Z[r, bu.VCLS + slot], F[r, bu.VOTES + slot] = labels[c], votes[c]
    config = {"persistence": True, "clear_hits": 0, **state["config"]}  # what version 1 did
    return {
        **{k: v for k, v in state.items() if k not in ("tracks", "class_of_col", "config")},
        "config": config,
        "version": _STATE_VERSION,
        "labels": [[k, r] for r, k in enumerate(labels)],
        "next_rank": len(labels),
        "gated": len(labels) > 1,
        "tracks": {"F": pack_array(F), "Z": pack_array(Z)},
    }


def warm() -> float:
    """Nothing to compile: one small update, so the first frame pays for no first-use cost
    (numpy and scipy are imported with this module). Returns the seconds it took (ms)."""
    start = time.perf_counter()
    tracker = ByteTracker()
    tracker.update(np.array([[0.0, 0.0, 10.0, 10.0]]), np.array([0.9]), None, 0)
    return time.perf_counter() - start
