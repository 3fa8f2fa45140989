"""``visionmesh play FILE.mcap [KEY ...]``: republish a recording's visionmesh messages, like
``ros2 bag play``.

Every exact channel (``visionmesh record --exact``, see ``convert``) goes back out on its recorded key with its recorded
encoding, paced by the recorded log times (``--rate``), once or ``--loop``. A Frame gets its
``FrameHeader`` attachment back, rebuilt from the frame itself, so the monitor and the tools
read it as they read a camera's.
"""

from __future__ import annotations

import os
import time
from typing import Annotated

import msgspec
import zenoh
from msgspec import Meta

from services.recorder.convert import META_ENCODING
from services.sources.mcap_reader import Recording
from shared import messages as m
from shared.service import Service, serve
from shared.settings import CommonSettings, UsageError, add_flags, load


class PlaySettings(CommonSettings, kw_only=True, forbid_unknown_fields=True):
    recording: Annotated[str, Meta(description="the recording: FILE.mcap or a folder of split files")] = ""
    keys: Annotated[list[str], Meta(description="key expressions to republish (default: all recorded)")] = []  # noqa: RUF012
    rate: Annotated[float, Meta(description="playback speed: 2 is twice as fast", gt=0)] = 1.0
    loop: Annotated[bool, Meta(description="start again at the end")] = False
    start_s: Annotated[float, Meta(description="skip this many seconds of the recording", ge=0)] = 0.0


def exact_topics(rec: Recording, filters: list[str]) -> dict[str, str]:
    """{key: Zenoh encoding} of the recorded visionmesh channels that the filters match."""
    exprs = [zenoh.KeyExpr(f) for f in filters]
    out = {}
    for topic, info in rec.topics.items():
        encoding = info.metadata.get(META_ENCODING)
        if encoding is None:  # a ROS 2 or JSON channel: derived, not published by the pipeline
            continue
        try:
            key = zenoh.KeyExpr(topic)
        except Exception:  # noqa: BLE001, S112  a ROS topic such as /cam0/image_raw is no key
            continue
        if not exprs or any(e.intersects(key) for e in exprs):
            out[topic] = encoding
    return out


def attachment_for(key: str, encoding: str, payload: bytes) -> bytes | None:
    """A Frame's header attachment, as the camera sends it; None for other messages."""
    if m.type_for_encoding(encoding) is not m.Frame:
        return None
    try:
        frame = m.decode(payload, m.Frame, encoding)
    except m.DecodeError:  # a header-only message under the Frame encoding: sent as it was
        return None
    header = m.FrameHeader(frame.seq, frame.stamp_ns, frame.assignee, frame.stream, frame.read_ns)
    return msgspec.msgpack.encode(header)


class Player:
    def __init__(self, session: zenoh.Session, s: PlaySettings):
        self.s = s
        self.rec = Recording(s.recording)
        self.topics = exact_topics(self.rec, s.keys)
        if not self.topics:
            raise UsageError(
                f"{s.recording} has no visionmesh messages"
                + (f" matching {', '.join(s.keys)}" if s.keys else "")
                + " (only a recording made with 'visionmesh record --exact' has them)"
            )
        self.svc = Service(session, "tool", msgspec.structs.replace(s, instance=s.instance or f"play-{os.getpid()}"))
        self.pubs = {
            key: session.declare_publisher(key, encoding=zenoh.Encoding(enc)) for key, enc in self.topics.items()
        }
        self.svc.info.update(recording=s.recording, keys=str(len(self.topics)))

    def _play_once(self) -> bool:
        """One pass; False if stopped."""
        first = anchor = None
        for entry in self.rec.messages(self.topics):
            if first is None:
                first = entry.log_time + int(self.s.start_s * 1e9)
            if entry.log_time < first:
                continue
            if anchor is None:
                anchor = time.monotonic()
            due = anchor + (entry.log_time - first) / 1e9 / self.s.rate
            if self.svc.stop_event.wait(max(0.0, due - time.monotonic())):
                return False
            encoding = self.topics[entry.topic]
            with self.svc.guard("publish"):
                self.pubs[entry.topic].put(entry.data, attachment=attachment_for(entry.topic, encoding, entry.data))
                self.svc.counters["published"] += 1
        return True

    def run(self) -> int:
        self.svc.ready()
        self.svc.log.info("playing %d keys of %s at %gx", len(self.topics), self.s.recording, self.s.rate)
        while self._play_once() and self.s.loop:
            self.svc.counters["loops"] += 1
        if self.rec.truncated:
            self.svc.log.warning(
                "%s ends early (cut off while recording): played up to its last complete chunk", self.s.recording
            )
        self.svc.state = "end_of_stream"
        return 0

    def close(self) -> None:
        for pub in self.pubs.values():
            pub.undeclare()
        self.svc.close()


def add_arguments(parser) -> None:
    parser.add_argument("recording", metavar="FILE.mcap", help="the recording (or a folder of split files)")
    parser.add_argument(
        "keys", nargs="*", metavar="KEY", default=None, help="key expressions to republish (default: all recorded)"
    )
    add_flags(parser, PlaySettings, skip=("recording", "keys"))


def main(args) -> int:
    if not args.keys:
        args.keys = None
    s = load(PlaySettings, "play", args)
    return serve(s, lambda session: Player(session, s))
