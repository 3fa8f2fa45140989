"""The camera's read faults alone (services/sources/read_faults.py), with a stand-in for the
Service's counters: rejections counted per edge and reason, side rejections mirrored, a corrupt
file ends the reading, a stream that stays down is retried with doubling delays."""

from __future__ import annotations

import collections
import logging
import time

from services.sources.read_faults import ReadFaults
from services.sources.rejects import RejectCounter, Rejected
from services.sources.source import SourceError, SourceInfo, VideoSource
from shared.procs import free_port
from shared.service import RateLimitedLog


class Counts:
    """What ReadFaults uses of a Service."""

    def __init__(self):
        self.counters: collections.defaultdict = collections.defaultdict(int)
        self.info: dict = {}
        self.state = "ready"
        self.warn = RateLimitedLog(logging.getLogger("test"))


class Stub:
    def __init__(self, kind: str):
        self.info = SourceInfo(kind, 10.0, 5)
        self.rejects = RejectCounter(logging.getLogger("test"))


def test_rejections_are_counted_by_edge_and_reason_and_side_ones_mirrored():
    svc, src = Counts(), Stub("recording")
    faults = ReadFaults(svc, src, 10.0, lambda deadline: False)
    src.rejects.add(Rejected("mcap", "bad_chunk", "chunk at 100"))
    for reason in ("undecodable", "undecodable", "duplicate"):
        faults.rejected(Rejected("mcap", reason, "x"))
    assert dict(svc.counters) == {
        "rejected.mcap.undecodable": 2,
        "rejected.mcap.duplicate": 1,
        "rejected.mcap.bad_chunk": 1,
    }
    assert svc.state == "ready" and "source_errors" not in svc.counters


def test_a_corrupt_file_ends_the_reading_a_bad_image_of_a_folder_does_not():
    svc = Counts()
    assert ReadFaults(svc, Stub("file"), 10.0, lambda d: False).failed(SourceError("frame 3 corrupt"))
    assert svc.state == "error" and svc.info["last_error"] == "frame 3 corrupt"
    svc = Counts()
    assert not ReadFaults(svc, Stub("folder"), 10.0, lambda d: False).failed(SourceError("bad png"))
    assert svc.state == "ready" and svc.counters["source_errors"] == 1


def test_a_stream_that_stays_down_is_retried_with_doubling_delays():
    src = VideoSource(f"rtsp://127.0.0.1:{free_port()}/nothing", "stream", offline_ok=True)  # nobody listens
    svc, waits = Counts(), []

    def sleep_until(deadline: float) -> bool:
        waits.append(round(deadline - time.monotonic(), 1))
        return False

    faults = ReadFaults(svc, src, 2.0, sleep_until)
    for _ in range(4):
        assert not faults.failed(SourceError("read failed"))
    assert waits == [0.5, 1.0, 2.0, 2.0] and svc.counters["source_errors"] == 4
    assert "cannot open stream" in svc.info["last_error"] and "reconnects" not in svc.counters
    stopped = ReadFaults(Counts(), src, 2.0, lambda d: True)
    assert stopped.failed(SourceError("read failed"))  # stopped while waiting: the reading ends
