"""Clips per event, as Frigate keeps them: a clip per track (its ``new`` to its ``end``) and per
zone event, each with a pre-roll and a post-roll in seconds. Pure, no Zenoh: the recorder's
worker hands it every message it receives (``handle``).

Time is media time, the stamps the camera gave its frames (``stamp_ns``, as the events carry
them), so a clip holds exactly the camera's messages stamped from ``pre_roll_s`` before its
event to ``post_roll_s`` after it: its frames, detections, tracks and events. To have the pre-roll
at hand when an event arrives (after its frame: it went through the detector and tracker), each
camera's last ``pre_roll_s + LATE_S`` seconds of messages are kept, at most ``buffer_bytes``.

A clip is finished once its camera's messages are stamped ``LATE_S`` past its end (what was
late has come by then), when its camera has been silent for ``IDLE_S`` seconds, or when the
recorder stops; then it goes into the folder's index (clip_index.py), which keeps the budget.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import msgspec

from services.recorder.clip_files import ClipFile
from services.recorder.clip_index import ClipFolder, ClipRecord, track_clip, zone_clip
from shared import messages as m

LATE_S = 2.0
"""Media seconds a camera's messages may lag its newest frame (tracks after their frame)."""
IDLE_S = 5.0
"""Wall seconds of silence after which a camera's clips are finished with what they have."""
MAX_TRACK_S = 600.0
"""A track's clip with no ``end`` yet is finished after this many media seconds."""
CLIP_STREAMS = frozenset({"frame", "depth", "detections", "tracks", "events", "zones"})
"""The camera streams a clip holds (its latest camera_info is written first, whatever its stamp)."""
TRACK_EVENT = m.TrackEvent.wire_encoding()
ZONE_EVENT = m.ZoneEvent.wire_encoding()
FRAME = m.Frame.wire_encoding()


class _Stamped(msgspec.Struct):
    """What every camera message has: read without decoding the rest (pixels are skipped)."""

    stamp_ns: int = -1


_STAMPED = msgspec.msgpack.Decoder(_Stamped)


@dataclass(slots=True)
class Item:
    key: str
    encoding: str
    payload: bytes
    recv_ns: int
    stamp_ns: int


@dataclass
class OpenClip:
    record: ClipRecord
    file: ClipFile
    end_ns: int | None
    """None: a track that has not ended yet."""
    written: set[int] = field(default_factory=set)


class ClipMaker:
    """Opens, fills and finishes the clips. ``open_file(path)`` makes a clip's file (MCAP or
    MP4); ``counters``: the recorder's Status counters (``clips_refused``, ``clip_errors``,
    ``clip_buffer_trimmed``; the folder counts ``clips_written``, ``clips_deleted``)."""

    def __init__(
        self,
        folder: ClipFolder,
        open_file: Callable[[Path], ClipFile],
        fmt: str,
        pre_roll_s: float,
        post_roll_s: float,
        counters: dict,
        max_open: int = 64,
        buffer_bytes: int = 512 * 2**20,
    ):
        self.folder, self.open_file, self.fmt = folder, open_file, fmt
        self.pre_ns, self.post_ns = int(pre_roll_s * 1e9), int(post_roll_s * 1e9)
        self.counters, self.max_open, self.buffer_bytes = counters, max_open, buffer_bytes
        self.buffers: dict[str, deque[Item]] = {}
        self.buffered_bytes: dict[str, int] = {}
        self.camera_info: dict[str, Item] = {}
        self.newest: dict[str, int] = {}
        self.heard: dict[str, float] = {}
        self.open: dict[str, OpenClip] = {}

    def _count(self, name: str) -> None:
        self.counters[name] = self.counters.get(name, 0) + 1

    # -- input ---------------------------------------------------------------------------------
    def handle(self, key: str, encoding: str, payload: bytes, recv_ns: int) -> None:
        """One received message: buffered, written to its camera's open clips, and, if it is an
        event, the start or end of a clip."""
        parts = key.split("/")
        if len(parts) != 3:
            return  # not a camera stream (Status, liveliness...)
        camera, stream = parts[1], parts[2]
        if stream == "camera_info":
            self.camera_info[camera] = Item(key, encoding, payload, recv_ns, 0)
            return
        if stream not in CLIP_STREAMS:
            return
        try:
            stamp = _STAMPED.decode(payload).stamp_ns
        except (msgspec.DecodeError, msgspec.ValidationError):
            return  # the recording counts what it cannot read; a clip just lacks it
        item = Item(key, encoding, payload, recv_ns, stamp)
        self.heard[camera] = time.monotonic()
        self.newest[camera] = max(self.newest.get(camera, stamp), stamp)
        self._buffer(camera, item)
        for name, clip in list(self.open.items()):
            if clip.record.camera_id == camera:
                self._write(name, clip, item)
        try:
            if encoding == TRACK_EVENT:
                self._on_track_event(m.decode(payload, m.TrackEvent, encoding))
            elif encoding == ZONE_EVENT:
                self._on_zone_event(m.decode(payload, m.ZoneEvent, encoding))
        except m.DecodeError:
            self._count("rejected.zenoh.undecodable_event")
        self._finish_due(camera)

    def _buffer(self, camera: str, item: Item) -> None:
        buf = self.buffers.setdefault(camera, deque())
        buf.append(item)
        size = self.buffered_bytes.get(camera, 0) + len(item.payload)
        oldest = self.newest[camera] - self.pre_ns - int(LATE_S * 1e9)
        while buf and (buf[0].stamp_ns < oldest or size > self.buffer_bytes):
            if buf[0].stamp_ns >= oldest:
                self._count("clip_buffer_trimmed")  # the pre-roll is shorter than asked
            size -= len(buf.popleft().payload)
        self.buffered_bytes[camera] = size

    def _on_track_event(self, ev: m.TrackEvent) -> None:
        if ev.kind not in ("new", "end"):
            return
        name = track_clip(ev.camera_id, ev.tracker, ev.track_id, self.fmt)
        clip = self.open.get(name)
        if clip is None:
            record = ClipRecord(name, "track", ev.camera_id, ev.tracker, ev.track_id, ev.label,
                                start_ns=max(0, ev.first_seen_ns - self.pre_ns), end_ns=0)  # fmt: skip
            clip = self._start(record, None)
            if clip is None:
                return
        clip.record.event_ids.append(ev.event_id)
        if ev.kind == "end":
            clip.end_ns = ev.last_seen_ns + self.post_ns

    def _on_zone_event(self, ev: m.ZoneEvent) -> None:
        name = zone_clip(ev.camera_id, ev.tracker, ev.zone, ev.kind, ev.direction, ev.track_id, ev.seq, self.fmt)
        if name in self.open:
            return  # the same event again (a restarted tracker)
        record = ClipRecord(name, "zone", ev.camera_id, ev.tracker, ev.track_id, ev.label,
                            start_ns=max(0, ev.stamp_ns - self.pre_ns), end_ns=ev.stamp_ns + self.post_ns,
                            zone=ev.zone, zone_kind=ev.kind, direction=ev.direction, seq=ev.seq)  # fmt: skip
        self._start(record, record.end_ns)

    # -- clips ---------------------------------------------------------------------------------
    def _start(self, record: ClipRecord, end_ns: int | None) -> OpenClip | None:
        """Open a clip and write what the buffer holds of it (its pre-roll)."""
        if len(self.open) >= self.max_open:
            self._count("clips_refused")
            return None
        try:
            file = self.open_file(self.folder.path(record.file))
        except Exception:  # noqa: BLE001  foxglove and OpenCV raise their own errors
            self._count("clip_errors")
            return None
        clip = OpenClip(record, file, end_ns)
        self.open[record.file] = clip
        info = self.camera_info.get(record.camera_id)
        if info is not None:
            clip.file.write(info.key, info.encoding, info.payload, info.recv_ns)
        for item in self.buffers.get(record.camera_id, ()):
            self._write(record.file, clip, item)
        return clip

    def _write(self, name: str, clip: OpenClip, item: Item) -> None:
        end = clip.end_ns if clip.end_ns is not None else clip.record.start_ns + int(MAX_TRACK_S * 1e9)
        if not clip.record.start_ns <= item.stamp_ns <= end:
            return
        try:
            clip.file.write(item.key, item.encoding, item.payload, item.recv_ns)
        except Exception:  # noqa: BLE001  one bad message must not end the clip
            self._count("clip_errors")
            return
        if item.encoding == FRAME and item.stamp_ns not in clip.written:
            clip.written.add(item.stamp_ns)
            clip.record.frames += 1

    def _finish_due(self, camera: str) -> None:
        newest = self.newest.get(camera, 0)
        for name, clip in list(self.open.items()):
            if clip.record.camera_id != camera:
                continue
            end = clip.end_ns if clip.end_ns is not None else clip.record.start_ns + int(MAX_TRACK_S * 1e9)
            if newest > end + int(LATE_S * 1e9):
                self._finish(name, end)

    def _finish(self, name: str, end_ns: int) -> None:
        clip = self.open.pop(name)
        clip.record.end_ns = end_ns
        try:
            clip.file.close()
            clip.record.bytes = self.folder.path(name).stat().st_size
        except OSError:
            self._count("clip_errors")
        self.folder.add(clip.record)

    def idle(self) -> None:
        """Finish the clips of cameras silent for ``IDLE_S``, and keep the folder's age budget."""
        now = time.monotonic()
        for name, clip in list(self.open.items()):
            if now - self.heard.get(clip.record.camera_id, now) >= IDLE_S:
                self._finish(name, self._end_so_far(clip))
        self.folder.keep_budget()

    def _end_so_far(self, clip: OpenClip) -> int:
        newest = self.newest.get(clip.record.camera_id, clip.record.start_ns)
        return min(clip.end_ns, newest) if clip.end_ns is not None else newest

    def close(self) -> None:
        """The recorder stops: every open clip is finished with what it has."""
        for name, clip in list(self.open.items()):
            self._finish(name, self._end_so_far(clip))
