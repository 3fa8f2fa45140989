"""What a tracker core promises, and how its state is written to a checkpoint.

``Tracker`` is the interface the service and the evaluators rely on (as roboflow/trackers'
``BaseTracker``): ``update`` once per frame with that frame's detections and time stamp,
``flush`` at the end of a stream, ``reset`` to start over, and ``to_state``/``from_state``
for checkpoints. A state is made of builtins only (dict, list, int, float, str, bool,
None): ``msgspec.msgpack.encode`` and ``msgspec.json.encode`` take it as it is, and a core
restored from it gives exactly the outputs the original would have given.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

__all__ = ["Track", "Tracker", "TrackerOutput", "check_state", "pack_array", "unpack_array"]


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
    score: np.ndarray = field(default_factory=lambda: np.empty(0))  # last matched det score
    box: np.ndarray = field(default_factory=lambda: np.empty((0, 4)))  # x1 y1 x2 y2
    velocity: np.ndarray = field(default_factory=lambda: np.empty((0, 2)))  # centre, px/s
    age_s: np.ndarray = field(default_factory=lambda: np.empty(0))  # since first detection
    hits: np.ndarray = field(default_factory=lambda: np.empty(0, np.int64))
    first_seen_ns: np.ndarray = field(default_factory=lambda: np.empty(0, np.int64))
    state: np.ndarray = field(default_factory=lambda: np.empty(0, "<U9"))  # tracked/lost
    confirmed: list[int] = field(default_factory=list)  # ids confirmed by this update
    removed: list[int] = field(default_factory=list)  # confirmed ids gone for good

    def __len__(self) -> int:
        return len(self.track_id)

    def __iter__(self) -> Iterator[Track]:
        for i in range(len(self.track_id)):
            x1, y1, x2, y2 = (float(v) for v in self.box[i])
            vx, vy = (float(v) for v in self.velocity[i])
            yield Track(
                int(self.track_id[i]),
                int(self.class_id[i]),
                float(self.score[i]),
                (x1, y1, x2, y2),
                (vx, vy),
                float(self.age_s[i]),
                int(self.hits[i]),
                int(self.first_seen_ns[i]),
                str(self.state[i]),
            )


@runtime_checkable
class Tracker(Protocol):
    def update(
        self, boxes: np.ndarray, scores: np.ndarray, class_ids: np.ndarray | None = None, stamp_ns: int = 0
    ) -> TrackerOutput:
        """One frame's detections (x1y1x2y2, score, class) taken at ``stamp_ns``."""

    def flush(self) -> TrackerOutput:
        """End of stream: every track ends."""

    def reset(self) -> None:
        """Forget every track and start ids from 1 again (a new stream)."""

    def to_state(self) -> dict:
        """Everything ``update`` depends on, as builtins."""

    @classmethod
    def from_state(cls, state: dict) -> Tracker:
        """A tracker that continues exactly where the one that wrote ``state`` was."""


def pack_array(a: np.ndarray) -> dict:
    """A numpy array as builtins; float64 survives exactly (a Python float is one)."""
    return {"dtype": a.dtype.str, "shape": list(a.shape), "data": a.ravel().tolist()}


def unpack_array(d: dict) -> np.ndarray:
    return np.array(d["data"], dtype=np.dtype(d["dtype"])).reshape(d["shape"])


def check_state(state: dict, kind: str, version: int) -> None:
    """Refuse a state written by another core or another layout, with a clear message."""
    if not isinstance(state, dict) or state.get("kind") != kind:
        raise ValueError(f"not a {kind} state")
    if state.get("version") != version:
        raise ValueError(f"{kind} state version {state.get('version')!r}, this code reads {version}")
