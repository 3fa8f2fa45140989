"""The monitor's parts built as the shell builds them, without Zenoh: messages go in as they
are (the decoder is the identity), liveliness as (key, alive)."""

from __future__ import annotations

import threading

from services.monitor.authority import AuthorityCounts
from services.monitor.book import CameraBook
from services.monitor.events_log import RecordingPointer
from services.monitor.health import FramesWaiting, HealthCheck
from services.monitor.ingest import Ingest
from services.monitor.limits import EventRing, LabelCap
from services.monitor.metrics import Metrics
from services.monitor.report import StatsReport
from services.monitor.stats import Services
from services.monitor.tally import EventTally
from shared.keys import Keys


class Parts:
    """Every Zenoh-free part of a monitor, wired as service.py wires them."""

    def __init__(self, max_cameras: int = 64, ttl_s: float = 60.0):
        self.keys = Keys("vm")
        self.counters: dict[str, int] = {}
        self.lock = threading.Lock()
        self.book = CameraBook(max_cameras, ttl_s, 10.0, LabelCap(200))
        self.services = Services(256, ttl_s)
        self.metrics = Metrics()
        self.recent = EventRing(100, 2**20, 2**16)
        self.recordings = RecordingPointer()
        self.now_ns = 0
        self.waiting = FramesWaiting(max_cameras)
        self.authority = AuthorityCounts(self.book, max_cameras)
        self.tally = EventTally(self.book, self.recent, self.metrics, None, self.recordings, self.counters)
        self.ingest = Ingest(
            lambda msg, _type: msg,
            self.keys.parse_service,
            self.book,
            self.authority,
            self.services,
            self.tally,
            self.recordings,
            self.metrics,
            self.waiting,
        )
        self.health = HealthCheck(self.services, self.waiting, self.lock, clock=lambda: self.now_ns)
        self.report = StatsReport(self.book, self.authority, self.services, self.lock)

    def feed(self, kind: str, item, now: int = 0) -> None:
        self.ingest.handle(kind, item, now)

    def token(self, service: str, instance: str, alive: bool = True, now: int = 0) -> None:
        self.feed("token", (self.keys.liveliness(service, instance), alive), now)
