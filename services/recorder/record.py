"""``visionmesh record OUT.mcap [KEY ...]``: record a running pipeline to MCAP, like ``ros2 bag record``.

Every message under the key filters (default: everything under the prefix) goes through
``convert.Mirror`` into an MCAP file that foxglove-sdk writes chunk by chunk: Ctrl-C finishes a
valid file, and a crash loses at most the chunk being written (the ``mcap`` reader and ``mcap
recover`` read up to the last complete one). By default the file is a ROS 2 bag (profile ``ros2``,
every channel ``cdr`` with its ``ros2msg`` schema); ``--exact`` adds the messages exactly as
received, for ``visionmesh play`` and exact replays, and the file then has no profile.

``--split-size``/``--split-duration`` start a new file like ``ros2 bag record -b/-d``:
``OUT.mcap`` becomes ``OUT_0.mcap``, ``OUT_1.mcap``...; an OUT without ``.mcap`` is a folder
holding ``OUT_0.mcap``... and, once finished, the ``metadata.yaml`` that makes it a ``ros2 bag``
folder (``bag_metadata.py``; not with ``--exact``).

``--clips DIR`` also (or, without OUT, only) writes a clip per track and per zone event into DIR,
with pre- and post-roll, indexed and kept within a budget (clips.py, clip_index.py; docs/recording.md).

The recorder's Status info has ``output`` (the current file, absolute) and ``output_start_ns``
(the log time of its first message, else when it was opened): the monitor's events log points
each event into the recording with them (``services/monitor/events_log.py``).
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Annotated, Literal

import foxglove
import msgspec
import zenoh
from foxglove.mcap import MCAPCompression, MCAPWriteOptions, MCAPWriter
from msgspec import Meta

from services.recorder.bag_metadata import write_bag_metadata
from services.recorder.clip_files import ClipFile, McapClip, Mp4Clip
from services.recorder.clip_index import ClipFolder
from services.recorder.clips import ClipMaker
from services.recorder.convert import Images, Mirror, file_metadata
from services.recorder.tap import Tap
from shared import messages as m
from shared.service import Service, serve
from shared.settings import CommonSettings, UsageError, add_flags, load

FRAME_ENCODING = m.Frame.wire_encoding()
COMPRESSION = {"zstd": MCAPCompression.Zstd, "lz4": MCAPCompression.Lz4, "none": None}


class RecordSettings(CommonSettings, kw_only=True, forbid_unknown_fields=True):
    output: Annotated[str, Meta(description="the MCAP file to write (OUT.mcap), or a folder for split files")] = ""
    keys: Annotated[list[str], Meta(description="key expressions to record (default: <prefix>/**)")] = []  # noqa: RUF012
    duration: Annotated[float, Meta(description="stop after this many seconds (0: until Ctrl-C)", ge=0)] = 0.0
    max_size: Annotated[float, Meta(description="stop once the files hold this many MB (0: no limit)", ge=0)] = 0.0
    split_size: Annotated[float, Meta(description="start a new file at this many MB (0: never)", ge=0)] = 0.0
    split_duration: Annotated[float, Meta(description="start a new file after this many seconds (0: never)", ge=0)] = (
        0.0
    )
    images: Annotated[
        Images,
        Meta(
            description=(
                "frames as recorded: auto (lossless frames as they came, live ones JPEG-encoded once), raw (every"
                " frame as it came), jpeg (every frame JPEG), none (no frames, no depth)"
            )
        ),
    ] = "auto"
    exact: Annotated[
        bool,
        Meta(
            description=(
                "also keep every message exactly as received (for 'visionmesh play' and exact replays);"
                " the file is then no ROS 2 bag"
            )
        ),
    ] = False
    jpeg_quality: Annotated[int, Meta(description="JPEG quality for --images jpeg", ge=1, le=100)] = 90
    compression: Annotated[Literal["zstd", "lz4", "none"], Meta(description="MCAP chunk compression")] = "zstd"
    chunk_kb: Annotated[int, Meta(description="MCAP chunk size: what a crash can lose at most", ge=16)] = 1024
    queue: Annotated[
        int, Meta(description="messages waiting for the writer before new ones are dropped (counted)", ge=1)
    ] = 4096
    queue_mb: Annotated[
        float, Meta(description="MB of messages waiting for the writer before new ones are dropped (counted)", gt=0)
    ] = 512.0
    ros_distro: Annotated[
        Literal["humble", "jazzy", "kilted", "rolling"], Meta(description="ROS 2 message definitions")
    ] = "jazzy"
    overwrite: Annotated[bool, Meta(description="replace existing files")] = False
    clips: Annotated[
        str, Meta(description="also write a clip per track and per zone event into this folder (with clips.jsonl)")
    ] = ""
    pre_roll_s: Annotated[float, Meta(description="seconds of media time in a clip before its event", ge=0)] = 5.0
    post_roll_s: Annotated[float, Meta(description="seconds of media time in a clip after its event", ge=0)] = 5.0
    clip_format: Annotated[
        Literal["mcap", "mp4"], Meta(description="clips as MCAP (a ROS 2 bag, every message) or MP4 (the frames)")
    ] = "mcap"
    clip_fps: Annotated[float, Meta(description="frame rate of MP4 clips", gt=0, le=240)] = 15.0
    clips_max_mb: Annotated[
        float, Meta(description="keep the clips within this many MB, the oldest deleted first (0: no limit)", ge=0)
    ] = 1000.0
    clips_max_age_h: Annotated[float, Meta(description="delete clips older than this many hours (0: never)", ge=0)] = (
        0.0
    )


def split_paths(output: str, split: bool):
    """The file names, in order: OUT.mcap itself, OUT_0.mcap, OUT_1.mcap... or OUT/OUT_0.mcap..."""
    path = Path(output)
    if path.suffix == ".mcap" and not split:
        yield path
        return
    folder, stem = (path.parent, path.stem) if path.suffix == ".mcap" else (path, path.name)
    index = 0
    while True:
        yield folder / f"{stem}_{index}.mcap"
        index += 1


class SplitWriter:
    """The current MCAP file of a context, replaced by the next one at a size or age."""

    def __init__(self, ctx: foxglove.Context, s: RecordSettings):
        self.ctx, self.s = ctx, s
        self.options = MCAPWriteOptions(
            compression=COMPRESSION[s.compression],
            profile="" if s.exact else "ros2",
            chunk_size=s.chunk_kb * 1024,
            compression_threads=0,
        )
        self.names = split_paths(s.output, bool(s.split_size or s.split_duration))
        self.paths: list[Path] = []
        self.closed_bytes = 0
        self.writer: MCAPWriter | None = None
        self._open()

    def _open(self) -> None:
        path = next(self.names)
        if path.exists() and not self.s.overwrite:
            raise UsageError(f"{path} exists (--overwrite to replace it)")
        path.parent.mkdir(parents=True, exist_ok=True)
        try:
            writer = foxglove.open_mcap(path, allow_overwrite=True, context=self.ctx, writer_options=self.options)
        except Exception as exc:  # noqa: BLE001  foxglove raises its own error types
            raise UsageError(f"cannot write {path}: {exc}") from None
        self.writer = writer
        writer.write_metadata("visionmesh", file_metadata(self.s.prefix, self.s.exact))
        self.paths.append(path)
        self.opened = time.monotonic()
        self.start_ns = time.time_ns()
        self.started = False
        """Whether ``start_ns`` is the log time of the file's first message yet."""

    def current_bytes(self) -> int:
        try:
            return os.path.getsize(self.paths[-1])
        except OSError:
            return 0

    def total_bytes(self) -> int:
        return self.closed_bytes + self.current_bytes()

    def maybe_split(self) -> bool:
        s = self.s
        due = (s.split_size and self.current_bytes() >= s.split_size * 1e6) or (
            s.split_duration and time.monotonic() - self.opened >= s.split_duration
        )
        if due and self.writer is not None:
            self.writer.close()
            self.closed_bytes += self.current_bytes()
            self._open()
        return bool(due)

    def close(self) -> Path | None:
        """Finish the current file; a folder of files gets its ``metadata.yaml`` (returned)."""
        if self.writer is None:
            return None
        self.writer.close()
        self.writer = None
        folder = Path(self.s.output)
        if folder.suffix == ".mcap" or self.s.exact:
            return None
        return write_bag_metadata(folder, self.paths, self.s.ros_distro)


class Recorder:
    def __init__(self, session: zenoh.Session, s: RecordSettings):
        self.s = s
        self.ctx = foxglove.Context()
        if not s.output and not s.clips:
            raise UsageError("give OUT.mcap, --clips DIR, or both")
        # first: a bad OUT stops here, before any service
        self.files = SplitWriter(self.ctx, s) if s.output else None
        self.clips = make_clips(s, {}) if s.clips else None
        self.svc = Service(session, "tool", msgspec.structs.replace(s, instance=s.instance or f"record-{os.getpid()}"))
        if self.clips is not None:
            self.clips.counters = self.clips.folder.counters = self.svc.counters
            self.svc.info.update(clips=str(Path(s.clips).resolve()))
        self.mirror = Mirror(self.ctx, s.images, s.jpeg_quality, s.ros_distro, exact=s.exact)
        self._checked = time.monotonic()
        filters = s.keys or [f"{s.prefix}/**"]
        self.svc.info.update(keys=",".join(filters))
        self._announce_file()
        self._finished: int | None = None
        self.dropped_frames = 0
        """Of the dropped messages, frames: their seqs are gaps the recorder made itself."""
        self.tap = Tap(
            self.svc,
            filters,
            self._write,
            s.queue,
            idle=self._housekeeping,
            queue_bytes=int(s.queue_mb * 1e6),
            on_drop=self._on_drop,
        )

    def _on_drop(self, sample: zenoh.Sample) -> None:
        """Said at once and again while it goes on: a recording that drops is incomplete."""
        dropped = self.svc.counters["dropped"]
        if str(sample.encoding) == FRAME_ENCODING:
            self.dropped_frames += 1
        self.svc.info["dropped"] = f"{dropped} messages dropped: the writer's queue was full"
        self.svc.warn.warning(
            "dropped",
            f"DROPPING: the writer's queue is full ({self.s.queue} messages / {self.s.queue_mb:g} MB);"
            f" {dropped} messages dropped so far, the recording is incomplete",
        )

    def _announce_file(self) -> None:
        if self.files is None:
            return
        self.svc.info.update(output=str(self.files.paths[-1].resolve()), output_start_ns=str(self.files.start_ns))

    def _write(self, key: str, encoding: str, payload: bytes, recv_ns: int) -> None:
        if self.clips is not None:
            self.clips.handle(key, encoding, payload, recv_ns)
        if self.files is None:
            self.svc.counters["written"] += 1
            self._housekeeping()
            return
        if not self.files.started:
            self.files.start_ns, self.files.started = recv_ns, True
            self._announce_file()
        before = self.mirror.logged
        self.mirror.handle(key, encoding, payload, recv_ns)
        self.svc.counters["written"] += 1
        self.svc.counters["channel_messages"] += self.mirror.logged - before
        self.mirror.count_into(self.svc.counters)
        missed = max(0, self.mirror.missed - self.dropped_frames)  # lost before reaching us
        if missed != self.svc.counters.get("frames_missed", 0):
            self.svc.counters["frames_missed"] = missed
            self.svc.info["frames_missed"] = f"{missed} frames never arrived (seq gaps)"
        self._housekeeping()

    def _housekeeping(self) -> None:
        now = time.monotonic()
        if now - self._checked < 0.25:
            return
        self._checked = now
        if self.clips is not None:
            self.clips.idle()
        if self.files is None:
            return
        if self.files.maybe_split():
            self.svc.counters["files"] = len(self.files.paths)
            self._announce_file()
            self.svc.log.info("recording to %s", self.files.paths[-1])
        self.svc.gauges["mb"] = self.files.total_bytes() / 1e6

    def run(self) -> int:
        self.svc.ready()
        where = [str(self.files.paths[0])] if self.files is not None else []
        where += [f"clips in {self.s.clips}"] if self.s.clips else []
        self.svc.log.info("recording %s to %s", self.svc.info["keys"], ", ".join(where))
        started = time.monotonic()
        while not self.svc.stop_event.wait(0.2):
            if self.s.duration and time.monotonic() - started >= self.s.duration:
                break
            if self.s.max_size and self.svc.gauges.get("mb", 0.0) >= self.s.max_size:
                self.svc.log.info("reached --max-size %g MB", self.s.max_size)
                break
        return self.finish()

    def finish(self) -> int:
        """Write what is queued, finish the files, say what was lost: exit 1 if anything was."""
        if self._finished is not None:
            return self._finished
        self.tap.close()
        if self.clips is not None:
            self.clips.close()
        try:
            bag = self.files.close() if self.files is not None else None
            if bag is not None:
                self.svc.log.info("wrote %s", bag)
        except (OSError, ValueError) as exc:
            self.svc.log.warning("cannot write the bag folder's metadata.yaml: %s", exc)
        c = self.svc.counters
        files = ", ".join(map(str, self.files.paths if self.files is not None else [self.s.clips]))
        dropped, missed = c["dropped"], c.get("frames_missed", 0)
        if dropped or missed:
            self.svc.log.error(
                "recorded %d of %d messages to %s: %d DROPPED (writer queue full: raise --queue/--queue-mb),"
                " %d frames never arrived: the recording is incomplete",
                c["written"],
                c["received"],
                files,
                dropped,
                missed,
            )
            self._finished = 1
        else:
            self.svc.log.info("recorded %d messages (0 dropped) to %s", c["written"], files)
            self._finished = 0
        return self._finished

    def close(self) -> None:
        self.finish()
        self.svc.close()


def make_clips(s: RecordSettings, counters: dict) -> ClipMaker:
    """The clip part of ``--clips DIR``, its files in ``--clip-format``."""

    def open_file(path: Path) -> ClipFile:
        if s.clip_format == "mp4":
            return Mp4Clip(path, s.clip_fps)
        return McapClip(path, s.prefix, s.images, s.jpeg_quality, s.ros_distro)

    try:
        folder = ClipFolder(s.clips, int(s.clips_max_mb * 1e6), s.clips_max_age_h * 3600, counters)
    except OSError as exc:
        raise UsageError(f"cannot write clips to {s.clips}: {exc.strerror or exc}") from None
    return ClipMaker(folder, open_file, s.clip_format, s.pre_roll_s, s.post_roll_s, counters)


def add_arguments(parser) -> None:
    parser.add_argument(
        "output", metavar="OUT.mcap", nargs="?", default=None, help="file to write, or a folder for split files"
    )
    parser.add_argument(
        "keys", nargs="*", metavar="KEY", default=None, help="key expressions to record (default: <prefix>/**)"
    )
    add_flags(parser, RecordSettings, skip=("output", "keys"))


def main(args) -> int:
    if not args.keys:
        args.keys = None
    s = load(RecordSettings, "record", args)
    return serve(s, lambda session: Recorder(session, s))
