"""The tracker's durable state: a checkpoint of every camera's tracks, and a journal of events.

A restarted tracker reloads the checkpoint and asks for the frames after it again (its Ack names
the watermark), so no frame is tracked twice into the state and none is missed. What it
publishes again while it catches up carries the same seqs and event ids as before, and
consumers drop those duplicates. The journal keeps every published event, thumbnails included,
so the history queryable (how a restarted monitor rebuilds its counts) survives restarts too.
"""

from __future__ import annotations

from pathlib import Path

import msgspec

from shared import checkpoint
from shared import messages as m

JOURNAL_MAX_BYTES = 64 * 1024 * 1024
"""The journal starts again (keeping the history held in memory) past this size."""


class Durability:
    """Checkpoint and journal files of one tracker instance in ``state_dir`` ('' for none)."""

    def __init__(self, state_dir: str, instance: str):
        self.enabled = bool(state_dir)
        folder = Path(state_dir) if state_dir else Path(".")
        self.checkpoint_path = folder / f"tracker-{instance}.state"
        self.journal_path = folder / f"tracker-{instance}.events"
        self._journal = None
        self._encoder = msgspec.msgpack.Encoder()

    def load(self) -> tuple[dict | None, list[m.TrackEvent]]:
        """The last checkpoint and the journalled events (each event id once, latest kept)."""
        if not self.enabled:
            return None, []
        state = checkpoint.load(self.checkpoint_path)
        events: dict[tuple[str, int], m.TrackEvent] = {}
        try:
            data = self.journal_path.read_bytes()
        except OSError:
            data = b""
        decoder = msgspec.msgpack.Decoder(m.TrackEvent)
        offset = 0
        while offset + 4 <= len(data):
            size = int.from_bytes(data[offset : offset + 4], "little")
            chunk = data[offset + 4 : offset + 4 + size]
            if len(chunk) < size:  # the write that a kill cut short
                break
            try:
                event = decoder.decode(chunk)
                events[(event.tracker, event.event_id)] = event
            except (msgspec.DecodeError, msgspec.ValidationError):
                break
            offset += 4 + size
        return (state if isinstance(state, dict) else None), list(events.values())

    def save(self, state: dict) -> None:
        """Replace the checkpoint with ``state`` atomically; nothing where durability is off."""
        if self.enabled:
            checkpoint.save(self.checkpoint_path, state)

    def journal(self, event: m.TrackEvent) -> None:
        """Append ``event`` to the journal and flush it; a kill loses at most a torn last record,
        which ``load`` skips. Nothing where durability is off."""
        if not self.enabled:
            return
        if self._journal is None:
            self.checkpoint_path.parent.mkdir(parents=True, exist_ok=True)
            self._journal = open(self.journal_path, "ab")
        payload = self._encoder.encode(event)
        # One write per record: a kill leaves at most the last one short, which load() skips.
        self._journal.write(len(payload).to_bytes(4, "little") + payload)
        self._journal.flush()

    def rotate(self, history: list[m.TrackEvent]) -> None:
        """Rewrite the journal with ``history`` only, once it has grown past its limit."""
        if not self.enabled or self._journal is None or self._journal.tell() < JOURNAL_MAX_BYTES:
            return
        self._journal.close()
        self._journal = None
        self.journal_path.unlink(missing_ok=True)
        for event in history:
            self.journal(event)

    def close(self) -> None:
        """Close the journal (a later ``journal`` opens it again)."""
        if self._journal is not None:
            self._journal.close()
            self._journal = None
