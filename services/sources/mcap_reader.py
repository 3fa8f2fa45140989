"""Reading recordings: one ``.mcap`` file, a folder of split ``.mcap`` files, or a ``ros2 bag``
folder (``metadata.yaml``; MCAP or sqlite3, through rosbags' AnyReader).

A file that a crash cut short has no summary: it is read linearly up to its last complete
chunk, and ``Recording.truncated`` says so.

Bad bytes never end a reading with an exception: a chunk that does not read (bad CRC, bad
compression, an offset past the end, over ``MAX_CHUNK_BYTES``) is skipped and the next one read;
a message on a channel never declared is skipped; a record stream or bag that breaks off ends
there. Each is counted in ``rejects`` as ``rejected.mcap.<reason>`` (``bad_chunk``,
``too_large``, ``unknown_channel``, ``truncated``, ``bad_record``).
"""

from __future__ import annotations

import heapq
import io
import logging
from collections.abc import Generator, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, ChunkIndex, Message, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.summary import Summary

from services.sources.rejects import RejectCounter, Rejected
from shared.settings import UsageError

EDGE = "mcap"
MAX_CHUNK_BYTES = 1 << 30
"""A chunk declaring more (decompressed) is not read: a compression bomb, or bad bytes."""
log = logging.getLogger("visionmesh.recording")


class Entry(NamedTuple):
    topic: str
    schema: str
    """Schema (message type) name; "" for a schemaless channel."""
    encoding: str
    """Message encoding: cdr, msgpack, json..."""
    metadata: dict
    log_time: int
    data: bytes

    @classmethod
    def of(cls, channel: Channel, schema: Schema | None, message: Message) -> Entry:
        """The entry of an MCAP message on ``channel`` (``schema``: None for a schemaless one)."""
        return cls(
            channel.topic,
            schema.name if schema else "",
            channel.message_encoding,
            channel.metadata,
            message.log_time,
            message.data,
        )


@dataclass
class TopicInfo:
    schema: str
    encoding: str
    metadata: dict = field(default_factory=dict)
    count: int = 0


def is_recording(path: Path) -> bool:
    """What ``open_source`` and ``detect`` hand to us: an .mcap file or a ros2 bag folder."""
    return (path.is_file() and path.suffix == ".mcap") or (
        path.is_dir() and ((path / "metadata.yaml").is_file() or any(path.glob("*.mcap")))
    )


def _serialization(connection) -> str:
    """A bag connection's message encoding: ``cdr`` in ROS 2 bags; a ROS 1 bag has no such field."""
    return getattr(connection.ext, "serialization_format", "ros1")


def _split_index(path: Path) -> tuple[int, str]:
    stem = path.stem.rpartition("_")[2]
    return (int(stem), path.name) if stem.isdigit() else (-1, path.name)


class Recording:
    def __init__(self, path: str | Path):
        self.path = Path(path).expanduser()
        self.truncated = False
        self.span_ns = 0
        """From the first message to the last (all topics)."""
        self.rejects = RejectCounter(log)
        self.bag = self.path.is_dir() and (self.path / "metadata.yaml").is_file()
        if self.bag:
            self.files: list[Path] = []
        elif self.path.is_dir():
            self.files = sorted(self.path.glob("*.mcap"), key=_split_index)
        else:
            self.files = [self.path]
        if not self.bag and not self.files:
            raise UsageError(f"no .mcap files in {self.path}")
        try:
            self.topics = self._bag_topics() if self.bag else self._mcap_topics()
        except UsageError:
            raise
        except Exception as exc:  # noqa: BLE001  rosbags and mcap raise many types: one line
            raise UsageError(f"cannot read recording {self.path}: {exc}") from None

    # -- topics ------------------------------------------------------------------------------
    def _bag_topics(self) -> dict[str, TopicInfo]:
        from rosbags.highlevel import AnyReader

        with AnyReader([self.path]) as reader:
            self.span_ns = reader.duration
            return {c.topic: TopicInfo(c.msgtype, _serialization(c), {}, c.msgcount) for c in reader.connections}

    def _mcap_topics(self) -> dict[str, TopicInfo]:
        topics: dict[str, TopicInfo] = {}
        first, last = None, None
        for path in self.files:
            with open(path, "rb") as f:
                summary = self._summary(f)
                if summary is not None and summary.statistics is not None:
                    for cid, ch in summary.channels.items():
                        schema = summary.schemas.get(ch.schema_id)
                        info = topics.setdefault(
                            ch.topic, TopicInfo(schema.name if schema else "", ch.message_encoding, dict(ch.metadata))
                        )
                        info.count += summary.statistics.channel_message_counts.get(cid, 0)
                    if summary.statistics.message_count:
                        stats = summary.statistics
                        first = min(first or stats.message_start_time, stats.message_start_time)
                        last = max(last or 0, stats.message_end_time)
                    continue
                self.truncated |= summary is None
                for entry in self._stream(f, count=False):  # no summary (or no statistics): count what is readable
                    info = topics.setdefault(entry.topic, TopicInfo(entry.schema, entry.encoding, entry.metadata))
                    info.count += 1
                    first = min(first or entry.log_time, entry.log_time)
                    last = max(last or 0, entry.log_time)
        self.span_ns = (last - first) if first is not None and last is not None else 0
        return topics

    @staticmethod
    def _summary(f):
        try:
            return make_reader(f).get_summary()
        except (McapError, EOFError, OSError, ValueError):
            return None

    # -- messages ----------------------------------------------------------------------------
    def _reject(self, reason: str, detail: str) -> None:
        self.rejects.add(Rejected(EDGE, reason, f"{self.path}: {detail}"))

    def messages(self, topics: Iterable[str] | None = None) -> Generator[Entry, None, None]:
        """The messages of ``topics`` (default: all), in log-time order within each file."""
        wanted = None if topics is None else set(topics)
        if self.bag:
            yield from self._bag_messages(wanted)
            return
        for path in self.files:
            with open(path, "rb") as f:
                summary = self._summary(f)
                if summary is None or not summary.chunk_indexes:
                    yield from self._stream(f, wanted)
                else:
                    yield from self._chunked(f, summary, wanted)

    def _chunked(self, f, summary: Summary, wanted) -> Iterator[Entry]:
        """In log-time order, as mcap's reader does it (chunks by their first time, then their
        messages, through one heap), but a chunk that does not read is counted and skipped."""
        heap: list[tuple[int, int, int, ChunkIndex | Message]] = []
        order = 0
        for index in summary.chunk_indexes:
            heap.append((index.message_start_time, 0, order, index))
            order += 1
        heapq.heapify(heap)
        while heap:
            _, _, _, item = heapq.heappop(heap)
            if isinstance(item, Message):
                channel = summary.channels[item.channel_id]
                yield Entry.of(channel, summary.schemas.get(channel.schema_id), item)
                continue
            for msg in self._chunk_messages(f, item, summary, wanted):
                heapq.heappush(heap, (msg.log_time, 1, order, msg))
                order += 1

    def _chunk_messages(self, f, index: ChunkIndex, summary: Summary, wanted) -> list[Message]:
        if index.uncompressed_size > MAX_CHUNK_BYTES:
            self._reject("too_large", f"chunk at {index.chunk_start_offset}: {index.uncompressed_size} bytes")
            return []
        try:
            f.seek(index.chunk_start_offset + 1 + 8)  # past the record's opcode and length
            records = breakup_chunk(Chunk.read(ReadDataStream(f)), validate_crc=True)
        except Exception as exc:  # noqa: BLE001  mcap, lz4 and zstd raise many types on bad bytes
            self._reject("bad_chunk", f"chunk at {index.chunk_start_offset}: {exc!r}"[:300])
            return []
        out = []
        for record in records:
            if not isinstance(record, Message):
                continue
            channel = summary.channels.get(record.channel_id)
            if channel is None:
                self._reject("unknown_channel", f"message on channel {record.channel_id}, never declared")
            elif wanted is None or channel.topic in wanted:
                out.append(record)
        return out

    def _bag_messages(self, wanted) -> Iterator[Entry]:
        from rosbags.highlevel import AnyReader

        try:
            with AnyReader([self.path]) as reader:
                conns = [c for c in reader.connections if wanted is None or c.topic in wanted]
                for conn, stamp, raw in reader.messages(connections=conns):
                    yield Entry(conn.topic, conn.msgtype, _serialization(conn), {}, stamp, bytes(raw))
        except Exception as exc:  # noqa: BLE001  rosbags and its storage plugins raise many types
            self._reject("bad_record", f"the bag breaks off: {exc!r}"[:300])

    def _stream(self, f, wanted=None, count: bool = True) -> Iterator[Entry]:
        """Records in file order up to the first incomplete one (a crash's last chunk);
        ``count``: what is skipped is counted (not while only the topics are listed)."""
        f.seek(0)
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        try:
            for record in StreamReader(io.BufferedReader(f) if not hasattr(f, "peek") else f).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message):
                    ch = channels.get(record.channel_id)
                    if ch is None:
                        if count:
                            self._reject("unknown_channel", f"message on channel {record.channel_id}, never declared")
                    elif wanted is None or ch.topic in wanted:
                        yield Entry.of(ch, schemas.get(ch.schema_id), record)
        except Exception as exc:  # noqa: BLE001  (a cut-off record: EOF, a bogus length, a bad chunk)
            self.truncated = True
            if count:
                self._reject("truncated", f"records end at a bad or cut-off one: {exc!r}"[:300])
