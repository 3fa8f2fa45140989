"""Which time a camera gives each frame: the source's own when it has one, else the host clock.

The table of docs/time.md, as code. After ``read()`` a source may say what time its image has:

- ``stamp_ns`` (absolute, ns since the epoch): a TUM folder's timestamps, a recording's header or
  log times, a ROS 2 header stamp, a synthetic scene's render time; ``clock`` names it;
- ``offset_ns`` (relative to the start of the file): a video file's stream timestamps (OpenCV's
  ``CAP_PROP_POS_MSEC``), put after the run's start, counted from the run's first frame
  (``--start-frame``), so a run's first frame is at its start as with index / fps;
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
    def __init__(self, source, host: HostClock, start_frame: int = 0, paced_fps: float | None = None):
        """``paced_fps``: a live camera that plays a file at another rate than its own (``--fps``)
        stamps its frames at that rate, so that they stay on the host's clock (latencies are
        measured from them, and a restarted camera must not stamp below its last run)."""
        self.source = source
        self.host = host
        self.finite = source.info.frame_count is not None or source.info.kind == "synthetic"
        fps = source.info.fps or 0.0
        self.start_offset_ns = round(start_frame * 1e9 / fps) if fps > 0 else 0
        """Where the run's first frame is in the file: a video's timestamps count from there."""
        self.speed = paced_fps / fps if paced_fps and fps > 0 else 1.0
        """How much faster than its own rate the file is played (1: at its own rate)."""

    def stamp(self, index: int, read_monotonic_ns: int, run_start_ns: int) -> Stamp:
        """The time of the image that ``read()`` (begun at ``read_monotonic_ns``) returned,
        the ``index``-th of a run that started at ``run_start_ns``."""
        host_ns = self.host.at(read_monotonic_ns)
        own = getattr(self.source, "stamp_ns", None)
        if own:
            stamp, clock = int(own), getattr(self.source, "clock", "source: recorded stamps")
        elif getattr(self.source, "offset_ns", None) is not None:
            offset = int(self.source.offset_ns) - self.start_offset_ns
            stamp, clock = run_start_ns + round(offset / self.speed), VIDEO_CLOCK
        elif self.finite:
            stamp, clock = run_start_ns + round(index * 1e9 / (self.source.info.fps * self.speed)), RUN_CLOCK
        else:
            stamp, clock = host_ns, HOST_CLOCK
        return Stamp(stamp, clock, skew_ms(stamp, host_ns))
