"""Input a source drops at its validation boundary: counted per edge and reason, never fatal.

A source's ``read()`` raises ``Rejected`` (a ``SourceError``) when the image it would return is
refused: the camera counts it as ``counters["rejected.<edge>.<reason>"]``, logs it at a limited
rate and reads the next one at once (no reconnect, no error state). What a source refuses on
the side (a depth image, a camera_info, a record of a recording) does not stop a read: it goes
into the source's ``RejectCounter``, whose counts the camera copies into its Status.
"""

from __future__ import annotations

import logging
from collections import Counter

from services.sources.base import SourceError
from shared.service import RateLimitedLog


class Rejected(SourceError):
    """One input refused at ``edge`` (ros2, mcap) for ``reason`` (a short snake_case word)."""

    def __init__(self, edge: str, reason: str, detail: str):
        super().__init__(f"{edge} input rejected ({reason}): {detail}")
        self.edge = edge
        self.reason = reason
        self.detail = detail

    @property
    def counter(self) -> str:
        """The Status counter this rejection counts in (team-wide name)."""
        return f"rejected.{self.edge}.{self.reason}"


class RejectCounter:
    """Rejections that do not end a read: counted, and logged at most once per interval per kind."""

    def __init__(self, logger: logging.Logger, interval_s: float = 5.0):
        self.counts: Counter[str] = Counter()
        self._log = RateLimitedLog(logger, interval_s)

    def add(self, exc: Rejected) -> None:
        self.counts[exc.counter] += 1
        self._log.warning(exc.counter, str(exc))
