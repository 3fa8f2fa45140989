"""``visionmesh monitor``: watch every camera and service; dashboard, web view, metrics, log.

Callbacks only enqueue. The monitor never receives frames: it counts them from their headers
(``<prefix>/<camera>/header``) and, only while someone watches the view, asks the camera's
snapshot queryable for one. One worker turns samples into statistics, another draws the view.

Counts that must survive a restart of the monitor come from their authorities: the camera's
end-of-stream status (frames in), the tracker's status (frames tracked, unique objects) and its
event history, which a starting monitor reads back before it handles any live event.
"""

from __future__ import annotations

import contextlib
import json
import queue
import threading
import time
from collections import OrderedDict

import zenoh

from services.monitor.authority import AuthorityCounts
from services.monitor.events_log import EventsLog, RecordingPointer
from services.monitor.health import problems as health_problems
from services.monitor.limits import EventRing, LabelCap, Refused, Registry
from services.monitor.metrics import Metrics
from services.monitor.run_end import RunEnd
from services.monitor.settings import MonitorSettings, parse_http
from services.monitor.stats import CameraStats, Services
from services.monitor.view import AnnotatedView
from services.monitor.web import WebServer
from services.up.checks import check_writable_file
from shared import messages as m
from shared.service import Service, serve
from shared.settings import UsageError, add_flags, load

MAX_EVENT_IDS = 100_000
"""Event ids remembered to drop the duplicates a restarted tracker sends again."""


class Monitor(AnnotatedView, AuthorityCounts, RunEnd):
    """The monitor's Zenoh shell and statistics worker; the annotated view, the authorities'
    counts and the ends of runs are its parts (view.py, authority.py, run_end.py)."""

    def __init__(self, session: zenoh.Session, s: MonitorSettings):
        self.s = s
        self.session = session
        self.svc = Service(session, "monitor", s)
        self.keys = self.svc.keys
        self.lock = threading.Lock()
        self.labels = LabelCap(s.max_labels)
        self._camera_table = Registry(
            s.max_cameras, s.camera_ttl_s, lambda c: CameraStats(c, s.window_s, labels=self.labels)
        )
        self.cameras: dict[str, CameraStats] = self._camera_table.entries
        self.services = Services(s.max_services, s.camera_ttl_s)
        self.metrics = Metrics()
        self.events = EventRing(s.recent_events, int(s.recent_events_mb * 2**20), int(s.max_thumbnail_kb * 1024))
        self.seen_events: OrderedDict[tuple[str, int], None] = OrderedDict()
        self.camera_frames: dict[str, tuple[str, int]] = {}  # camera -> (stream, frames) at its end
        self.tracker_counts: dict[str, dict] = {}  # camera -> what the tracker says it did
        self.skipped: dict[str, int] = {}  # camera -> frames the detectors did not look at (gating)
        self.jpeg: dict[str, bytes] = {}
        self.view_wanted: dict[str, float] = {}  # camera -> when its picture was last asked for
        self.inbox: queue.SimpleQueue = queue.SimpleQueue()
        self.log = EventsLog(s.events_log, int(s.events_log_max_mb * 1024 * 1024)) if s.events_log else None
        self.recordings = RecordingPointer()  # where each logged event is in a running recording
        self.end_seen_ns: dict[str, int] = {}
        self.summary_written = False
        self.web = WebServer(self, *parse_http(s.http), allowed_hosts=s.allowed_hosts) if s.http else None
        self._subs = []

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

    def start(self) -> None:
        k, sess = self.keys, self.session
        if self.web is not None:
            try:
                self.web.start()
            except OSError as exc:
                raise UsageError(f"cannot serve http on {self.s.http}: {exc.strerror or exc}") from None
            if self.web.moved_from is not None:
                self.svc.log.warning(
                    "port %s is taken: serving HTTP on port %s instead", self.web.moved_from, self.web.port
                )
            print(f"visionmesh monitor: live page at {self.web.url}", flush=True)
        self._subs += [
            sess.declare_subscriber(k.header("*"), self._on_header),
            sess.declare_subscriber(k.detections("*"), self._enqueue("detections")),
            sess.declare_subscriber(k.tracks("*"), self._enqueue("tracks")),
            sess.declare_subscriber(k.camera_info("*"), self._enqueue("camera_info")),  # ~1/s: its pose
            sess.declare_subscriber(k.events("*"), self._enqueue("event")),
            sess.declare_subscriber(k.status("*", "*"), self._enqueue("status")),
            sess.liveliness().declare_subscriber(k.liveliness("*", "*"), self._enqueue("token"), history=True),
            sess.declare_queryable(k.monitor_stats(), self._on_stats_query),
        ]
        self._backfill()
        threading.Thread(target=self._stats_worker, name="stats", daemon=True).start()
        threading.Thread(target=self._view_worker, name="view", daemon=True).start()
        self.svc.ready()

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
                if event is not None and self._on_event(event, backfill=True):
                    self.svc.counters["events_backfilled"] += 1

    # -- statistics -------------------------------------------------------------------------------
    def camera(self, camera_id: str) -> CameraStats:
        """Its stats; ``Refused`` (counted: cameras_refused) while ``max_cameras`` are tracked."""
        return self._camera_table.get(camera_id, time.monotonic())

    def _forget_silent_cameras(self) -> None:
        """Cameras silent for ``camera_ttl_s`` go, except a finished run awaiting its summary;
        the bounds' counts go into the status."""
        gone = self._camera_table.expire(
            time.monotonic(), keep=lambda c: c.end_of_stream_seq is not None and not self.summary_written
        )
        for camera_id in gone:
            self.metrics.forget_camera(camera_id)
            for per_camera in (self.jpeg, self.view_wanted, self.end_seen_ns):
                per_camera.pop(camera_id, None)
        self.svc.counters.update(
            cameras_refused=self._camera_table.refused,
            cameras_forgotten=self._camera_table.expired,
            services_refused=self.services.refused,
            labels_capped=self.labels.capped,
            thumbnails_dropped=self.events.thumbnails_dropped,
        )

    def _stats_worker(self) -> None:
        last_expiry = 0.0
        while not self.svc.stop_event.is_set():
            if time.monotonic() - last_expiry >= 1.0:
                last_expiry = time.monotonic()
                with self.lock:
                    self._forget_silent_cameras()
            try:
                kind, item, now = self.inbox.get(timeout=0.2)
            except queue.Empty:
                continue
            with self.lock:
                try:
                    self._handle(kind, item, now)
                except Refused:
                    pass  # counted by the camera table
                except Exception as exc:  # one bad message must not stop the measurements
                    self.svc.counters["handler_errors"] += 1
                    self.svc.warn.warning("handler", f"cannot handle {kind}: {exc!r}")

    def _handle(self, kind: str, item, now: int) -> None:
        if kind == "frame":
            key, header = item
            cam = self.camera(key.rsplit("/", 2)[-2])
            gaps = cam.stages["frame"].seqs.gaps
            cam.on_frame(header.seq, header.read_ns or header.stamp_ns, now, header.stream)
            self.metrics.stage(
                cam.camera_id,
                "frame",
                (now - (header.read_ns or header.stamp_ns)) / 1e9,
                cam.stages["frame"].seqs.gaps - gaps,
            )
        elif kind in ("detections", "tracks"):
            msg = self.svc.decode(item, m.Detections if kind == "detections" else m.Tracks)
            if msg is None:
                return
            cam = self.camera(msg.camera_id)
            if kind == "detections" and msg.skipped:  # motion gating: not looked at, not detected
                self.skipped[msg.camera_id] = self.skipped.get(msg.camera_id, 0) + 1
                return
            gaps = cam.stages[kind].seqs.gaps
            if kind == "detections":
                cam.on_detections(msg, now)
                self.metrics.inference.labels(msg.camera_id).observe(msg.inference_ms / 1e3)
            else:
                cam.on_tracks(msg, now)
                self.metrics.active_tracks.labels(msg.camera_id).set(cam.active_tracks)
            since = msg.frame_read_ns or msg.stamp_ns
            self.metrics.stage(msg.camera_id, kind, (now - since) / 1e9, cam.stages[kind].seqs.gaps - gaps)
        elif kind == "camera_info":
            info = self.svc.decode(item, m.CameraInfo)
            if info is not None:
                self.camera(info.camera_id).space.on_camera_info(info)
        elif kind == "event":
            event = self.svc.decode(item, m.TrackEvent)
            if event is not None:
                self._on_event(event)
        elif kind == "status":
            status = self.svc.decode(item, m.Status)
            if status is None:
                return
            self.services.on_status(status)
            self.recordings.on_status(status)
            self._on_authority(status)
            self.metrics.decode_errors.labels(status.service, status.instance).set(
                status.counters.get("decode_errors", 0)
            )
            self.metrics.service_status(status)  # skipped frames per camera, CPU and RSS
            if status.service == "camera" and status.state == "end_of_stream":
                camera_id = status.info.get("camera_id", status.instance)
                cam = self.camera(camera_id)
                if cam.end_of_stream_seq is None:
                    cam.end_of_stream_seq = int(status.info.get("last_seq", "-1"))
                    self.end_seen_ns[camera_id] = now
        elif kind == "token":
            try:
                service, instance = self.keys.parse_service(item.key_expr)
            except ValueError:
                return
            alive = item.kind == zenoh.SampleKind.PUT
            self.services.on_token(service, instance, alive, now)
            st = self.services.by_key.get((service, instance))
            if st is None:
                return  # refused: max_services are tracked (services_refused)
            self.metrics.up.labels(service, instance).set(1 if alive else 0)
            self.metrics.restarts.labels(service, instance).set(st.restarts)

    def _on_event(self, event: m.TrackEvent, backfill: bool = False) -> bool:
        """Count an event once: a tracker that restarted from a checkpoint publishes the events
        after it again, with the same ids. False for one already counted."""
        ident = (event.tracker, event.event_id)
        if ident in self.seen_events:
            self.svc.counters["events_duplicate"] += 1
            return False
        self.seen_events[ident] = None
        while len(self.seen_events) > MAX_EVENT_IDS:
            self.seen_events.popitem(last=False)
        cam = self.camera(event.camera_id)
        cam.on_event(event)
        self.events.append(event)
        self.metrics.events.labels(event.camera_id, event.kind).inc()
        for label, n in cam.unique_counts().items():
            self.metrics.unique.labels(event.camera_id, label).set(n)
        if self.log is not None:
            self.log.write(event, self.recordings.pointer(event.stamp_ns))
        return True

    def snapshot(self) -> dict:
        now = time.time_ns()
        with self.lock:
            return {
                "stamp_ns": now,
                "cameras": {
                    cid: self._with_authority(cid, cam.snapshot(now)) for cid, cam in sorted(self.cameras.items())
                },
                "services": self.services.snapshot(),
            }

    def health(self) -> list[str]:
        """Why /healthz is 503: each stage down or stalled ([] when healthy)."""
        with self.lock:
            return health_problems(self.services.by_key.values(), time.time_ns())

    def recent_events(self) -> list[m.TrackEvent]:
        with self.lock:
            return list(self.events)

    def close(self) -> None:
        self.svc.stop_event.set()
        for sub in self._subs:
            sub.undeclare()
        if self.web is not None:
            self.web.stop()
        if self.log is not None:
            self.log.close()
        self.svc.close()


def add_arguments(parser) -> None:
    add_flags(parser, MonitorSettings)


def main(args) -> int:
    s = load(MonitorSettings, "monitor", args)
    if s.http:
        parse_http(s.http)
    check_writable_file(s.summary_json, "summary_json")
    check_writable_file(s.events_log, "events_log")
    return serve(s, lambda session: Monitor(session, s))
