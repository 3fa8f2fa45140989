"""The tracker service's durability in lossless flow: the state restored at start, the
checkpoints, and the Acks that tell each camera which frames it may forget.

A mixin of TrackerService (service.py), which owns ``svc``, ``checkpoint_file`` and ``journal``
(durability.py; None without a state folder), ``restart_note``,
``cameras``, ``history`` (under ``history_lock``), ``spatial``, ``lossless``, ``process_run``
and ``ack_pubs``, and answers ``_reorderer``.
"""

from __future__ import annotations

import secrets

import msgspec

from services.tracker import object_state
from services.tracker.camera_state import CameraState
from services.tracker.durability import Loaded, TrackerCheckpoint
from services.tracker.spatial import Spatial
from shared import messages as m


class Checkpointing:
    """Restore, checkpoints and Acks (a mixin of TrackerService)."""

    def _restore(self) -> None:
        """The run, the event ids, the cameras and the history a checkpoint and its journal keep
        (a fresh run where there is none). A checkpoint or journal that cannot be trusted was
        moved aside by its reader: that is said loudly, in the log and in ``info["checkpoint"]``."""
        saved = self.checkpoint_file.load() if self.checkpoint_file else Loaded()
        journal = self.journal.load() if self.journal else Loaded([])
        restored: dict[str, CameraState] = {}
        spatial = None
        if saved.value is not None:
            try:
                restored = {
                    cid: CameraState.from_state(st, self._reorderer()) for cid, st in saved.value.cameras.items()
                }
                spatial = object_state.from_data(saved.value.spatial) if saved.value.spatial is not None else None
                if spatial is not None and not isinstance(spatial, Spatial):
                    raise ValueError(f"3D state is a {type(spatial).__name__}")
            except (KeyError, TypeError, ValueError, IndexError, AttributeError, msgspec.ValidationError) as exc:
                reason = f"invalid {type(exc).__name__} {exc}"[:80]
                saved, restored, spatial = self.checkpoint_file.set_aside(reason), {}, None
        value = saved.value
        self.run_id = value.run_id if value else f"{self.svc.instance}#{secrets.token_hex(3)}"
        self.event_id = value.event_id if value else 0
        self.history.extend(sorted(journal.value, key=lambda e: e.event_id))
        self.cameras.update(restored)
        if spatial is not None:
            self.spatial = spatial
        self._report_restore(saved, journal)

    def _report_restore(self, saved: Loaded, journal: Loaded) -> None:
        for what, loaded in (("checkpoint", saved), ("journal", journal)):
            if loaded.trouble:
                self.svc.counters[f"rejected.state.{what}"] += 1
                self.svc.log.error("tracker %s: %s; starting without it", what, loaded.note)
            elif loaded.note:
                self.svc.log.warning("tracker %s: %s", what, loaded.note)
        notes = [n.note for n in (saved, journal) if n.note]
        if saved.trouble:  # the frame its counts restart at is known with the first detections
            self.restart_note = notes[0] + "; counts restarted"
            self.svc.info["checkpoint"] = self.restart_note
        elif notes:
            self.svc.info["checkpoint"] = "; ".join(notes)
        if saved.value is not None:
            self.svc.counters["restored_cameras"] = len(self.cameras)
            self.svc.log.info(
                "restored %d cameras from %s (next event %d)",
                len(self.cameras),
                self.checkpoint_file.path if self.checkpoint_file else "",
                self.event_id,
            )

    def _note_first_frame(self, seq: int) -> None:
        """After a checkpoint that was set aside: the frame the fresh counts start at."""
        if self.restart_note:
            self.svc.info["checkpoint"] = f"{self.restart_note} at frame {seq}"
            self.svc.log.error("tracker checkpoint: %s", self.svc.info["checkpoint"])
            self.restart_note = ""

    def _checkpoint(self, now: float) -> None:
        """Save every camera's state; only then may the cameras forget the frames it covers."""
        if self.checkpoint_file is not None:
            self.checkpoint_file.save(
                TrackerCheckpoint(
                    run_id=self.run_id,
                    event_id=self.event_id,
                    cameras={cid: st.to_state() for cid, st in self.cameras.items()},
                    spatial=object_state.to_data(self.spatial) if self.spatial.motion else None,
                )
            )
        for state in self.cameras.values():
            state.saved_below = state.reorder.next_seq or 0
            state.saved_flushed = state.flushed
        if self.journal is not None:
            with self.history_lock:
                history = list(self.history)
            self.journal.rotate(history)
        self.dirty = False
        self.last_checkpoint = now
        self.svc.counters["checkpoints"] += 1

    def _send_acks(self) -> None:
        if not self.lossless:
            return
        for camera_id, state in self.cameras.items():
            if not state.stream:
                continue
            applied = state.reorder.next_seq or 0
            durable = self.checkpoint_file is not None
            ack = m.Ack(
                camera_id=camera_id,
                stream=state.stream,
                tracker_run=self.process_run,
                retired_below=state.saved_below if durable else applied,
                applied_below=applied,
                ended=state.saved_flushed if durable else state.flushed,
            )
            pub = self.ack_pubs.get(camera_id)
            if pub is None:
                pub = self.ack_pubs[camera_id] = self.svc.publisher(self.svc.keys.ack(camera_id), m.Ack, express=True)
            with self.svc.guard("publish"):
                pub.put(m.encode(ack))
