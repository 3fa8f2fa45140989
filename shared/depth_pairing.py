"""Which depth frame goes with a colour frame: the nearest stamp within a tolerance. Pure.

One ``DepthPairer`` per camera. Depth frames are ``add``ed as they arrive (newest last, a few
kept); ``pair`` gives the one for a colour frame's stamp and size, or None and the reason, and
counts every miss by its reason:

* ``missing``: no depth frame is held (none came yet, or all are older than what is kept);
* ``misaligned``: the nearest depth stamp is further than the tolerance from the colour one;
* ``all_zeros``: the nearest depth frame has no valid reading at all;
* ``wrong_size``: the nearest depth frame is not the colour image's size (not aligned to it).

The tolerance is half a frame period unless one is given: the period is the median interval of
the colour stamps seen so far (1/30 s until there are two).
"""

from __future__ import annotations

import itertools
from collections import Counter, deque
from dataclasses import dataclass
from typing import Any

REASONS = ("missing", "misaligned", "all_zeros", "wrong_size")
DEFAULT_PERIOD_NS = 1_000_000_000 // 30


@dataclass(frozen=True)
class Pairing:
    depth: Any | None
    """The depth item given to ``add``, or None."""
    reason: str | None
    """None when paired, else one of REASONS."""
    offset_ns: int = 0
    """Depth stamp minus colour stamp of the nearest depth frame (0 when there was none)."""


class DepthPairer:
    def __init__(self, tolerance_ns: int | None = None, keep: int = 16, period_samples: int = 15):
        if tolerance_ns is not None and tolerance_ns < 0:
            raise ValueError("tolerance_ns must be >= 0")
        self.tolerance_ns = tolerance_ns
        self._held: deque[tuple[int, int | None, int | None, bool, Any]] = deque(maxlen=keep)
        self._colour_stamps: deque[int] = deque(maxlen=period_samples + 1)
        self._period: int | None = None  # of the stamps held, until one more comes
        self.misses: Counter[str] = Counter()
        self.paired = 0

    def add(
        self, stamp_ns: int, item: Any, width: int | None = None, height: int | None = None, empty: bool = False
    ) -> None:
        """Hold a depth frame. ``width``/``height`` None: not known until decoded (see
        ``reject``); ``empty``: it has no valid reading (all zeros or NaN)."""
        self._held.append((int(stamp_ns), width, height, bool(empty), item))

    def __len__(self) -> int:
        """Depth frames held."""
        return len(self._held)

    def period_ns(self) -> int:
        """The colour frame period: the median interval of the stamps ``pair`` has seen."""
        if self._period is None:
            stamps = sorted(self._colour_stamps)
            gaps = sorted(b - a for a, b in itertools.pairwise(stamps) if b > a)
            self._period = gaps[len(gaps) // 2] if gaps else DEFAULT_PERIOD_NS
        return self._period

    def tolerance(self) -> int:
        return self.tolerance_ns if self.tolerance_ns is not None else self.period_ns() // 2

    def pair(self, stamp_ns: int, width: int, height: int) -> Pairing:
        """The depth frame for the colour frame (``stamp_ns``, ``width`` x ``height``)."""
        stamp_ns = int(stamp_ns)
        if not self._colour_stamps or stamp_ns != self._colour_stamps[-1]:
            self._colour_stamps.append(stamp_ns)
            self._period = None
        if not self._held:
            return self._miss("missing", 0)
        d_stamp, d_w, d_h, empty, item = min(self._held, key=lambda held: abs(held[0] - stamp_ns))
        offset = d_stamp - stamp_ns
        if abs(offset) > self.tolerance():
            return self._miss("misaligned", offset)
        if d_w is not None and (d_w, d_h) != (int(width), int(height)):
            return self._miss("wrong_size", offset)
        if empty:
            return self._miss("all_zeros", offset)
        self.paired += 1
        return Pairing(item, None, offset)

    def reject(self, pairing: Pairing, reason: str) -> Pairing:
        """A pairing found unusable once its depth was decoded (``wrong_size``, ``all_zeros``):
        counted as that miss instead."""
        if reason not in REASONS:
            raise ValueError(f"unknown reason {reason!r}")
        if pairing.depth is not None:
            self.paired -= 1
        return self._miss(reason, pairing.offset_ns)

    def _miss(self, reason: str, offset: int) -> Pairing:
        self.misses[reason] += 1
        return Pairing(None, reason, offset)
