"""The tracker service's durability in lossless flow: the state restored at start, the
checkpoints, and the Acks that tell each camera which frames it may forget.

A mixin of TrackerService (service.py), which owns ``svc``, ``durability`` (durability.py),
``cameras``, ``history`` (under ``history_lock``), ``spatial``, ``lossless``, ``process_run``
and ``ack_pubs``, and answers ``_reorderer``.
"""

from __future__ import annotations

import pickle
import secrets

import msgspec

from services.tracker.camera_state import CameraState
from shared import messages as m


class Checkpointing:
    """Restore, checkpoints and Acks (a mixin of TrackerService)."""

    def _restore(self) -> None:
        """The run, the event ids, the cameras and the history a checkpoint and its journal keep
        (a fresh run where there is none, or where it is unreadable)."""
        saved, journal = self.durability.load()
        try:
            restored = {
                cid: CameraState.from_state(st, self._reorderer())
                for cid, st in (saved or {}).get("cameras", {}).items()
            }
        except (KeyError, TypeError, ValueError, msgspec.ValidationError) as exc:
            # Written by another version: carrying on without it beats a restart loop.
            self.svc.log.error(
                "checkpoint %s unreadable (%r): starting without it", self.durability.checkpoint_path, exc
            )
            self.svc.counters["checkpoint_unreadable"] += 1
            saved, restored = None, {}
        self.run_id = saved["run_id"] if saved else f"{self.svc.instance}#{secrets.token_hex(3)}"
        self.event_id = saved["event_id"] if saved else 0
        self.history.extend(sorted(journal, key=lambda e: e.event_id))
        self.cameras.update(restored)
        if saved and saved.get("spatial"):
            self.spatial = pickle.loads(saved["spatial"])
        if saved:
            self.svc.counters["restored_cameras"] = len(self.cameras)
            self.svc.log.info(
                "restored %d cameras from %s (next event %d)",
                len(self.cameras),
                self.durability.checkpoint_path,
                self.event_id,
            )

    def _checkpoint(self, now: float) -> None:
        """Save every camera's state; only then may the cameras forget the frames it covers."""
        self.durability.save(
            {
                "run_id": self.run_id,
                "event_id": self.event_id,
                "cameras": {cid: st.to_state() for cid, st in self.cameras.items()},
                # The 3D and cross-camera state is a graph of our own objects:
                # pickled, into our own state folder, read back only by us.
                "spatial": pickle.dumps(self.spatial) if self.spatial.motion else b"",
            }
        )
        for state in self.cameras.values():
            state.saved_below = state.reorder.next_seq or 0
            state.saved_flushed = state.flushed
        with self.history_lock:
            history = list(self.history)
        self.durability.rotate(history)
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
            durable = self.durability.enabled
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
