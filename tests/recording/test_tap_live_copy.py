"""A recorder or Foxglove tap on ``vm/**`` keeps one copy of each live frame when two or more
live replicas have the camera send frames on their own keys too (docs/protocol.md)."""

from __future__ import annotations

from dataclasses import dataclass

from services.recorder.tap import _live_copy
from shared import messages as m


@dataclass
class Bytes:
    data: bytes

    def to_bytes(self) -> bytes:
        return self.data


@dataclass
class Sample:
    key_expr: str
    attachment: Bytes | None


def header(assignee: str) -> Bytes:
    return Bytes(m.encode_header(m.FrameHeader(7, 1, assignee, "run")))


def test_only_the_live_copy_on_a_replicas_key_is_skipped():
    assert _live_copy(Sample("vm/cam0/frame/detector-a", header("")))  # live: also on vm/cam0/frame
    assert not _live_copy(Sample("vm/cam0/frame/detector-a", header("detector-a")))  # lossless: the only copy
    assert not _live_copy(Sample("vm/cam0/frame", header("")))
    assert not _live_copy(Sample("vm/cam0/depth", header("")))
    assert not _live_copy(Sample("vm/cam0/frame/detector-a", None))  # no header: kept, the decoder judges it
