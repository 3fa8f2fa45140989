"""Object lifecycle events from tracker output: pure, no I/O, no wall clock.

Per object: one ``new`` when its track is confirmed, ``update``s at a bounded
rate, one ``end`` when the track is removed (lost past the buffer) or flushed.
Every event carries the object's summary so far, including the seq of its best
view (highest detection score) so a caller can crop a thumbnail from that frame.

The rate limit: an ``update`` goes out when the best score has risen by at least
``score_delta`` since the last event of that object (a better thumbnail exists),
or when ``update_interval_s`` has passed since its last event while it is being
tracked (a heartbeat). Either trigger is off when its setting is 0.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import astuple, dataclass
from typing import Literal

from .byte_tracker import TrackerOutput
from .protocol import check_state

__all__ = ["ObjectEvent", "EventBuilder"]

EventKind = Literal["new", "update", "end"]


@dataclass(frozen=True)
class ObjectEvent:
    """A 'new', 'update' or 'end' of one tracked object, with what was seen of it so far."""

    kind: EventKind
    camera_id: str
    seq: int  # the frame that produced the event
    stamp_ns: int
    track_id: int
    class_id: int  # majority-voted class at the time of the event
    label: str
    first_seen_ns: int  # first detection, tentative frames included
    last_seen_ns: int  # last frame the object was matched to a detection
    frames_seen: int  # frames it was matched to a detection
    best_score: float
    best_box: tuple[float, float, float, float]
    best_seq: int  # frame of the best view
    best_stamp_ns: int
    current_zones: tuple[str, ...] = ()  # filled by the tracker's zones (zone_events.py)
    entered_zones: tuple[str, ...] = ()


@dataclass
class _Object:
    track_id: int
    class_id: int
    first_seen_ns: int
    last_seen_ns: int
    frames_seen: int
    best_score: float
    best_box: tuple[float, float, float, float]
    best_seq: int
    best_stamp_ns: int
    last_event_ns: int
    reported_score: float
    counted: bool = True  # counted in the unique-object counts since reset()


class EventBuilder:
    """One per camera stream; feed it every TrackerOutput in order."""

    def __init__(
        self,
        camera_id: str = "",
        update_interval_s: float = 5.0,
        score_delta: float = 0.05,
        labels: dict[int, str] | None = None,
    ) -> None:
        if update_interval_s < 0 or score_delta < 0:
            raise ValueError("update_interval_s and score_delta must be >= 0")
        self.camera_id = camera_id
        self._interval_ns = int(update_interval_s * 1e9)
        self._delta = score_delta
        self.labels = labels if labels is not None else {}
        """Class names by id, for the events' labels; the caller may share it and keep adding."""
        self._live: dict[int, _Object] = {}
        self._ended: Counter[int] = Counter()  # classes of objects ended since reset()
        self._last_seq, self._last_stamp = 0, 0

    def _event(self, kind: EventKind, o: _Object, camera_id: str, seq: int, stamp_ns: int) -> ObjectEvent:
        o.last_event_ns, o.reported_score = stamp_ns, o.best_score
        return ObjectEvent(
            kind,
            camera_id,
            seq,
            stamp_ns,
            o.track_id,
            o.class_id,
            self.labels.get(o.class_id, str(o.class_id)),
            o.first_seen_ns,
            o.last_seen_ns,
            o.frames_seen,
            o.best_score,
            o.best_box,
            o.best_seq,
            o.best_stamp_ns,
        )

    def process(
        self, out: TrackerOutput, camera_id: str | None = None, seq: int = 0, stamp_ns: int | None = None
    ) -> list[ObjectEvent]:
        """Events caused by one tracker update (frame ``seq`` taken at ``stamp_ns``)."""
        cam = self.camera_id if camera_id is None else camera_id
        stamp = out.stamp_ns if stamp_ns is None else int(stamp_ns)
        self._last_seq, self._last_stamp = seq, stamp
        events = []
        rows = zip(
            out.track_id.tolist(),
            out.class_id.tolist(),
            out.score.tolist(),
            out.box.tolist(),
            out.hits.tolist(),
            out.first_seen_ns.tolist(),
            out.state.tolist(),
        )
        for tid, cls, score, box, hits, first, state in rows:
            o = self._live.get(tid)
            if o is None:  # confirmed by this update
                o = self._live[tid] = _Object(tid, cls, first, stamp, hits, score, tuple(box), seq, stamp, stamp, score)
                events.append(self._event("new", o, cam, seq, stamp))
                continue
            if state != "tracked":  # coasting: predicted box, nothing was seen
                continue
            o.last_seen_ns, o.frames_seen, o.counted = stamp, hits, True
            o.class_id = cls
            if score > o.best_score:
                o.best_score, o.best_box, o.best_seq, o.best_stamp_ns = score, tuple(box), seq, stamp
            if (self._delta > 0 and o.best_score >= o.reported_score + self._delta) or (
                self._interval_ns > 0 and stamp - o.last_event_ns >= self._interval_ns
            ):
                events.append(self._event("update", o, cam, seq, stamp))
        events += self._end(out.removed, cam, seq, stamp)
        return events

    def _end(self, ids, cam: str, seq: int, stamp: int) -> list[ObjectEvent]:
        events = []
        for tid in ids:
            o = self._live.pop(int(tid), None)
            if o is None:  # never reported as new (e.g. builder attached mid-stream)
                continue
            if o.counted:
                self._ended[o.class_id] += 1
            events.append(self._event("end", o, cam, seq, stamp))
        return events

    def flush(
        self,
        out: TrackerOutput | None = None,
        camera_id: str | None = None,
        seq: int | None = None,
        stamp_ns: int | None = None,
    ) -> list[ObjectEvent]:
        """End of stream: ``end`` for every object still open (pass ``tracker.flush()``)."""
        cam = self.camera_id if camera_id is None else camera_id
        seq = self._last_seq if seq is None else seq
        stamp = self._last_stamp if stamp_ns is None else int(stamp_ns)
        ids = [int(t) for t in out.removed] if out is not None else []
        rest = set(self._live) - set(ids)  # objects the tracker did not report (defensive)
        return self._end(ids + sorted(rest), cam, seq, stamp)

    def unique_counts(self) -> dict[int, int]:
        """Distinct objects per class seen since start or the last reset()."""
        counts = self._ended + Counter(o.class_id for o in self._live.values() if o.counted)
        return dict(counts)

    def reset(self) -> None:
        """Restart the unique counts; objects still in view count again when next seen."""
        self._ended.clear()
        for o in self._live.values():
            o.counted = False

    def to_state(self) -> dict:
        """Everything process() and the counts depend on, as builtins (msgspec-encodable)."""
        return {
            "kind": "EventBuilder",
            "version": 1,
            "camera_id": self.camera_id,
            "interval_ns": self._interval_ns,
            "delta": self._delta,
            "labels": [[k, v] for k, v in self.labels.items()],
            "live": [list(astuple(o)) for o in self._live.values()],
            "ended": [[k, v] for k, v in self._ended.items()],
            "last_seq": self._last_seq,
            "last_stamp": self._last_stamp,
        }

    @classmethod
    def from_state(cls, state: dict) -> EventBuilder:
        """A builder that gives exactly the events the one that wrote ``state`` would have."""
        check_state(state, "EventBuilder", 1)
        b = cls(state["camera_id"], labels={int(k): v for k, v in state["labels"]}, score_delta=state["delta"])
        b._interval_ns = state["interval_ns"]
        for row in state["live"]:
            o = _Object(*row)
            x1, y1, x2, y2 = o.best_box
            o.best_box = (x1, y1, x2, y2)
            b._live[o.track_id] = o
        b._ended = Counter({int(k): v for k, v in state["ended"]})
        b._last_seq, b._last_stamp = state["last_seq"], state["last_stamp"]
        return b

    def __len__(self) -> int:
        return len(self._live)
