"""Subscriber handlers beyond zenoh's own: the newest sample per key, across many keys.

zenoh's ``RingChannel(1)`` keeps the newest sample of one subscription. A detector serving
several cameras needs that per camera, or the busiest camera would starve the others, and one
worker must wait on all of them at once. The callback only stores a reference and returns.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable, Iterator
from typing import Generic, TypeVar

K = TypeVar("K")
V = TypeVar("V")


def accept_only(names: list[str] | tuple[str, ...] | frozenset[str]) -> Callable[[str], bool]:
    """A filter of names (``--cameras a,b``): accepts those, or every name when none are given."""
    if not names:
        return bool  # every camera id is a non-empty name
    return frozenset(names).__contains__


class CameraCounts:
    """Counts kept as a total and per camera in a service's Status counters: ``name`` and
    ``name.<camera>`` (at most 64 characters). At most ``max_cameras`` cameras are kept: the
    least recently counted one beyond that loses its per-camera entries (``evicted.camera_counts``),
    so invented camera ids cost bounded memory; the totals keep everything."""

    def __init__(self, counters: dict[str, int], max_cameras: int = 256):
        self.counters = counters
        self._lock = threading.Lock()
        self._cameras: BoundedMap[str, set[str]] = BoundedMap(max_cameras, on_evict=self._evicted)

    @staticmethod
    def key(name: str, camera_id: str) -> str:
        return f"{name}.{camera_id}"[:64]

    def add(self, name: str, camera_id: str, n: int = 1) -> None:
        with self._lock:
            names = self._cameras.get(camera_id)
            if names is None:
                names = self._cameras[camera_id] = set()
            names.add(name)
            self.counters[name] += n
            self.counters[self.key(name, camera_id)] += n

    def _evicted(self, camera_id: str, names: set[str]) -> None:
        for name in names:
            self.counters.pop(self.key(name, camera_id), None)
        self.counters["evicted.camera_counts"] += 1


class BoundedMap(Generic[K, V]):
    """Per-peer state (per camera, per replica) in at most ``max_keys`` entries: a new key beyond
    that evicts the key used least recently, and ``evicted`` counts them. State kept for any
    key a peer may invent costs at most ``max_keys`` entries. Not thread-safe: callers lock.

    ``on_evict(key, value)`` is told of each eviction (to fold a value's counts into a total)."""

    def __init__(self, max_keys: int, on_evict: Callable[[K, V], None] | None = None):
        if max_keys < 1:
            raise ValueError("max_keys must be >= 1")
        self.max_keys = max_keys
        self.evicted = 0
        self._on_evict = on_evict
        self._items: OrderedDict[K, V] = OrderedDict()

    def get(self, key: K, default: V | None = None) -> V | None:
        """The value of ``key`` (now the most recently used), or ``default``."""
        value = self._items.get(key)
        if value is None:
            return default
        self._items.move_to_end(key)
        return value

    def setdefault_with(self, key: K, make: Callable[[], V]) -> V:
        """The value of ``key``, made with ``make()`` (evicting the oldest beyond the bound) if absent."""
        value = self.get(key)
        if value is None:
            value = self[key] = make()
        return value

    def __setitem__(self, key: K, value: V) -> None:
        if key in self._items:
            self._items.move_to_end(key)
        self._items[key] = value
        while len(self._items) > self.max_keys:
            old_key, old = self._items.popitem(last=False)
            self.evicted += 1
            if self._on_evict is not None:
                self._on_evict(old_key, old)

    def __getitem__(self, key: K) -> V:
        return self._items[key]

    def __contains__(self, key: object) -> bool:
        return key in self._items

    def __len__(self) -> int:
        return len(self._items)

    def __iter__(self) -> Iterator[K]:
        return iter(self._items)

    def pop(self, key: K, default: V | None = None) -> V | None:
        return self._items.pop(key, default)

    def items(self):
        return self._items.items()

    def values(self):
        return self._items.values()


class LatestPerKey:
    def __init__(self, max_keys: int = 64):
        self._slots: OrderedDict[str, object] = OrderedDict()
        self._cond = threading.Condition()
        self.max_keys = max_keys
        self.replaced = 0
        """Samples overwritten before the worker took them: frames skipped."""
        self.evicted = 0
        """Samples of the key waiting longest, let go for a new key beyond ``max_keys``: a flood
        of invented cameras costs at most ``max_keys`` held frames."""

    def __call__(self, sample) -> None:
        key = str(sample.key_expr)
        with self._cond:
            if key in self._slots:
                self.replaced += 1
                del self._slots[key]  # re-insert at the end: round-robin order
            elif len(self._slots) >= self.max_keys:
                self._slots.popitem(last=False)
                self.evicted += 1
            self._slots[key] = sample
            self._cond.notify()

    def take(self, timeout: float | None = None):
        """The pending sample of the key waiting longest, or None on timeout."""
        with self._cond:
            if not self._slots and not self._cond.wait_for(lambda: bool(self._slots), timeout):
                return None
            _, sample = self._slots.popitem(last=False)
            return sample

    def pending(self) -> int:
        with self._cond:
            return len(self._slots)

    def wake(self) -> None:
        with self._cond:
            self._cond.notify_all()


class ReplicaSet:
    """The detector replicas that split a live stream by seq: each takes ``seq % n == its rank``.

    A replica counts once its liveliness token exists *and* it sends heartbeats. A token alone,
    spoofed or from a replica that died without its token going, would take a share of the
    frames that nobody detects; after ``ttl_s`` without a heartbeat it is left out and counted.

    ``me``: the replica keeping this set (always a member), or "" for an observer that is none:
    the camera, which applies the same rule to send each live frame to its owner alone.
    """

    def __init__(self, me: str = "", ttl_s: float = 3.0):
        self.me = me
        self.ttl_s = ttl_s
        self._tokens: dict[str, float] = {}
        self._beats: dict[str, float] = {}
        self._lock = threading.Lock()
        self._cache: tuple[float, list[str]] = (-1e9, [me] if me else [])

    def on_token(self, instance: str, alive: bool, now: float) -> None:
        with self._lock:
            if alive:
                self._tokens.setdefault(instance, now)
            else:
                self._tokens.pop(instance, None)
                self._beats.pop(instance, None)
            self._cache = (-1e9, [])

    def on_heartbeat(self, instance: str, now: float) -> None:
        with self._lock:
            if instance in self._tokens:
                if instance not in self._beats:
                    self._cache = (-1e9, [])  # a replica joins the split now
                self._beats[instance] = now

    def members(self, now: float) -> list[str]:
        """The replicas sharing the stream now, in rank order (always including this one, if any)."""
        at, members = self._cache
        if now - at < 0.2:  # a frame's worth of staleness is harmless; a sort per frame is not
            return members
        with self._lock:
            others = [i for i in self._tokens if i != self.me and now - self._beats.get(i, -1e9) <= self.ttl_s]
        members = sorted([self.me, *others] if self.me else others)
        self._cache = (now, members)
        return members

    def owner(self, seq: int, now: float) -> str | None:
        """The replica whose share ``seq`` is (None while there is none)."""
        members = self.members(now)
        return members[seq % len(members)] if members else None

    def owns(self, seq: int, now: float) -> bool:
        return self.owner(seq, now) == self.me

    def silent(self, now: float) -> int:
        """Tokens without heartbeats for longer than ``ttl_s``: left out of the split."""
        with self._lock:
            return sum(
                1
                for i, t in self._tokens.items()
                if i != self.me and now - t > self.ttl_s and now - self._beats.get(i, -1e9) > self.ttl_s
            )
