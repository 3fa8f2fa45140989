"""The tracker's durability in lossless flow: the state restored at start, the checkpoints, the
event journal, and the Acks that tell each camera which frames it may forget. No Zenoh.

``Checkpointer`` owns the two state files (durability.py; none without a state folder) and says
loudly what it found in them. ``AckSender`` makes each camera's Ack from the shared state and
hands it to a send function (the service's Zenoh publisher).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, MutableMapping

import msgspec

from services.tracker import object_state
from services.tracker.camera_state import CameraState, TrackerState
from services.tracker.durability import CheckpointFile, EventJournal, Loaded, TrackerCheckpoint
from services.tracker.history import EventHistory
from services.tracker.reorder import Reorderer
from services.tracker.spatial import Spatial
from shared import messages as m

AppliedBelow = Callable[[str, CameraState], "int | None"]
"""(camera id, camera) -> the seq below which every frame of the camera is tracked (None: none)."""


def _released_below(camera_id: str, cam: CameraState) -> int | None:
    """Every frame its reorderer released is tracked (no media-time order in between)."""
    return cam.reorder.next_seq


_RESTORE_ERRORS = (KeyError, TypeError, ValueError, IndexError, AttributeError, msgspec.ValidationError)
"""What a checkpoint that passed its checksum but not its meaning raises while it is restored."""


class Checkpointer:
    """Restores the tracker's state, saves it, and journals each event before it goes out.

    Args:
        checkpoint: the checkpoint file (None: no state folder, nothing is kept).
        journal: the event journal (None with it).
        new_reorderer: a fresh reorderer for a restored camera.
        log: where what was found is said (errors for files set aside).
        counters, info: the service's Status dicts (``rejected.state.<file>``, ``checkpoint``).
        interval_s: checkpoint at most this often.
        applied_below: a camera's seq below which every frame is tracked (cameras.py: frames
            waiting for the media-time order are not).
    """

    def __init__(
        self,
        checkpoint: CheckpointFile | None,
        journal: EventJournal | None,
        new_reorderer: Callable[[], Reorderer],
        log: logging.Logger,
        counters: MutableMapping[str, int],
        info: MutableMapping[str, str],
        interval_s: float = 0.5,
        applied_below: AppliedBelow = _released_below,
    ):
        self.file = checkpoint
        self.journal_file = journal
        self.new_reorderer = new_reorderer
        self.log = log
        self.counters = counters
        self.info = info
        self.interval_s = interval_s
        self.applied_below = applied_below
        self.last_saved = 0.0
        self.restart_note = ""
        """After a checkpoint set aside: the note, until the first frame names where counts restart."""

    @property
    def durable(self) -> bool:
        """True with a state folder: only a checkpoint retires frames."""
        return self.file is not None

    # -- start ---------------------------------------------------------------------------------
    def restore(self, state: TrackerState, history: EventHistory) -> None:
        """Fill ``state`` and ``history`` from the checkpoint and its journal (nothing where there
        are none). A file that cannot be trusted was set aside by its reader: said loudly."""
        saved = self.file.load() if self.file else Loaded()
        journal = self.journal_file.load() if self.journal_file else Loaded([])
        if saved.value is not None:
            saved = self._apply(saved, state)
        history.extend(sorted(journal.value, key=lambda e: e.event_id))
        self._report(saved, journal, len(state.cameras), state.event_id)

    def _apply(self, saved: Loaded, state: TrackerState) -> Loaded:
        """Restore ``saved.value`` into ``state``; a content that does not restore is set aside."""
        value: TrackerCheckpoint = saved.value
        try:
            cameras = {cid: CameraState.from_state(st, self.new_reorderer()) for cid, st in value.cameras.items()}
            spatial = object_state.from_data(value.spatial) if value.spatial is not None else None
            if spatial is not None and not isinstance(spatial, Spatial):
                raise ValueError(f"3D state is a {type(spatial).__name__}")
            if value.zones is not None and state.zones is not None:
                state.zones.restore(value.zones)
        except _RESTORE_ERRORS as exc:
            assert self.file is not None
            return self.file.set_aside(f"invalid {type(exc).__name__} {exc}"[:80])
        state.run_id, state.event_id = value.run_id, value.event_id
        state.cameras.update(cameras)
        if spatial is not None:
            state.spatial = spatial
        return saved

    def _report(self, saved: Loaded, journal: Loaded, cameras: int, event_id: int) -> None:
        for what, loaded in (("checkpoint", saved), ("journal", journal)):
            if loaded.trouble:
                self.counters[f"rejected.state.{what}"] += 1
                self.log.error("tracker %s: %s; starting without it", what, loaded.note)
            elif loaded.note:
                self.log.warning("tracker %s: %s", what, loaded.note)
        notes = [n.note for n in (saved, journal) if n.note]
        if saved.trouble:  # the frame the counts restart at is known with the first detections
            self.restart_note = notes[0] + "; counts restarted"
            self.info["checkpoint"] = self.restart_note
        elif notes:
            self.info["checkpoint"] = "; ".join(notes)
        if saved.value is not None and self.file is not None:
            self.counters["restored_cameras"] = cameras
            self.log.info("restored %d cameras from %s (next event %d)", cameras, self.file.path, event_id)

    def note_first_frame(self, seq: int) -> None:
        """After a checkpoint that was set aside: the frame the fresh counts start at."""
        if self.restart_note:
            self.info["checkpoint"] = f"{self.restart_note} at frame {seq}"
            self.log.error("tracker checkpoint: %s", self.info["checkpoint"])
            self.restart_note = ""

    # -- while running -------------------------------------------------------------------------
    def due(self, state: TrackerState, now: float) -> bool:
        return state.dirty and now - self.last_saved >= self.interval_s

    def save(self, state: TrackerState, history: EventHistory, now: float) -> None:
        """Save every camera's state; only then may the cameras forget the frames it covers.
        ``StateDiskError`` if the state folder refuses it."""
        if self.file is not None:
            self.file.save(
                TrackerCheckpoint(
                    run_id=state.run_id,
                    event_id=state.event_id,
                    cameras={cid: cam.to_state(self.applied_below(cid, cam)) for cid, cam in state.cameras.items()},
                    spatial=object_state.to_data(state.spatial) if state.spatial.motion else None,
                    zones=state.zones.to_state() if state.zones is not None else None,
                )
            )
        for cid, cam in state.cameras.items():
            cam.saved_below = self.applied_below(cid, cam) or 0
            cam.saved_flushed = cam.flushed
        if self.journal_file is not None:
            self.journal_file.rotate(history.snapshot())
        state.dirty = False
        self.last_saved = now
        self.counters["checkpoints"] += 1

    def journal(self, event: m.TrackEvent) -> None:
        """Keep ``event`` before it is published (``StateDiskError`` if the folder refuses it)."""
        if self.journal_file is not None:
            self.journal_file.append(event)

    def close(self) -> None:
        if self.journal_file is not None:
            self.journal_file.close()


class AckSender:
    """Each camera's Ack: what the tracker applied, and (durably) what it checkpointed.

    Args:
        state: the shared tracker state.
        process_run: new on every start, unlike the run id: tells the camera that a checkpoint
            was restored.
        durable: frames retire at the checkpoint's watermark (else at what was applied).
        send: ``send(camera_id, ack)`` puts it on the wire.
        applied_below: as the Checkpointer's.
    """

    def __init__(
        self,
        state: TrackerState,
        process_run: str,
        durable: bool,
        send: Callable[[str, m.Ack], None],
        applied_below: AppliedBelow = _released_below,
    ) -> None:
        self.applied_below = applied_below
        self.state = state
        self.process_run = process_run
        self.durable = durable
        self.send = send

    def ack(self, camera_id: str, cam: CameraState) -> m.Ack:
        applied = self.applied_below(camera_id, cam) or 0
        cam.received = {s for s in cam.received if s >= applied}  # what a skipped gap left behind
        return m.Ack(
            camera_id=camera_id,
            stream=cam.stream,
            tracker_run=self.process_run,
            retired_below=cam.saved_below if self.durable else applied,
            applied_below=applied,
            ended=cam.saved_flushed if self.durable else cam.flushed,
            held=sorted(cam.received)[: m.MAX_ACK_HELD],
        )

    def send_all(self) -> None:
        for camera_id, cam in self.state.cameras.items():
            if cam.stream:
                self.send(camera_id, self.ack(camera_id, cam))
