"""Put detections from several detector replicas back in seq order, in a bounded window.

Pure and I/O-free. Each replica publishes in its own order, so once every replica heard from
recently has gone past a missing seq, that seq will never come (live flow skipped it) and it is
released at once; otherwise the window waits at most ``max_delay_s`` and ``max_count`` items.
A message older than what was already released is late: counted and dropped, never applied.
A seq more than ``max_jump`` away from the last one (a forged seq 2^63, a run we rejoin much
later) starts a new stream: what was buffered is released, and the window starts afresh instead
of waiting for, or dropping as late, every seq of the run it left.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class ReorderStats:
    """What a Reorderer has counted: late and duplicate items, gaps given up on, jumps."""

    late: int = 0
    duplicates: int = 0
    gaps: int = 0
    """Seqs given up on (never arrived within the window)."""
    jumps: int = 0
    """Seqs so far from the last one that they started a new stream."""


@dataclass
class Reorderer:
    """Puts items back in seq order: holds those that come early, releases them in order, and
    gives a missing seq up after ``max_delay_s`` or ``max_count`` held (live: once every
    source is past it; lossless: ``wait_for_gaps``, only the window)."""

    max_delay_s: float = 0.5
    max_count: int = 32
    wait_for_gaps: bool = False
    """Lossless flow: a gap is a frame still in flight, so only the window may skip it."""
    source_ttl_s: float = 2.0
    max_jump: int = 1000
    next_seq: int | None = None
    stats: ReorderStats = field(default_factory=ReorderStats)
    _buffer: dict[int, tuple[float, object]] = field(default_factory=dict)
    _sources: dict[str, tuple[int, float]] = field(default_factory=dict)
    _last_seq: int | None = None

    def push(self, seq: int, item, now: float, source: str = "") -> list:
        """Buffer ``item``; returns the items now ready, in seq order."""
        released = []
        if self._last_seq is not None and abs(seq - self._last_seq) > self.max_jump:
            self.stats.jumps += 1
            released = self.flush()
            self.next_seq = None
            self._sources.clear()
        self._last_seq = seq
        return released + self._push(seq, item, now, source)

    def _push(self, seq: int, item, now: float, source: str) -> list:
        if self.next_seq is not None and seq < self.next_seq:
            self.stats.late += 1
            return self.pop_ready(now)
        if seq in self._buffer:
            self.stats.duplicates += 1
            return self.pop_ready(now)
        self._buffer[seq] = (now, item)
        last = self._sources.get(source, (-1, 0.0))[0]
        self._sources[source] = (max(last, seq), now)
        return self.pop_ready(now)

    def _start(self, now: float) -> bool:
        """Choose the first seq. A camera run starts at 0, but we may join a run late, and with
        several replicas the first message to arrive need not be the lowest: wait for seq 0
        until the window says otherwise, then start from the lowest seen."""
        lowest = min(self._buffer)
        waited = now - min(t for t, _ in self._buffer.values())
        if 0 in self._buffer:
            self.next_seq = 0
        elif self._gap_is_dead(now, lowest - 1) or waited >= self.max_delay_s:
            self.next_seq = lowest
        return self.next_seq is not None

    def _gap_is_dead(self, now: float, seq: int) -> bool:
        """True when every replica heard from lately is past ``seq``: in live flow it will not come."""
        if self.wait_for_gaps:
            return False
        recent = [s for s, t in self._sources.values() if now - t <= self.source_ttl_s]
        return bool(recent) and min(recent) > seq

    def pop_ready(self, now: float) -> list:
        """The items now ready, in seq order: those next in sequence, and those past a gap given
        up on (live: every recent source is past it; too many held; or the oldest held
        ``max_delay_s``). Gaps given up on are counted in ``stats.gaps``."""
        ready = []
        if self.next_seq is None and (not self._buffer or not self._start(now)):
            return ready
        while self._buffer:
            if self.next_seq in self._buffer:
                ready.append(self._buffer.pop(self.next_seq)[1])
                self.next_seq += 1
                continue
            oldest = min(t for t, _ in self._buffer.values())
            if (
                self._gap_is_dead(now, self.next_seq)
                or len(self._buffer) > self.max_count
                or now - oldest >= self.max_delay_s
            ):
                first = min(self._buffer)
                self.stats.gaps += first - self.next_seq
                self.next_seq = first
                continue
            break
        return ready

    def flush(self) -> list:
        """Everything buffered, in order (end of stream)."""
        ready = [self._buffer[s][1] for s in sorted(self._buffer)]
        if self._buffer:
            self.next_seq = max(self._buffer) + 1
        self._buffer.clear()
        return ready

    def pending(self) -> int:
        """How many items are held."""
        return len(self._buffer)
