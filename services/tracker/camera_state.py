"""One camera's tracking state in the tracker service, its checkpointed form, and the state
the tracker's parts share."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import msgspec

from services.tracker.byte_tracker import ByteTracker
from services.tracker.events import EventBuilder, ObjectEvent
from services.tracker.reorder import Reorderer
from services.tracker.spatial import Spatial
from services.tracker.zone_events import TrackerZones


@dataclass
class CameraState:
    """All the tracker keeps of one camera, checkpointed as a whole (to_state/from_state)."""

    tracker: ByteTracker
    events: EventBuilder
    reorder: Reorderer
    labels: dict[int, str] = field(default_factory=dict)
    thumbs: dict[int, tuple[float, bytes]] = field(default_factory=dict)
    held: deque = field(default_factory=deque)  # (deadline, event): events not yet published
    stream: str = ""
    end_of_stream_seq: int | None = None
    last_activity: float = 0.0
    flushed: bool = False
    frames_tracked: int = 0
    """Frames of this stream applied: the authority on what was tracked."""
    saved_below: int = 0
    """The reorder watermark in the last checkpoint: the camera may forget frames below it."""
    saved_flushed: bool = False
    unique_before: dict[int, int] = field(default_factory=dict)
    """Unique objects per class of this camera's earlier runs."""
    received: set[int] = field(default_factory=set)
    """Seqs pushed to the reorderer and not yet applied (not checkpointed: a restart holds none).
    The Ack lists them, so that the camera can tell detections that went nowhere."""

    def to_state(self, applied_below: int | None = -1) -> dict:
        """The state as builtins only, for a checkpoint; ``from_state`` reads it back.
        ``applied_below``: the seq below which every frame is tracked (default: every frame the
        reorderer released), where a restored camera's reorderer carries on."""
        next_seq = self.reorder.next_seq if applied_below == -1 else applied_below
        return {
            "tracker": self.tracker.to_state(),
            "events": self.events.to_state(),
            "next_seq": next_seq,
            "thumbs": [[k, v[0], v[1]] for k, v in self.thumbs.items()],
            "held": [msgspec.to_builtins(ev) for _, ev in self.held],
            "stream": self.stream,
            "end_of_stream_seq": self.end_of_stream_seq,
            "flushed": self.flushed,
            "frames_tracked": self.frames_tracked,
            "unique_before": [[k, v] for k, v in self.unique_before.items()],
        }

    @classmethod
    def from_state(cls, state: dict, reorder: Reorderer) -> CameraState:
        """The camera state that ``to_state`` saved, carrying on with ``reorder`` (a fresh
        reorderer, set to the saved next seq)."""
        reorder.next_seq = state["next_seq"]
        held = deque((0.0, msgspec.convert(ev, ObjectEvent)) for ev in state["held"])
        events = EventBuilder.from_state(state["events"])
        cam = cls(
            tracker=ByteTracker.from_state(state["tracker"]),
            events=events,
            reorder=reorder,
            labels=events.labels,
            thumbs={int(k): (score, jpeg) for k, score, jpeg in state["thumbs"]},
            held=held,
            stream=state["stream"],
            end_of_stream_seq=state["end_of_stream_seq"],
            flushed=state["flushed"],
            frames_tracked=state["frames_tracked"],
            unique_before={int(k): v for k, v in state["unique_before"]},
        )
        cam.saved_below = state["next_seq"] or 0
        cam.saved_flushed = state["flushed"]
        return cam


@dataclass
class TrackerState:
    """What the tracker's parts share (cameras.py, publish.py, checkpoint.py): the run, the next
    event id, every camera, the 3D state and the zones (None: none declared); ``dirty`` once
    anything a checkpoint keeps changed."""

    run_id: str
    spatial: Spatial
    event_id: int = 0
    cameras: dict[str, CameraState] = field(default_factory=dict)
    dirty: bool = False
    zones: TrackerZones | None = None
