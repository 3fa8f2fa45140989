"""A recording as a camera source: ``--source FILE.mcap`` or ``--source BAG_DIR``.

``BAG_DIR`` is a ``ros2 bag`` folder (``metadata.yaml``, MCAP or sqlite3, read through rosbags)
or a folder of split ``visionmesh record`` files. Options follow a ``#``:

- ``rec.mcap#/cam0/image_raw``: the image topic (default: the first recorded visionmesh frame
  channel, else the first ``sensor_msgs/Image`` or ``CompressedImage`` topic, by name);
- ``rec.mcap#rate=2``: live replay at twice the recorded speed; both: ``rec.mcap#/cam0/image_raw&rate=2``;
- ``depth=TOPIC``, ``camera_info=TOPIC``: the aligned depth and camera_info topics (default: the
  ones beside the image topic when there is one obvious pair, see ``sources/depth_topics.py``).

With a depth topic the source is an RGB-D source (``services/camera/rgbd_publish.py``): each
``read()`` also sets ``depth``, the depth frame of the nearest stamp within half a frame period
(``shared.depth_pairing.DepthPairer``; misses counted in ``pairer.misses``) or None, and
``camera_info``/``transform``, from the latest camera_info message.

Frames are our exact Frame channel (``vm/<cam>/frame``) or ROS Image/CompressedImage CDR. Every
``read()`` sets ``stamp_ns``, the recorded capture time of the frame it returns (the Frame's
``stamp_ns`` or the ROS header stamp), which the camera publishes as the frame's stamp. With
``realtime`` on (live flow) ``read()`` waits so that frames come out as far apart as they were
recorded (divided by the rate); the camera turns it off in lossless flow, where frames go as
fast as the consumers take them.

Bad records never end a replay: a frame that does not decode, is too large, repeats the last
one's stamp (``duplicate``) or is older than it (``out_of_order``) raises ``Rejected`` from
``read()`` (the camera counts ``rejected.mcap.<reason>`` and reads on); refused depth and
camera_info records, and chunks that do not read, are counted in ``rejects``.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Generator
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from services.sources.base import EndOfStream, Source, SourceInfo
from services.sources.rejects import Rejected
from shared.depth_pairing import DepthPairer
from shared.geometry import Intrinsics, StaticTransform
from shared.settings import UsageError

if TYPE_CHECKING:  # mcap loads when a recording is opened, not when a spec is looked at
    from services.sources.mcap_reader import Entry

ROS_IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
MAX_WAIT_S = 2.0
"""A longer gap between two recorded frames (a pause) is replayed as this long."""
LOOKAHEAD = 4
"""Colour frames read ahead at most, for a depth frame logged after its colour frame."""


class Spec(NamedTuple):
    path: Path
    topic: str = ""
    rate: float = 1.0
    depth: str = ""
    camera_info: str = ""


def _path_part(spec: str) -> Path:
    return Path(spec.partition("#")[0]).expanduser()


def claims(spec: str) -> bool:
    """Whether ``spec`` names a recording (cheap: no file is parsed)."""
    path = _path_part(spec)
    return (path.suffix == ".mcap" and not path.is_dir()) or (
        path.is_dir() and ((path / "metadata.yaml").is_file() or any(path.glob("*.mcap")))
    )


def parse_spec(spec: str) -> Spec:
    """The parts of ``PATH[#TOPIC][&rate=R][&depth=TOPIC][&camera_info=TOPIC]``."""
    path_text, _, options = spec.partition("#")
    topic, rate, named = "", 1.0, {"depth": "", "camera_info": ""}
    for part in filter(None, options.split("&")):
        name, sep, value = part.partition("=")
        if sep and name == "rate":
            try:
                rate = float(value)
            except ValueError:
                rate = 0.0
            if not rate > 0:
                raise UsageError(f"bad rate {value!r} in {spec!r}: a number > 0")
        elif sep and name == "topic":
            topic = value
        elif sep and name in named:
            named[name] = value
        elif not sep:
            topic = part
        else:
            raise UsageError(f"unknown option {name!r} in {spec!r} (topic=, rate=, depth=, camera_info=)")
    return Spec(Path(path_text).expanduser(), topic, rate, **named)


def frame_topics(topics: dict) -> dict[str, list[str]]:
    """{name: topics} of the recorded images: our exact Frame channels first (one name per camera,
    ``<prefix>/<cam>/frame``, for the frames of all its consumers), then ROS images, by name."""
    from services.sources.exact import EXACT_ENCODING, META_SCHEMA

    exact: dict[str, list[str]] = {}
    for topic, info in sorted(topics.items()):
        parts = topic.split("/")
        if (
            info.encoding == EXACT_ENCODING
            and "frame" in parts
            and info.metadata.get(META_SCHEMA, "").startswith("visionmesh.Frame/")
        ):
            exact.setdefault("/".join(parts[: parts.index("frame") + 1]), []).append(topic)
    ros = {
        t: [t]
        for t, i in sorted(topics.items(), key=lambda ti: ("depth" in ti[0].lower(), ti[0]))
        if i.schema in ROS_IMAGE_TYPES and i.encoding == "cdr"
    }  # depth images last: never the default
    return {**exact, **ros}


class RecordingSource(Source):
    def __init__(self, spec: str):
        from services.sources import depth_topics
        from services.sources.mcap_reader import Recording

        path, topic, self.rate, depth, camera_info = parse_spec(spec)
        if not path.exists():
            raise UsageError(f"source not found: {path}")
        self.recording = Recording(path)
        self.rejects = self.recording.rejects
        """What the recording's boundary refused on the side (chunks, depth, camera_info); a
        refused colour frame is raised from ``read()`` as Rejected."""
        candidates = frame_topics(self.recording.topics)
        if topic and topic not in candidates:
            raise UsageError(f"{path} has no image topic {topic!r} (image topics: {', '.join(candidates) or 'none'})")
        if not candidates:
            raise UsageError(f"{path} has no frames (no visionmesh Frame, sensor_msgs/Image or CompressedImage topic)")
        self.topic = topic or next(iter(candidates))
        self.topics = candidates[self.topic]
        self.exact = self.recording.topics[self.topics[0]].encoding != "cdr"
        self.depth_topic, self.info_topic = depth_topics.choose(
            self.recording.topics, self.topic, self.exact, depth, camera_info, path
        )
        if self.depth_topic:  # only then: ``hasattr(source, "depth")`` makes the camera publish it
            self.depth = None
            self.pairer = DepthPairer()
        if self.info_topic:
            self.camera_info: Intrinsics | None = None
            self.transform: StaticTransform | None = None
        count = sum(self.recording.topics[t].count for t in self.topics)
        if count == 0:
            raise UsageError(f"{path}: topic {self.topic} has no messages")
        span_s = self.recording.span_ns / 1e9
        self.info = SourceInfo("recording", (count - 1) / span_s if count > 1 and span_s > 0 else 30.0, count)
        self.realtime = True
        self.stamp_ns: int | None = None
        """The recorded capture time of the frame the last ``read()`` returned (ns)."""
        self.clock = "source: recorded frame stamps"
        """Which recorded time ``stamp_ns`` is (docs/time.md)."""
        self.position = 0
        self._entries: Generator[Entry, None, None] | None = None
        self._anchor: tuple[float, int] | None = None

    def _restart(self) -> None:
        extra = [t for t in (self.depth_topic, self.info_topic) if t]
        self._entries = self.recording.messages([*self.topics, *extra])
        self._pending: deque = deque()  # colour entries read ahead
        self._latest_depth = -1
        self.position = 0
        self._anchor = None
        self._last: tuple[str, int] | None = None
        if self.depth_topic:
            self.pairer = DepthPairer()

    def _pull(self) -> bool:
        """Read one more message: a colour frame is queued, depth and camera_info are taken in."""
        from services.sources import depth_topics

        entry = next(self._entries, None) if self._entries is not None else None
        if entry is None:
            return False
        try:
            if entry.topic == self.depth_topic:
                stamp = depth_topics.depth_stamp(entry)
                self.pairer.add(stamp, entry)
                self._latest_depth = max(self._latest_depth, stamp)
            elif entry.topic == self.info_topic:
                self.camera_info, self.transform = depth_topics.camera_info(entry)
            else:
                self._pending.append(entry)
        except Rejected as exc:  # a side record: dropped, the frames go on
            self.rejects.add(exc)
        return True

    def _look_ahead(self, stamp: int) -> None:
        """Read on until a depth frame at or after ``stamp`` (and a camera_info) has come, within
        a few colour frames: a recorder may log a depth frame after its colour frame."""
        while len(self._pending) < LOOKAHEAD and (
            (self.depth_topic and self._latest_depth < stamp) or (self.info_topic and self.camera_info is None)
        ):
            if not self._pull():
                return

    def _paired_depth(self, stamp: int, width: int, height: int):
        from services.sources import depth_topics

        pairing = self.pairer.pair(stamp, width, height)
        if pairing.depth is None:
            return None
        try:
            depth = depth_topics.depth_image(pairing.depth)
        except Rejected as exc:
            self.rejects.add(exc)
            self.pairer.reject(pairing, "missing")
            return None
        if depth.shape != (height, width):
            self.pairer.reject(pairing, "wrong_size")
            return None
        if not depth_topics.has_reading(depth):
            self.pairer.reject(pairing, "all_zeros")
            return None
        return depth

    def seek(self, frame: int) -> None:
        """Go to the ``frame``-th frame that ``read()`` returns: records it would refuse do not
        count, so a resumed lossless run (which seeks to its first seq not retired) lands on the
        frame that seq had. Each skipped record is checked up to its pixels, not decoded."""
        self._restart()
        while self.position < frame:
            while not self._pending:
                if not self._pull():
                    return
            entry = self._pending.popleft()
            try:
                self._check_order(*self._stamp_of(entry))
            except Rejected:  # counted when it was first read
                continue
            self.position += 1

    def _decode(self, entry) -> tuple[np.ndarray, int, str]:
        """The image, its media time and its camera run (exact Frames; "" for ROS images), or
        Rejected: the one boundary of a recorded frame (ROS ones through sources/ros2_cdr.py)."""
        from services.sources import ros2_cdr
        from shared import messages as m
        from shared.frames import FrameTooLarge, frame_image

        if not self.exact:
            img, stamp = ros2_cdr.image(entry.data, entry.schema, edge="mcap")
            self.clock = "source: recorded header stamps" if stamp else "source: recorded log times"
            return img, stamp or entry.log_time, ""
        try:
            frame = m.decode(entry.data, m.Frame)
            self.clock = "source: recorded frame stamps"
            return frame_image(frame), frame.stamp_ns, frame.stream
        except FrameTooLarge as exc:
            raise Rejected("mcap", "too_large", f"{self.topic} message {self.position}: {exc}") from None
        except (m.DecodeError, ValueError, KeyError, TypeError) as exc:
            raise Rejected("mcap", "undecodable", f"{self.topic} message {self.position}: {exc}") from None

    def _stamp_of(self, entry) -> tuple[str, int]:
        """(camera run, media time) of a frame record that ``_decode`` would take; else Rejected."""
        from services.sources import ros2_cdr
        from shared import messages as m
        from shared.frames import FrameTooLarge, check_pixels

        if not self.exact:
            stamp = ros2_cdr.image_stamp(entry.data, entry.schema, edge="mcap")
            return "", stamp or entry.log_time
        try:
            frame = m.decode(entry.data, m.Frame)
            check_pixels(frame)
            return frame.stream, frame.stamp_ns
        except FrameTooLarge as exc:
            raise Rejected("mcap", "too_large", f"{self.topic} message {self.position}: {exc}") from None
        except (m.DecodeError, ValueError, KeyError, TypeError) as exc:
            raise Rejected("mcap", "undecodable", f"{self.topic} message {self.position}: {exc}") from None

    def _check_order(self, stream: str, stamp: int) -> None:
        """Rejected for a frame of the same run no newer than the last one: a duplicate record
        (same stamp) or one out of order (older). A new run (a loop) starts the order again."""
        last = self._last
        if last is not None and last[0] == stream and stamp <= last[1]:
            reason = "duplicate" if stamp == last[1] else "out_of_order"
            raise Rejected("mcap", reason, f"{self.topic} message {self.position}: stamp {stamp} after {last[1]}")
        self._last = (stream, stamp)

    def _pace(self, stamp: int) -> None:
        """Wait until ``stamp`` is due: as far after the first frame as it was recorded."""
        now = time.monotonic()
        if self._anchor is None or stamp < self._anchor[1]:
            self._anchor = (now, stamp)
            return
        due = self._anchor[0] + (stamp - self._anchor[1]) / 1e9 / self.rate
        wait = due - now
        if wait > MAX_WAIT_S:  # a pause in the recording: shorten it, keep the pace after
            self._anchor = (now + MAX_WAIT_S, stamp)
            wait = MAX_WAIT_S
        if wait > 0:
            time.sleep(wait)

    def read(self) -> np.ndarray:
        if self._entries is None:
            self._restart()
        while not self._pending:
            if not self._pull():
                raise EndOfStream
        entry = self._pending.popleft()
        img, stamp, stream = self._decode(entry)
        self._check_order(stream, stamp)
        self.position += 1
        self._look_ahead(stamp)
        if self.depth_topic:
            self.depth = self._paired_depth(stamp, img.shape[1], img.shape[0])
        if self.realtime:
            self._pace(stamp)
        self.stamp_ns = stamp
        return img

    def close(self) -> None:
        if self._entries is not None:
            self._entries.close()
            self._entries = None


def read_frames(spec: str):
    """``(index, stamp_ns, bgr)`` of every frame, as fast as they decode (``visionmesh detect``)."""
    source = RecordingSource(spec)
    source.realtime = False
    try:
        index = 0
        while True:
            try:
                img = source.read()
            except EndOfStream:
                return
            except Rejected as exc:  # counted in the source; the frames after it still come
                source.rejects.add(exc)
                continue
            yield index, source.stamp_ns, img
            index += 1
    finally:
        source.close()
