"""A source's frames as the camera makes them in lossless flow: the same seqs, media-time stamps
(services/sources/media_time.py) and bgr8 pixels, with no Zenoh.

Mirrors ``services.camera.service.Camera.read`` and ``make_frame`` for one run of a finite
source with no ``--resize``, ``--start-frame`` or loop (what ``up --flow lossless --no-loop``
starts): the camera itself needs a Zenoh session to be built.
"""

from __future__ import annotations

import secrets
import time
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from services.sources.base import EndOfStream, Source, SourceError
from services.sources.media_time import MediaTime
from services.sources.rejects import Rejected
from shared import messages as m
from shared.clock import HostClock, host_clock


@dataclass
class ReadCounts:
    """What a source's reading met besides images."""

    rejected: int = 0
    """Records refused at the source's boundary (skipped, as the camera skips them)."""
    error: str = ""
    """The read failure that ended the source early ('' when it ended at its end)."""


class CameraFrames:
    """The Frames the camera ``camera_id`` would publish for ``source``, in order."""

    def __init__(self, source: Source, camera_id: str, clock: HostClock | None = None):
        self.source = source
        self.camera_id = camera_id
        if hasattr(source, "realtime"):  # a recording paces itself by its stamps in live flow only
            source.realtime = False
        self.clock = clock or host_clock()
        self.media = MediaTime(source, self.clock)
        self.stream = secrets.token_hex(4)
        self.run_start_ns = self.clock.now_ns()
        self.seq = 0
        self.read_index = 0
        self._read_monotonic_ns = time.monotonic_ns()
        self.counts = ReadCounts()
        if source.info.frame_count is not None:  # the camera seeks to its first frame (0) first
            source.seek(0)

    def __iter__(self) -> Iterator[tuple[np.ndarray, m.Frame]]:
        """(image, its Frame) for every image, until the end of the source or a read failure."""
        while True:
            img = self._read()
            if img is None:
                return
            yield img, self._frame(img)

    def _read(self) -> np.ndarray | None:
        while True:
            try:
                img = self.source.read()
            except Rejected:
                self.counts.rejected += 1  # a refused record has no index: the next one
                continue
            except EndOfStream:
                return None
            except SourceError as exc:  # a corrupt file ends the camera's reading too
                self.counts.error = str(exc)
                return None
            self._read_monotonic_ns = time.monotonic_ns()
            self.read_index += 1
            return img

    def _frame(self, img: np.ndarray) -> m.Frame:
        read_ns = time.time_ns()
        stamp = self.media.stamp(self.read_index - 1, self._read_monotonic_ns, self.run_start_ns)
        h, w = img.shape[:2]
        frame = m.Frame(
            camera_id=self.camera_id,
            seq=self.seq,
            stamp_ns=stamp.stamp_ns,
            width=w,
            height=h,
            encoding="bgr8",
            data=np.ascontiguousarray(img).data.cast("B"),
            stream=self.stream,
            read_ns=read_ns,
        )
        self.seq += 1
        return frame

    def end_of_stream(self, host: str, pid: int) -> m.Status:
        """The camera's ``end_of_stream`` Status after this run, as the tracker reads it."""
        now = time.time_ns()
        return m.Status(
            service="camera",
            instance=self.camera_id,
            host=host,
            pid=pid,
            state="end_of_stream",
            started_ns=self.run_start_ns,
            stamp_ns=now,
            info={
                "camera_id": self.camera_id,
                "stream": self.stream,
                "last_seq": str(self.seq - 1),
                "frames": str(self.seq),
            },
        )
