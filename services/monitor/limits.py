"""The monitor's bounds: pure, I/O-free containers that cap what hostile but valid traffic can
make it keep, and count what they cut.

- ``Registry``: per-key state (cameras, services) with a cap; an entry silent for ``ttl_s`` is
  dropped, and a new key beyond the cap is refused (``Refused``), so the entries already there
  (the real cameras) keep their state however many invented ones arrive.
- ``LabelCap``: at most ``max_labels`` distinct label values; the rest become ``"other"``.
- ``EventRing``: the recent events the HTTP API serves, bounded in count and in thumbnail bytes.
- ``BoundedMap``: any other per-peer map; past its cap the least recently set entry is evicted
  and counted (``evicted.<what>`` in the monitor's Status).
"""

from __future__ import annotations

from collections import OrderedDict, deque
from collections.abc import Callable, Iterator, MutableMapping
from typing import Generic, TypeVar

K = TypeVar("K")
V = TypeVar("V")
OTHER = "other"


class Refused(Exception):
    """A new key while the registry is full; the caller counts it."""


class Registry(Generic[V]):
    """At most ``cap`` entries; ``get`` refreshes an entry's last-heard time."""

    def __init__(self, cap: int, ttl_s: float, make: Callable[[str], V]):
        self.cap, self.ttl_s, self._make = cap, ttl_s, make
        self.entries: dict[str, V] = {}
        self._heard: dict[str, float] = {}
        self.refused = 0
        self.expired = 0

    def get(self, key: str, now: float) -> V:
        """The entry for ``key``, made if new; ``Refused`` (counted) when full."""
        entry = self.entries.get(key)
        if entry is None:
            if len(self.entries) >= self.cap:
                self.refused += 1
                raise Refused(key)
            entry = self.entries[key] = self._make(key)
        self._heard[key] = now
        return entry

    def expire(self, now: float, keep: Callable[[V], bool] = lambda _: False) -> list[str]:
        """Drop the entries silent for more than ``ttl_s`` (unless ``keep``); their keys."""
        gone = [k for k, t in self._heard.items() if now - t > self.ttl_s and not keep(self.entries[k])]
        for key in gone:
            del self.entries[key], self._heard[key]
        self.expired += len(gone)
        return gone

    def __contains__(self, key: str) -> bool:
        return key in self.entries

    def __len__(self) -> int:
        return len(self.entries)


class BoundedMap(MutableMapping[K, V]):
    """A dict of at most ``cap`` entries: setting a new key past it evicts the least recently set
    one, counted in ``evicted``."""

    def __init__(self, cap: int):
        self.cap = cap
        self.evicted = 0
        self._entries: OrderedDict[K, V] = OrderedDict()

    def __getitem__(self, key: K) -> V:
        return self._entries[key]

    def __setitem__(self, key: K, value: V) -> None:
        if key in self._entries:
            self._entries.move_to_end(key)
        self._entries[key] = value
        while len(self._entries) > self.cap:
            self._entries.popitem(last=False)
            self.evicted += 1

    def __delitem__(self, key: K) -> None:
        del self._entries[key]

    def __iter__(self) -> Iterator[K]:
        return iter(self._entries)

    def __len__(self) -> int:
        return len(self._entries)


class LabelCap:
    """The first ``max_labels`` distinct values pass; later new ones map to ``"other"``."""

    def __init__(self, max_labels: int):
        self.max_labels = max_labels
        self.known: set[str] = set()
        self.capped = 0

    def __call__(self, label: str) -> str:
        if label in self.known:
            return label
        if len(self.known) < self.max_labels:
            self.known.add(label)
            return label
        self.capped += 1
        return OTHER


class EventRing:
    """The last ``max_count`` events, holding at most ``max_bytes`` of thumbnails in all. A
    thumbnail over ``max_thumbnail_bytes`` is not kept (the event is, without it)."""

    def __init__(self, max_count: int, max_bytes: int, max_thumbnail_bytes: int):
        self.max_count, self.max_bytes, self.max_thumbnail_bytes = max_count, max_bytes, max_thumbnail_bytes
        self.events: deque = deque()
        self.bytes = 0
        self.thumbnails_dropped = 0

    def append(self, event) -> None:
        """``event`` needs ``thumbnail_jpeg``; an over-size one is replaced by a copy without it."""
        size = len(event.thumbnail_jpeg)
        if size > self.max_thumbnail_bytes or size > self.max_bytes:
            self.thumbnails_dropped += 1
            event = _without_thumbnail(event)
            size = 0
        self.events.append(event)
        self.bytes += size
        while len(self.events) > self.max_count or self.bytes > self.max_bytes:
            self.bytes -= len(self.events.popleft().thumbnail_jpeg)

    def __iter__(self):
        return iter(self.events)

    def __len__(self) -> int:
        return len(self.events)


def _without_thumbnail(event):
    import msgspec

    return msgspec.structs.replace(event, thumbnail_jpeg=b"")
