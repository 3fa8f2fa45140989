"""The tracker's state files: a checkpoint of every camera's tracks, and a journal of events.

A restarted tracker reloads the checkpoint and asks for the frames after it again (its Ack names
the watermark), so no frame is tracked twice into the state and none is missed. What it
publishes again while it catches up carries the same seqs and event ids as before, and
consumers drop those duplicates. The journal keeps every published event, thumbnails included,
so the history queryable (how a restarted monitor rebuilds its counts) survives restarts too.

Neither file can lie. The checkpoint is a framed, checksummed, versioned MessagePack file
(shared/checkpoint.py) decoded into ``TrackerCheckpoint``; the journal is a header and records
each with its length and CRC-32. A file that is damaged, or of a version this code does not
read, is moved aside with the reason in its name and reported in a ``Loaded.note`` that the
service logs as an error and shows in ``info["checkpoint"]``. Version 1 (the unframed layout
before this one) is migrated, unless it holds pickled 3D state, which is refused: it is never
unpickled. A write the state folder refuses raises ``StateDiskError``: the service must stop.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import msgspec

from shared import checkpoint
from shared import messages as m
from shared.checkpoint import StateDiskError, StateFileError

__all__ = ["CheckpointFile", "EventJournal", "Loaded", "StateDiskError", "TrackerCheckpoint", "state_paths"]

CHECKPOINT_VERSION = 2
"""1: unframed MessagePack dict, 3D state pickled; 2: framed ``TrackerCheckpoint``."""
JOURNAL_VERSION = 2
"""1: records of u32 length + event, no header; 2: header, records of length + CRC-32 + event."""
JOURNAL_MAGIC = b"VMJOURN\0"
_JOURNAL_HEADER = struct.Struct("<8sH")
_RECORD = struct.Struct("<II")  # payload length, CRC-32 of the payload
MAX_RECORD_BYTES = 2 * m.MAX_THUMBNAIL_BYTES
"""No event we write is larger (the thumbnail is capped well below this)."""
JOURNAL_MAX_BYTES = 64 * 1024 * 1024
"""The journal starts again (keeping the history held in memory) past this size."""


class TrackerCheckpoint(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    """Everything a restarted tracker carries on from (version 2)."""

    run_id: str
    event_id: int
    cameras: dict[str, dict[str, Any]]
    """Camera id -> ``CameraState.to_state()``."""
    spatial: Any = None
    """The 3D state as ``object_state.to_data`` wrote it (None: no 3D yet)."""
    zones: Any = None
    """The zones' state as ``TrackerZones.to_state`` wrote it (None: no zones declared)."""


@dataclass
class Loaded:
    """What was read back, and what a person must be told about it (``note``: '' when all is well)."""

    value: Any = None
    note: str = ""
    trouble: bool = False
    """The note is bad news (a file moved aside, a version refused): log it as an error."""
    migrated_from: int | None = None


def state_paths(state_dir: str, instance: str) -> tuple[Path, Path]:
    """The checkpoint and journal files of one tracker instance."""
    folder = Path(state_dir)
    return folder / f"tracker-{instance}.state", folder / f"tracker-{instance}.events"


def _set_aside(path: Path, reason: str, what: str) -> Loaded:
    aside = checkpoint.move_aside(path, reason)
    where = f"moved to {aside.name}" if aside else "removed"
    return Loaded(None, f"{what}{reason} ({where})", trouble=True)


class CheckpointFile:
    """The checkpoint file: ``load`` the last one, ``save`` a new one atomically."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self._encoder = msgspec.msgpack.Encoder()
        self._decoder = msgspec.msgpack.Decoder(TrackerCheckpoint)

    def load(self) -> Loaded:
        """The last ``TrackerCheckpoint`` (``value`` None where there is none or it was bad)."""
        try:
            data = checkpoint.read_bytes(self.path)
            if data is None:
                return Loaded()
            if not checkpoint.is_framed(data):
                return self._migrate_v1(data)
            version, payload = checkpoint.unframe(data)
            if version != CHECKPOINT_VERSION:
                reason = f"unknown version {version}"
                return _set_aside(self.path, reason, "") if version > CHECKPOINT_VERSION else self._refuse(reason)
            try:
                return Loaded(self._decoder.decode(payload))
            except (msgspec.DecodeError, msgspec.ValidationError) as exc:
                raise StateFileError(f"invalid ({exc})") from None
        except StateFileError as exc:
            return _set_aside(self.path, exc.reason, "corrupt: ")

    def _refuse(self, reason: str) -> Loaded:
        loaded = _set_aside(self.path, reason, "")
        loaded.note += ": this version cannot read it; finish that run with the version that wrote it, or start afresh"
        return loaded

    def _migrate_v1(self, data: bytes) -> Loaded:
        """The unframed layout before version 2: a MessagePack dict with the 3D state pickled."""
        try:
            old = msgspec.msgpack.decode(data)
        except msgspec.DecodeError:
            raise StateFileError("not a state file") from None
        if not isinstance(old, dict):
            raise StateFileError("not a state file")
        if "run_id" not in old or "cameras" not in old:
            raise StateFileError("older layout without a run id")
        if old.get("spatial"):  # pickled: never unpickled, whoever wrote the folder
            return self._refuse("unknown version 1 layout with pickled 3D state")
        try:
            value = msgspec.convert(
                {"run_id": old["run_id"], "event_id": old.get("event_id", 0), "cameras": old["cameras"]},
                TrackerCheckpoint,
            )
        except msgspec.ValidationError as exc:
            raise StateFileError(f"invalid version 1 ({exc})") from None
        return Loaded(value, "migrated from version 1", migrated_from=1)

    def save(self, state: TrackerCheckpoint) -> None:
        """Replace the checkpoint atomically; ``StateDiskError`` if the folder refuses it."""
        checkpoint.write(self.path, self._encoder.encode(state), CHECKPOINT_VERSION)

    def set_aside(self, reason: str) -> Loaded:
        """Move the checkpoint aside: its content did not restore (``reason``)."""
        return _set_aside(self.path, reason, "corrupt: ")


@dataclass
class _Parsed:
    events: dict[tuple[str, int], m.TrackEvent] = field(default_factory=dict)
    bad: str = ""
    torn: bool = False


class EventJournal:
    """The append-only journal of published events, one checksummed record each."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self._file: IO[bytes] | None = None
        self._encoder = msgspec.msgpack.Encoder()
        self._decoder = msgspec.msgpack.Decoder(m.TrackEvent)

    def load(self) -> Loaded:
        """The journalled events (``value``: a list, each event id once, latest kept). The file
        is then rewritten with exactly those: a torn last record (a kill) is gone, and an older
        version is migrated. A damaged journal keeps what came before the damage and is set aside."""
        try:
            data = checkpoint.read_bytes(self.path)
        except StateFileError as exc:
            return _set_aside(self.path, exc.reason, "journal corrupt: ")
        if not data:
            return Loaded([])
        if data.startswith(JOURNAL_MAGIC[:4]):
            loaded = self._load_current(data)
        else:
            parsed = self._parse(data, 0, checked=False)
            loaded = self._result(parsed, "journal ")
            if not parsed.bad:
                loaded.note, loaded.migrated_from = "journal migrated from version 1", 1
        if loaded.trouble:
            aside = checkpoint.move_aside(self.path, loaded.note.split(":")[-1].strip() or "bad")
            loaded.note += f" (moved to {aside.name if aside else 'nowhere: removed'})"
        self.rewrite(loaded.value)
        return loaded

    def _load_current(self, data: bytes) -> Loaded:
        if len(data) < _JOURNAL_HEADER.size:
            return Loaded([], "journal corrupt: truncated header", trouble=True)
        magic, version = _JOURNAL_HEADER.unpack_from(data)
        if magic != JOURNAL_MAGIC:
            return Loaded([], "journal corrupt: not a journal", trouble=True)
        if version != JOURNAL_VERSION:
            return Loaded([], f"journal of unknown version {version}", trouble=True)
        return self._result(self._parse(data, _JOURNAL_HEADER.size, checked=True), "journal ")

    def _result(self, parsed: _Parsed, what: str) -> Loaded:
        events = list(parsed.events.values())
        if parsed.bad:
            return Loaded(events, f"{what}corrupt after {len(events)} events: {parsed.bad}", trouble=True)
        return Loaded(events)

    def _parse(self, data: bytes, offset: int, checked: bool) -> _Parsed:
        """Records from ``offset``: with ``checked``, each is length + CRC-32 + event; without
        (version 1), length + event."""
        parsed = _Parsed()
        head = _RECORD.size if checked else 4
        while offset < len(data):
            if offset + head > len(data):
                parsed.torn = True
                break
            size = int.from_bytes(data[offset : offset + 4], "little")
            if size > MAX_RECORD_BYTES:  # no event is that large: not a record we wrote
                parsed.bad = f"impossible record length {size} at byte {offset}"
                break
            chunk = data[offset + head : offset + head + size]
            if len(chunk) < size:  # the write that a kill cut short
                parsed.torn = True
                break
            if checked and zlib.crc32(chunk) != _RECORD.unpack_from(data, offset)[1]:
                parsed.bad = f"checksum mismatch at byte {offset}"
                break
            try:
                event = self._decoder.decode(chunk)
            except (msgspec.DecodeError, msgspec.ValidationError):
                parsed.bad = f"undecodable record at byte {offset}"
                break
            parsed.events[(event.tracker, event.event_id)] = event
            offset += head + size
        return parsed

    def _record(self, event: m.TrackEvent) -> bytes:
        payload = self._encoder.encode(event)
        return _RECORD.pack(len(payload), zlib.crc32(payload)) + payload

    def rewrite(self, events: list[m.TrackEvent]) -> None:
        """Replace the journal with ``events`` only, atomically (``StateDiskError`` if refused)."""
        self.close()
        body = b"".join(self._record(e) for e in events)
        checkpoint.write_atomic(self.path, _JOURNAL_HEADER.pack(JOURNAL_MAGIC, JOURNAL_VERSION) + body)

    def append(self, event: m.TrackEvent) -> None:
        """Append ``event`` and flush it: a kill loses at most a torn last record, which ``load``
        drops. ``StateDiskError`` if the folder refuses the write (a full disk)."""
        try:
            if self._file is None:
                if not self.path.exists():
                    self.rewrite([])
                self._file = open(self.path, "ab")
            self._file.write(self._record(event))  # one write per record
            self._file.flush()
        except OSError as exc:
            if isinstance(exc, StateDiskError):
                raise
            self._drop_file()
            raise StateDiskError(self.path.parent, exc) from exc

    def rotate(self, history: list[m.TrackEvent]) -> None:
        """Rewrite the journal with ``history`` only, once it has grown past its limit."""
        if self._file is not None and self._file.tell() >= JOURNAL_MAX_BYTES:
            self.rewrite(history)

    def _drop_file(self) -> None:
        f, self._file = self._file, None
        if f is not None:
            try:
                f.close()
            except OSError:  # what it held could not be written: already reported
                pass

    def close(self) -> None:
        """Close the journal (a later ``append`` opens it again)."""
        if self._file is not None:
            f, self._file = self._file, None
            try:
                f.close()
            except OSError as exc:
                raise StateDiskError(self.path.parent, exc) from exc
