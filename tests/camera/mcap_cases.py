"""Generated MCAP recordings of ROS 2 images for the recording source's boundary: which frames
each must replay and which records it must refuse, known by construction."""

from __future__ import annotations

import collections
from dataclasses import dataclass, field
from pathlib import Path

from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from shared import rosmsg
from tests.camera.cdr_cases import extreme, tiny
from tests.ros2.stand_in import image_payload

TOPIC = "/cam/image_raw"
BASE = 1_650_000_000_000_000_000
STEP = 100_000_000


@dataclass
class Built:
    path: Path
    replayed: list[int] = field(default_factory=list)
    """Header stamps of the frames the source must return, in order."""
    rejected: collections.Counter = field(default_factory=collections.Counter)
    """rejected.mcap.<reason> -> how many."""


def write(path: Path, records: list[tuple[int, bytes]], compression=CompressionType.NONE, chunk_size=1) -> None:
    """One ROS 2 Image channel; ``records`` (log time, CDR) in file order, each in its own chunk."""
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=chunk_size, compression=compression)
        w.start("ros2", "test")
        schema = w.register_schema(rosmsg.IMAGE, "ros2msg", rosmsg.msgdef(rosmsg.IMAGE).encode())
        channel = w.register_channel(TOPIC, "cdr", schema)
        for log_time, data in records:
            w.add_message(channel, log_time, data, log_time)
        w.finish()


def frame(k: int) -> bytes:
    return image_payload(tiny(8, 6), BASE + k * STEP)


def disordered(path: Path) -> Built:
    """Header stamps out of order and repeated, log times rising: frames 0 1 1 2 1 3 3 4 ->
    0 1 2 3 4 replayed, two duplicates and one out of order refused; then bad bytes and every
    extreme payload of cdr_cases (each with the reason it has there)."""
    built = Built(path)
    records, log = [], BASE
    for k in (0, 1, 1, 2, 1, 3, 3, 4):
        log += 1
        records.append((log, frame(k)))
    built.replayed = [BASE + k * STEP for k in range(5)]
    built.rejected.update({"rejected.mcap.duplicate": 2, "rejected.mcap.out_of_order": 1})
    for data, reason in [(b"\xde\xad\xbe\xef" * 8, "undecodable"), (b"", "undecodable")] + [
        (payload, reason) for _, payload, reason in extreme() if reason is not None
    ]:
        log += 1
        records.append((log, data))
        built.rejected[f"rejected.mcap.{reason}"] += 1
    log += 1
    records.append((log, frame(9)))  # and the frames after them still come
    built.replayed.append(BASE + 9 * STEP)
    write(path, records)
    return built


def chunk_offsets(path: Path) -> list[int]:
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    return sorted(c.chunk_start_offset for c in summary.chunk_indexes)


def bad_chunk(path: Path) -> Built:
    """Six frames, one chunk each; the third chunk's bytes damaged (its CRC no longer holds)."""
    write(path, [(BASE + k, frame(k)) for k in range(6)])
    offset = chunk_offsets(path)[2]
    raw = bytearray(path.read_bytes())
    for i in range(offset + 120, offset + 160):
        raw[i] ^= 0x5A
    path.write_bytes(bytes(raw))
    built = Built(path, [BASE + k * STEP for k in (0, 1, 3, 4, 5)])
    built.rejected["rejected.mcap.bad_chunk"] = 1
    return built


def cut_short(path: Path) -> Built:
    """A crash's file: no summary, cut in the middle of the fifth frame's chunk."""
    write(path, [(BASE + k, frame(k)) for k in range(6)])
    offset = chunk_offsets(path)[4]
    path.write_bytes(path.read_bytes()[: offset + 60])
    built = Built(path, [BASE + k * STEP for k in range(4)])
    built.rejected["rejected.mcap.truncated"] = 1
    return built
