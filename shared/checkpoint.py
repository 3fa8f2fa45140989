"""Durable state files: framed, versioned, checksummed, replaced atomically, never executed.

A state file is a fixed header and a payload::

    magic b"VMSTATE\\0" | format version (u16) | payload version (u16) | payload length (u64)
    | CRC-32 of the payload (u32) | payload (MessagePack, decoded by the owner into a typed Struct)

The payload is data only (msgspec MessagePack): whoever can write the state folder can make a
service start afresh, never run code in it. ``read`` tells a file that is missing (None) from
one that cannot be trusted (``StateFileError`` with a short reason: truncated, not a state file,
checksum mismatch); the owner then moves the bad file aside (``move_aside``, the reason in its
name) and says so loudly.

``write`` writes a temporary file in the same folder, fsyncs it, renames it over the old one and
fsyncs the folder: a reader sees the previous file or the new one, never half of one, even after
a power cut. A write that fails (a full or read-only disk) raises ``StateDiskError``, which a
service must treat as fatal: the state it promised to keep is not kept.
"""

from __future__ import annotations

import errno
import os
import re
import struct
import tempfile
import time
import zlib
from pathlib import Path

MAGIC = b"VMSTATE\0"
FORMAT_VERSION = 1
_HEADER = struct.Struct("<8sHHQI")
HEADER_SIZE = _HEADER.size


class StateFileError(Exception):
    """A state file that is there but cannot be trusted; ``reason`` is short and file-name safe."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


class StateDiskError(OSError):
    """The state folder cannot be written: full, read-only or gone. ``message`` is the team-wide
    phrase (``state folder full: <path>: <strerror>``) for ``info["error"]``."""

    def __init__(self, path: Path, exc: OSError):
        super().__init__(exc.errno, exc.strerror)
        self.path = Path(path)
        self.cause = exc
        full = exc.errno in (errno.ENOSPC, errno.EDQUOT)
        what = "full" if full else "unwritable"
        self.message = f"state folder {what}: {self.path}: {exc.strerror or exc}"

    def __str__(self) -> str:
        return self.message


def frame(payload: bytes, version: int) -> bytes:
    """``payload`` with the header that ``unframe`` checks."""
    return _HEADER.pack(MAGIC, FORMAT_VERSION, version, len(payload), zlib.crc32(payload)) + payload


def unframe(data: bytes) -> tuple[int, bytes]:
    """(payload version, payload) of a framed state; ``StateFileError`` if it cannot be trusted."""
    if len(data) < HEADER_SIZE:
        if MAGIC.startswith(data[: len(MAGIC)]) and data:
            raise StateFileError(f"truncated: {len(data)} of at least {HEADER_SIZE} bytes")
        raise StateFileError("not a state file")
    magic, fmt, version, size, crc = _HEADER.unpack_from(data)
    if magic != MAGIC:
        raise StateFileError("not a state file")
    if fmt != FORMAT_VERSION:
        raise StateFileError(f"unknown file format {fmt}")
    payload = data[HEADER_SIZE:]
    if len(payload) < size:
        raise StateFileError(f"truncated: {len(payload)} of {size} bytes")
    if len(payload) > size:
        raise StateFileError(f"{len(payload) - size} bytes after the end")
    if zlib.crc32(payload) != crc:
        raise StateFileError("checksum mismatch")
    return version, payload


def is_framed(data: bytes) -> bool:
    """True if ``data`` starts like a framed state (a file of an older, unframed layout does not)."""
    return data[: len(MAGIC)] == MAGIC


def read_bytes(path: Path) -> bytes | None:
    """The file's bytes, or None where there is none. An unreadable one is ``StateFileError``."""
    try:
        return Path(path).read_bytes()
    except FileNotFoundError:
        return None
    except IsADirectoryError:
        raise StateFileError("a folder, not a file") from None
    except OSError as exc:
        raise StateFileError(f"unreadable ({exc.strerror or exc})") from None


def read(path: Path) -> tuple[int, bytes] | None:
    """(version, payload) saved at ``path``; None if there is no file; ``StateFileError`` if it is
    damaged (the caller moves it aside and says so)."""
    data = read_bytes(path)
    return None if data is None else unframe(data)


def fsync_folder(folder: Path) -> None:
    """Make a rename or a new file in ``folder`` durable (a no-op where folders cannot be opened)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_atomic(path: Path, data: bytes) -> None:
    """Replace ``path`` with ``data``: temporary file, fsync, rename, fsync the folder.
    ``StateDiskError`` if the folder cannot take it (nothing half-written is left behind)."""
    path = Path(path)
    tmp: str | None = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        tmp = None
        fsync_folder(path.parent)
    except OSError as exc:
        raise StateDiskError(path.parent, exc) from exc
    finally:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)


def write(path: Path, payload: bytes, version: int) -> None:
    """Save ``payload`` (of layout ``version``) at ``path`` atomically, framed and checksummed."""
    write_atomic(path, frame(payload, version))


_UNSAFE = re.compile(r"[^A-Za-z0-9._-]+")


def move_aside(path: Path, reason: str) -> Path | None:
    """Rename a bad state file to ``<name>.bad-<reason>-<time>`` beside it, kept for a person to
    look at; the path it has now (None if it could not be moved: then it is removed, so that the
    next start does not meet it again)."""
    path = Path(path)
    slug = _UNSAFE.sub("-", reason).strip("-")[:60] or "bad"
    aside = path.with_name(f"{path.name}.bad-{slug}-{time.strftime('%Y%m%dT%H%M%S')}")
    try:
        os.replace(path, aside)
        return aside
    except OSError:
        try:
            path.unlink(missing_ok=True)
        except OSError:
            pass
        return None


def remove(path: Path) -> None:
    """Delete the state at ``path`` (there is nothing to resume)."""
    try:
        Path(path).unlink(missing_ok=True)
    except OSError as exc:
        raise StateDiskError(Path(path).parent, exc) from exc


def save(path: Path, state: object, version: int = 1) -> None:
    """Save ``state`` (builtins only) at ``path``: MessagePack, framed (see ``write``)."""
    import msgspec

    write(path, msgspec.msgpack.encode(state), version)


def load(path: Path) -> object | None:
    """The builtins saved at ``path`` by ``save`` (or by the older unframed layout), or None
    where there is none; ``StateFileError`` if it is damaged."""
    import msgspec

    data = read_bytes(path)
    if data is None:
        return None
    payload = unframe(data)[1] if is_framed(data) else data
    try:
        return msgspec.msgpack.decode(payload)
    except msgspec.DecodeError as exc:
        raise StateFileError(f"undecodable ({exc})") from None
