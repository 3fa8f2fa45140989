"""Which time a camera gives each frame: the source's own when it has one, else the host clock.

The table of docs/time.md, as code. After ``read()`` a source may say what time its image has:

- ``stamp_ns`` (absolute, ns since the epoch): a TUM folder's timestamps, a recording's header or
  log times, a ROS 2 header stamp, a synthetic scene's render time; ``clock`` names it;
- ``offset_ns`` (relative to the start of the file): a video file's stream timestamps (OpenCV's
  ``CAP_PROP_POS_MSEC``), put after the run's start;
- neither: a finite source (image folder, synthetic pattern) is at run start + index / fps, and
  a live one (webcam, stream, an unstamped ROS image) is stamped by the host clock at read.

The run start is itself read from the host clock (shared/clock.py). ``skew_ms`` is the media
time minus the host clock at the read: about 0 for a live camera, the recording's own offset
for a replay, and growing when a camera drifts away from the host.
"""

from __future__ import annotations

from dataclasses import dataclass

from shared.clock import HOST_CLOCK, HostClock, skew_ms

RUN_CLOCK = "media: run start + index/fps"
VIDEO_CLOCK = "source: video timestamps"


@dataclass
class Stamp:
    stamp_ns: int
    clock: str
    """Which clock gave it (``info["clock"]``)."""
    skew_ms: float


class MediaTime:
    def __init__(self, source, host: HostClock):
        self.source = source
        self.host = host
        self.finite = source.info.frame_count is not None or source.info.kind == "synthetic"

    def stamp(self, index: int, read_monotonic_ns: int, run_start_ns: int) -> Stamp:
        """The time of the image that ``read()`` (begun at ``read_monotonic_ns``) returned,
        the ``index``-th of a run that started at ``run_start_ns``."""
        host_ns = self.host.at(read_monotonic_ns)
        own = getattr(self.source, "stamp_ns", None)
        if own:
            stamp, clock = int(own), getattr(self.source, "clock", "source: recorded stamps")
        elif getattr(self.source, "offset_ns", None) is not None:
            stamp, clock = run_start_ns + int(self.source.offset_ns), VIDEO_CLOCK
        elif self.finite:
            stamp, clock = run_start_ns + round(index * 1e9 / self.source.info.fps), RUN_CLOCK
        else:
            stamp, clock = host_ns, HOST_CLOCK
        return Stamp(stamp, clock, skew_ms(stamp, host_ns))
