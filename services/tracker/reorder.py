"""Put detections from several detector replicas back in seq order, in a bounded window; and
the frames of several cameras in media-time order before fusion (``MediaTimeOrder``).

Pure and I/O-free. Each replica publishes in its own order, so once every replica heard from
recently has gone past a missing seq, that seq will never come (live flow skipped it) and it is
released at once; otherwise the window waits at most ``max_delay_s`` and ``max_count`` items.
A message older than what was already released is late: counted and dropped, never applied.
A seq more than ``max_jump`` away from the last one (a forged seq 2^63, a run we rejoin much
later) starts a new stream: what was buffered is released, and the window starts afresh instead
of waiting for, or dropping as late, every seq of the run it left.
"""

from __future__ import annotations

from collections import deque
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
        ready: list = []
        if self.next_seq is None and (not self._buffer or not self._start(now)):
            return ready
        next_seq = self.next_seq
        assert next_seq is not None  # _start chose it
        while self._buffer:
            if next_seq in self._buffer:
                ready.append(self._buffer.pop(next_seq)[1])
                next_seq += 1
                continue
            oldest = min(t for t, _ in self._buffer.values())
            if (
                self._gap_is_dead(now, next_seq)
                or len(self._buffer) > self.max_count
                or now - oldest >= self.max_delay_s
            ):
                first = min(self._buffer)
                self.stats.gaps += first - next_seq
                next_seq = first
                continue
            break
        self.next_seq = next_seq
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


@dataclass
class MediaOrderStats:
    """What a MediaTimeOrder has counted."""

    late: int = 0
    """Items older than what was already released (a camera that joined late): applied anyway."""
    waited_out: int = 0
    """Releases that gave up waiting for a silent camera (``max_wait_s`` or ``max_count``)."""


@dataclass
class MediaTimeOrder:
    """Frames of several cameras, released in media-time order, so that fusion sees the same
    sequence of observations whatever the order they arrived in: lossless fusion is then
    deterministic on every machine and layout.

    Pure and I/O-free. Each camera's items must be pushed in its own order (its seq order,
    after its ``Reorderer``), in which its media stamps rise. The item with the lowest
    (stamp, camera) is released once every camera that is waited for (heard from, or named in
    ``expect``, and not ``end``-ed) has an item held, since none of them can then send an
    older one; otherwise once the oldest held item waited ``max_wait_s``, or more than
    ``max_count`` are held (the wait is bounded: a silent camera delays the others at most
    that long). An item older than one already released is counted ``late`` and released at
    once, never dropped. Cameras not yet heard from cannot be waited for unless named in
    ``expect``; ``start_wait_s`` holds everything (bounded by ``max_count``) that long after the
    first item, so that cameras started up to that much later are still fused in order. The
    start wait ends early once every camera of ``cameras`` (the cameras declared to come, where
    they are known), or else every camera named in ``expect``, has sent.
    """

    max_wait_s: float = 1.0
    max_count: int = 1024
    start_wait_s: float = 0.0
    cameras: frozenset[str] = frozenset()
    """Every camera that will come, where the settings name them: waited for from the start."""
    stats: MediaOrderStats = field(default_factory=MediaOrderStats)
    _first_push: float | None = None
    _expected: set[str] = field(default_factory=set)
    _heard: set[str] = field(default_factory=set)
    _held: dict[str, deque[tuple[int, float, object]]] = field(default_factory=dict)
    _ended: set[str] = field(default_factory=set)
    _released_ns: int | None = None

    def __post_init__(self) -> None:
        for camera_id in sorted(self.cameras):
            self.expect(camera_id)

    def expect(self, camera_id: str) -> None:
        """Wait for this camera too, from now on (until it sends, ends or the wait runs out)."""
        self._expected.add(camera_id)
        self._held.setdefault(camera_id, deque())
        self._ended.discard(camera_id)

    def push(self, camera_id: str, stamp_ns: int, item, now: float) -> list:
        """Hold ``item`` (of ``camera_id``, media time ``stamp_ns``); returns the items now
        ready, in media-time order."""
        self._ended.discard(camera_id)
        self._heard.add(camera_id)
        if self._first_push is None:
            self._first_push = now
        if self._released_ns is not None and stamp_ns < self._released_ns:
            self.stats.late += 1
            return [item, *self.pop_ready(now)]
        self._held.setdefault(camera_id, deque()).append((int(stamp_ns), now, item))
        return self.pop_ready(now)

    def end(self, camera_id: str, now: float) -> list:
        """The camera sends no more (end of stream, forgotten): no longer waited for."""
        self._ended.add(camera_id)
        return self.pop_ready(now)

    def forget(self, camera_id: str) -> list:
        """Drop the camera, releasing what it still held (in order with the others' next)."""
        ready = [item for _, _, item in self._held.pop(camera_id, ())]
        self._ended.discard(camera_id)
        return ready

    def pop_ready(self, now: float) -> list:
        """The items now ready, in (stamp, camera) order."""
        ready: list = []
        if self._starting(now) and self.pending() <= self.max_count:
            return ready
        while True:
            heads = [(q[0][0], cam) for cam, q in self._held.items() if q]
            if not heads:
                return ready
            stamp, cam = min(heads)
            waiting = any(not q and c not in self._ended for c, q in self._held.items())
            if waiting:
                oldest = min(q[0][1] for q in self._held.values() if q)
                if now - oldest < self.max_wait_s and self.pending() <= self.max_count:
                    return ready
                self.stats.waited_out += 1
            ready.append(self._held[cam].popleft()[2])
            self._released_ns = stamp

    def _starting(self, now: float) -> bool:
        """Still in the start wait: cameras not heard from yet may come."""
        if self._first_push is None or now - self._first_push >= self.start_wait_s:
            return False
        awaited = self.cameras or self._expected
        return not (awaited and awaited <= self._heard | self._ended)

    def flush(self) -> list:
        """Everything held, in media-time order (the end of the tracker)."""
        held = sorted((stamp, cam, i) for cam, q in self._held.items() for i, (stamp, _, _) in enumerate(q))
        ready = [self._held[cam][i][2] for _, cam, i in held]
        for q in self._held.values():
            q.clear()
        if held:
            self._released_ns = held[-1][0]
        return ready

    def pending(self) -> int:
        """How many items are held."""
        return sum(len(q) for q in self._held.values())

    def held(self, camera_id: str) -> list:
        """The camera's items still held, oldest first: not applied yet, so not to be
        acknowledged or checkpointed as done."""
        return [item for _, _, item in self._held.get(camera_id, ())]


class FusionOrder:
    """The tracker's frames of every camera applied in media-time order: what sits between each
    camera's ``Reorderer`` and tracking, so that fusion is deterministic.

    ``apply(msg)`` tracks one frame (a Detections); this part only decides when. In place of
    calling it for each frame a camera's Reorderer releases, the service calls ``take``; and
    ``tick`` between inbox items, ``expect`` when a camera's Status shows it is running,
    ``end`` once a camera's last frame is released by its Reorderer, and ``flush`` at the end.
    A camera's tracks may be ended (its end of stream) only once ``holds`` is False, and frames
    may be acknowledged or checkpointed as applied only below ``applied_below``.
    """

    def __init__(
        self,
        apply,
        max_wait_s: float = 1.0,
        max_count: int = 1024,
        start_wait_s: float = 0.0,
        cameras: frozenset[str] = frozenset(),
    ):
        self.apply = apply
        self.order = MediaTimeOrder(max_wait_s, max_count, start_wait_s, cameras)

    def _run(self, ready: list) -> int:
        for msg in ready:
            self.apply(msg)
        return len(ready)

    def take(self, msg, now: float) -> int:
        """A frame its camera's Reorderer released; returns the frames applied (any camera's)."""
        return self._run(self.order.push(msg.camera_id, msg.stamp_ns, msg, now))

    def tick(self, now: float) -> int:
        """Frames whose wait for a silent camera is over; returns how many were applied."""
        return self._run(self.order.pop_ready(now))

    def expect(self, camera_id: str) -> None:
        """The camera runs (its Status says so): wait for its frames before fusing later ones."""
        self.order.expect(camera_id)

    def end(self, camera_id: str, now: float) -> int:
        """The camera's last frame is released: wait for it no more."""
        return self._run(self.order.end(camera_id, now))

    def forget(self, camera_id: str) -> int:
        """A camera that is gone (forgotten, refused): apply what it still had held."""
        return self._run(self.order.forget(camera_id))

    def holds(self, camera_id: str) -> bool:
        """Frames of the camera are still waiting here (not applied yet)."""
        return bool(self.order.held(camera_id))

    def applied_below(self, camera_id: str, released_below: int) -> int:
        """The seq below which every frame of the camera is applied, given the one below which
        its Reorderer released them: held frames are not applied yet."""
        held = [msg.seq for msg in self.order.held(camera_id)]
        return min([released_below, *held])

    def flush(self) -> int:
        """Apply everything held, in media-time order (the tracker stops)."""
        return self._run(self.order.flush())

    @property
    def stats(self) -> MediaOrderStats:
        return self.order.stats
