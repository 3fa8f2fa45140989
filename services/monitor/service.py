"""``visionmesh monitor``: watch every camera and service; dashboard, web view, metrics, log.

Callbacks only enqueue. The monitor never receives frames: it counts them from their headers
(``<prefix>/<camera>/header``) and, only while someone watches the view, asks the camera's
snapshot queryable for one. One worker turns samples into statistics, another draws the view.

Counts that must survive a restart of the monitor come from their authorities: the camera's
end-of-stream status (frames in), the tracker's status (frames tracked, unique objects) and its
event history, which a starting monitor reads back before it handles any live event.

``Monitor`` is the Zenoh shell. Its parts have no Zenoh and are each built here with what they
need: the book of cameras (book.py), the authorities' counts (authority.py), the services
(stats.py), the frames waiting for a detector and the health verdict (health.py), the event
tally (tally.py), the zone and line counts (zone_counts.py), the routing of messages to them
(ingest.py), the stats document (report.py),
the annotated view (view.py, fed by snapshot_query.py), the metrics (metrics.py) and the web
server (web.py).
"""

from __future__ import annotations

import contextlib
import json
import queue
import threading
import time

import zenoh

from services.monitor.authority import AuthorityCounts
from services.monitor.book import CameraBook
from services.monitor.clips import ClipLinks
from services.monitor.events_log import EventsLog, RecordingPointer
from services.monitor.health import FramesWaiting, HealthCheck
from services.monitor.ingest import Ingest
from services.monitor.limits import EventRing, LabelCap, Refused
from services.monitor.metrics import Metrics
from services.monitor.report import StatsReport
from services.monitor.run_end import RunEnd
from services.monitor.settings import ZONE_FIELDS, MonitorSettings, check_zones, parse_http
from services.monitor.snapshot_query import SnapshotQuery
from services.monitor.stats import Services
from services.monitor.tally import MAX_EVENT_IDS, EventTally
from services.monitor.view import AnnotatedView
from services.monitor.web import WebServer
from services.monitor.zone_counts import ZoneCounts
from shared import messages as m
from shared.checks import check_writable_file
from shared.service import Service, serve
from shared.settings import UsageError, add_flags, load

__all__ = ["MAX_EVENT_IDS", "Monitor", "add_arguments", "main"]


class Monitor:
    """The monitor's Zenoh shell: subscriptions, the stats queryable, the backfill and the two
    workers, over the parts built in ``__init__``; its main loop and end-of-run summary are the
    ``RunEnd`` part (run_end.py)."""

    def __init__(self, session: zenoh.Session, s: MonitorSettings):
        self.s = s
        self.session = session
        self.svc = Service(session, "monitor", s)
        self.keys = self.svc.keys
        self.lock = threading.Lock()
        self.book = CameraBook(s.max_cameras, s.camera_ttl_s, s.window_s, LabelCap(s.max_labels))
        self.metrics = Metrics()
        self.services = Services(s.max_services, s.camera_ttl_s, on_evict=self.metrics.forget_service)
        self.events = EventRing(s.recent_events, int(s.recent_events_mb * 2**20), int(s.max_thumbnail_kb * 1024))
        self.clips = ClipLinks(s.clips, s.clip_format) if s.clips else None  # record --clips: linked, served
        link = self.clips.link if self.clips is not None else None
        self.log = (
            EventsLog(s.events_log, int(s.events_log_max_mb * 1024 * 1024), clip_link=link) if s.events_log else None
        )
        self.recordings = RecordingPointer()  # where each logged event is in a running recording
        self.waiting = FramesWaiting(s.max_cameras)
        self.authority = AuthorityCounts(self.book, s.max_cameras)
        self.tally = EventTally(self.book, self.events, self.metrics, self.log, self.recordings, self.svc.counters)
        self.zones = ZoneCounts(
            s.zones, s.lines, LabelCap(s.max_labels), self.svc.counters, on_zone_event=self._log_zone_event
        )
        self.metrics.watch_zones(self.zone_counts)
        self.ingest = Ingest(
            self.svc.decode,
            self.keys.parse_service,
            self.book,
            self.authority,
            self.services,
            self.tally,
            self.recordings,
            self.metrics,
            self.waiting,
            self.zones,
        )
        self.checks = HealthCheck(self.services, self.waiting, self.lock)
        self.report = StatsReport(self.book, self.authority, self.services, self.lock, zones=self.zones)
        fetch = SnapshotQuery(session, self.keys, self.svc.counters)
        self.view = AnnotatedView(self.book, self.lock, fetch, s.view_fps, self.svc.guard, self.svc.stop_event)
        self.inbox: queue.SimpleQueue = queue.SimpleQueue()
        self.web = WebServer(self, *parse_http(s.http), allowed_hosts=s.allowed_hosts) if s.http else None
        self._subs: list = []
        self._workers: list[threading.Thread] = []
        self._last_expiry = 0.0
        self.cameras = self.book.stats
        self.run_end = RunEnd(
            s,
            self.svc,
            self.lock,
            self.book.stats,
            self.authority.tracker_counts,
            self.book.end_seen_ns,
            self.services,
            self.snapshot,
        )

    def run(self) -> int:
        return self.run_end.run(self.start)

    # -- what the run end and the web server read --------------------------------------------------
    def snapshot(self) -> dict:
        return self.report.snapshot()

    def health(self) -> list[str]:
        """Why /healthz is 503: each stage down or stalled ([] when healthy)."""
        return self.checks.reasons()

    def zone_counts(self) -> dict:
        """Each zone's and line's counts (``ZoneCounts.snapshot``)."""
        with self.lock:
            return self.zones.snapshot()

    def zone_geometry(self) -> dict:
        """``/api/zones``: each zone's and line's shape with its counts."""
        with self.lock:
            return self.zones.geometry()

    def _log_zone_event(self, event: m.ZoneEvent) -> None:
        if self.log is not None:
            self.log.write_zone(event, self.recordings.pointer(event.stamp_ns))

    def recent_events(self) -> list[m.TrackEvent]:
        with self.lock:
            return list(self.events)

    def latest_jpeg(self, camera_id: str) -> bytes | None:
        return self.view.latest_jpeg(camera_id)

    # -- callbacks: enqueue only -------------------------------------------------------------------
    def _enqueue(self, kind: str):
        def callback(sample: zenoh.Sample) -> None:
            self.inbox.put((kind, sample, time.time_ns()))

        return callback

    def _on_header(self, sample: zenoh.Sample) -> None:
        header = m.decode_header(sample.payload)
        if header is None:
            self.svc.counters["decode_errors"] += 1
            return
        self.inbox.put(("frame", (str(sample.key_expr), header), time.time_ns()))

    def _on_token(self, sample: zenoh.Sample) -> None:
        alive = sample.kind == zenoh.SampleKind.PUT
        self.inbox.put(("token", (str(sample.key_expr), alive), time.time_ns()))

    def start(self) -> None:
        k, sess = self.keys, self.session
        if self.web is not None:
            self._start_web(self.web)
        self._subs += [
            sess.declare_subscriber(k.header("*"), self._on_header),
            sess.declare_subscriber(k.detections("*"), self._enqueue("detections")),
            sess.declare_subscriber(k.tracks("*"), self._enqueue("tracks")),
            sess.declare_subscriber(k.camera_info("*"), self._enqueue("camera_info")),  # ~1/s: its pose
            sess.declare_subscriber(k.events("*"), self._enqueue("event")),
            sess.declare_subscriber(k.zones("*"), self._enqueue("zone_event")),
            sess.declare_subscriber(k.status("*", "*"), self._enqueue("status")),
            sess.liveliness().declare_subscriber(k.liveliness("*", "*"), self._on_token, history=True),
            sess.declare_queryable(k.monitor_stats(), self._on_stats_query),
        ]
        self._backfill()
        # Each message's and each drawing's failure is counted on its own (handler_errors,
        # view_errors); the workers' own names count only what escapes a whole turn.
        self._workers = [self.svc.worker("stats", self._stats_step), self.svc.worker("view_worker", self.view.step)]
        self.svc.ready()

    def _start_web(self, web: WebServer) -> None:
        try:
            web.start()
        except OSError as exc:
            raise UsageError(f"cannot serve http on {self.s.http}: {exc.strerror or exc}") from None
        if web.moved_from is not None:
            self.svc.log.warning("port %s is taken: serving HTTP on port %s instead", web.moved_from, web.port)
        print(f"visionmesh monitor: live page at {web.url}", flush=True)

    def _on_stats_query(self, query: zenoh.Query) -> None:
        query.reply(query.key_expr, json.dumps(self.snapshot()), encoding=zenoh.Encoding("application/json"))

    def _backfill(self) -> None:
        """Every tracker's event history, counted (and logged) before any live event is handled:
        a restarted monitor's counts start where the last one's were."""
        # Each event is its own reply on one key: without consolidation off, only the last arrives.
        for reply in self.session.get(
            self.keys.event_history("*"), timeout=3.0, consolidation=zenoh.ConsolidationMode.NONE
        ):
            if not reply.ok:
                continue
            event = self.svc.decode(reply.ok, m.TrackEvent)
            with contextlib.suppress(Refused):  # a camera beyond max_cameras: counted there
                if event is not None and self.tally.on_event(event):
                    self.svc.counters["events_backfilled"] += 1

    # -- statistics -------------------------------------------------------------------------------
    def _forget_silent_cameras(self) -> None:
        """Cameras silent for ``camera_ttl_s`` go, except a finished run awaiting its summary;
        the bounds' counts go into the status."""
        gone = self.book.expire(
            time.monotonic(), keep=lambda c: c.end_of_stream_seq is not None and not self.run_end.summary_written
        )
        for camera_id in gone:
            self.metrics.forget_camera(camera_id)
            self.authority.forget(camera_id)
        self.svc.counters.update(self._bounds())

    def _bounds(self) -> dict[str, int]:
        """What each bound cut: refused, capped, dropped, and evicted per map (``evicted.<what>``)."""
        return {
            **self.book.counters(),
            "services_refused": self.services.refused,
            "thumbnails_dropped": self.events.thumbnails_dropped,
            "evicted.services": self.services.evicted,
            "evicted.camera_counts": self.authority.evicted,
            "evicted.event_ids": self.tally.evicted,
            "evicted.recorders": self.recordings.recorders.evicted,
            "evicted.tracker_runs": self.log.evicted if self.log is not None else 0,
        }

    def _stats_step(self) -> None:
        """One turn of the statistics worker: the expiry once a second, then one message."""
        if time.monotonic() - self._last_expiry >= 1.0:
            self._last_expiry = time.monotonic()
            with self.lock:
                self._forget_silent_cameras()
        try:
            kind, item, now = self.inbox.get(timeout=0.2)
        except queue.Empty:
            return
        with self.lock:
            try:
                self.ingest.handle(kind, item, now)
            except Refused:
                pass  # counted by the camera book
            except Exception as exc:  # one bad message must not stop the measurements
                self.svc.counters["handler_errors"] += 1
                self.svc.warn.warning("handler", f"cannot handle {kind}: {exc!r}")

    def close(self) -> None:
        self.svc.stop_event.set()
        for sub in self._subs:
            sub.undeclare()
        for thread in self._workers:
            thread.join(timeout=2)
        if self.web is not None:
            self.web.stop()
        if self.log is not None:
            self.log.close()
        self.svc.close()


def add_arguments(parser) -> None:
    add_flags(parser, MonitorSettings, skip=ZONE_FIELDS)


def main(args) -> int:
    s = load(MonitorSettings, "monitor", args)
    check_zones(s)
    if s.http:
        parse_http(s.http)
    check_writable_file(s.summary_json, "summary_json")
    check_writable_file(s.events_log, "events_log")
    return serve(s, lambda session: Monitor(session, s))
