"""What every frame source is: ``Source`` with its ``SourceInfo``, and the two ways a read ends
other than with an image, ``EndOfStream`` and ``SourceError``.

Kept apart from services/sources/source.py (``open_source`` and the video, folder and synthetic
sources), which imports the other sources: they import these from here, so no import goes round.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


class SourceError(RuntimeError):
    """A failure while reading; the service counts it and decides what to do."""


class EndOfStream(Exception):
    pass


@dataclass
class SourceInfo:
    kind: str
    fps: float
    frame_count: int | None
    """None for endless sources."""


class Source:
    info: SourceInfo

    def read(self) -> np.ndarray:
        """The next BGR image; EndOfStream at the end, SourceError on failure."""
        raise NotImplementedError

    def seek(self, frame: int) -> None:
        """Finite sources only: go to ``frame``."""

    def close(self) -> None:
        pass
