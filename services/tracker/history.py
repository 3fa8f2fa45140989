"""The events a tracker published, the latest ``size`` of them, for late subscribers to query.

Written by the tracker's worker, read by the history queryable on a Zenoh thread: every access
takes the lock. No I/O.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Iterable

from shared import messages as m


class EventHistory:
    """A bounded, thread-safe list of published events, oldest first."""

    def __init__(self, size: int):
        self._events: deque[m.TrackEvent] = deque(maxlen=size)
        self._lock = threading.Lock()

    def append(self, event: m.TrackEvent) -> None:
        with self._lock:
            self._events.append(event)

    def extend(self, events: Iterable[m.TrackEvent]) -> None:
        with self._lock:
            self._events.extend(events)

    def since(self, camera: str, event_id: int) -> list[m.TrackEvent]:
        """The events after ``event_id`` of ``camera`` ("*": every camera)."""
        with self._lock:
            return [e for e in self._events if e.event_id > event_id and camera in ("*", e.camera_id)]

    def snapshot(self) -> list[m.TrackEvent]:
        with self._lock:
            return list(self._events)

    def __len__(self) -> int:
        with self._lock:
            return len(self._events)
