"""The monitor's count of track events: each event once (by tracker run and id), into its
camera's stats, the recent events, the metrics and the events log. Pure, no Zenoh."""

from __future__ import annotations

import time
from collections import OrderedDict

from services.monitor.book import CameraBook
from services.monitor.events_log import EventsLog, RecordingPointer
from services.monitor.limits import EventRing
from services.monitor.metrics import Metrics
from shared import messages as m

MAX_EVENT_IDS = 100_000
"""Event ids remembered to drop the duplicates a restarted tracker sends again."""


class EventTally:
    """Counts each track event once. ``log``: the events log (None for none); ``recordings``:
    where a running recording is, for the log's pointer; ``counters``: the Status counters."""

    def __init__(
        self,
        cameras: CameraBook,
        recent: EventRing,
        metrics: Metrics,
        log: EventsLog | None,
        recordings: RecordingPointer,
        counters: dict[str, int],
        max_ids: int = MAX_EVENT_IDS,
    ):
        self.cameras, self.recent, self.metrics = cameras, recent, metrics
        self.log, self.recordings, self.counters = log, recordings, counters
        self.max_ids = max_ids
        self.seen: OrderedDict[tuple[str, int], None] = OrderedDict()
        self.evicted = 0

    def on_event(self, event: m.TrackEvent) -> bool:
        """Count an event once: a tracker that restarted from a checkpoint publishes the events
        after it again, with the same ids. False for one already counted; ``Refused`` for a
        camera beyond the book's cap."""
        ident = (event.tracker, event.event_id)
        if ident in self.seen:
            self.counters["events_duplicate"] = self.counters.get("events_duplicate", 0) + 1
            return False
        cam = self.cameras.camera(event.camera_id, time.monotonic())
        self.seen[ident] = None
        while len(self.seen) > self.max_ids:
            self.seen.popitem(last=False)
            self.evicted += 1
        cam.on_event(event)
        self.recent.append(event)
        self.metrics.events.labels(event.camera_id, event.kind).inc()
        for label, n in cam.unique_counts().items():
            self.metrics.unique.labels(event.camera_id, label).set(n)
        if self.log is not None:
            self.log.write(event, self.recordings.pointer(event.stamp_ns))
        return True
