"""``visionmesh tracker``: Detections in; Tracks per frame and object events out.

One tracker state per camera. Detections from several replicas are put back in seq order
(reorder.py); events go out reliably and stay in a history that late subscribers can query.
In lossless flow the tracker is the authority on what is done: it checkpoints its state
(durability.py) and its Ack tells the camera which frames it may forget.
"""

from __future__ import annotations

import queue
import secrets
import time
from typing import Annotated, Literal

import zenoh
from msgspec import Meta

from services.tracker.byte_tracker import TrackerConfig, warm
from services.tracker.camera_state import TrackerState
from services.tracker.cameras import CameraPolicy, Cameras, fill_stats
from services.tracker.checkpoint import AckSender, Checkpointer
from services.tracker.durability import CheckpointFile, EventJournal, StateDiskError, state_paths
from services.tracker.history import EventHistory
from services.tracker.publish import PublishConfig, TrackPublisher, ZenohOutputs
from services.tracker.reorder import Reorderer
from services.tracker.spatial import Spatial
from services.tracker.thumbnails import ThumbnailFetcher, zenoh_query
from services.tracker.zone_events import TrackerZones, zone_settings
from services.zones.spec import GroundSpec, LineSpec, ZoneSpec
from shared import messages as m
from shared.rates import RateWindow
from shared.service import Service, serve
from shared.settings import CommonSettings, add_flags, load

STATUS_GRACE_S = 0.3
"""Before exiting on a state error: time for the error Status to reach the network."""


class TrackerSettings(CommonSettings, kw_only=True, forbid_unknown_fields=True):
    flow: Annotated[
        Literal["live", "lossless"], Meta(description="lossless: wait for every seq, and acknowledge what is safe")
    ] = "live"
    reorder_window_s: Annotated[float, Meta(description="longest wait for a missing seq (live)", gt=0)] = 0.3
    lossless_window_s: Annotated[
        float,
        Meta(
            description="longest wait for a missing seq (lossless; the camera sends a missing frame again long before)",
            gt=0,
        ),
    ] = 30.0
    reorder_max: Annotated[int, Meta(description="most messages held for reordering", ge=1)] = 256
    history: Annotated[int, Meta(description="events kept for the history queryable", ge=1)] = 1000
    update_interval_s: Annotated[
        float, Meta(description="'update' events at most this often per object (0: none)", ge=0)
    ] = 5.0
    update_score_delta: Annotated[
        float, Meta(description="also an 'update' when the best score rises by this much", ge=0)
    ] = 0.05
    thumbnails: Annotated[bool, Meta(description="attach a JPEG crop of each object's best view to its events")] = True
    end_idle_s: Annotated[
        float, Meta(description="after a camera's end of stream, end its tracks once idle this long", gt=0)
    ] = 1.0
    state_dir: Annotated[
        str,
        Meta(
            description="keep checkpoints and the event journal here, so that a restarted tracker"
            " carries on where it was ('' for none)"
        ),
    ] = ""
    checkpoint_interval_s: Annotated[float, Meta(description="lossless: checkpoint at most this often", gt=0)] = 0.5
    max_cameras: Annotated[int, Meta(description="cameras tracked at once; more are refused and counted", ge=1)] = 64
    max_detections: Annotated[
        int, Meta(description="detections per frame the tracker takes (the best); more are cut and counted", ge=1)
    ] = 300
    camera_ttl_s: Annotated[float, Meta(description="live: forget a camera silent for this long", gt=0)] = 300.0
    track_high: Annotated[
        float, Meta(description="detections at or above this score start the first association", ge=0, le=1)
    ] = TrackerConfig.track_high
    new_track: Annotated[
        float, Meta(description="an unmatched detection needs this score to start a track", ge=0, le=1)
    ] = TrackerConfig.new_track
    min_hits: Annotated[int, Meta(description="hits before a track is confirmed (and its 'new' event sent)", ge=1)] = (
        TrackerConfig.min_hits
    )
    lost_buffer_s: Annotated[float, Meta(description="seconds a lost track is kept before it ends", gt=0)] = (
        TrackerConfig.lost_buffer_s
    )
    fusion_tolerance_m: Annotated[
        float,
        Meta(
            description="3D: tracks of cameras in one base frame this close, with the same label"
            " at the same time, are one object (counted once)",
            ge=0,
        ),
    ] = 0.5
    fusion_wait_s: Annotated[
        float,
        Meta(
            description="live: the longest a camera's frame waits for the other cameras' frames of its"
            " media time, so that frames are fused in media-time order",
            ge=0,
        ),
    ] = 0.3
    lossless_fusion_wait_s: Annotated[
        float,
        Meta(description="lossless: the same wait (a camera that runs sends every frame)", ge=0),
    ] = 10.0
    lossless_start_wait_s: Annotated[
        float,
        Meta(
            description="lossless: after the first frame, hold every camera's frames this long (less once"
            " every running camera has sent), so that a camera started up to this much later is fused"
            " in media-time order too (live: no start wait)",
            ge=0,
        ),
    ] = 10.0
    fusion_cameras: Annotated[
        list[str],
        Meta(
            description="the ids of the cameras whose frames are fused, where known: they are waited for"
            " from the start, and the start wait ends once each has sent (else once each camera whose"
            " Status was seen has)"
        ),
    ] = []
    zones: Annotated[
        list[ZoneSpec],
        Meta(description="zones (the settings file's [[zones]] tables): enter, exit and loiter events and counts"),
    ] = []
    lines: Annotated[
        list[LineSpec], Meta(description="lines (the settings file's [[lines]] tables): cross events, in and out")
    ] = []
    ground: Annotated[
        list[GroundSpec],
        Meta(description="ground planes of cameras without depth (the settings file's [[ground]] tables)"),
    ] = []


ZONE_TABLES = ("zones", "lines", "ground")
"""Settings only a settings file gives (tables, no flags)."""


class TrackerService:
    """The tracker's Zenoh shell: subscriptions into one inbox, one worker that hands each item
    to its part. The parts, each given what it needs: ``Checkpointer`` and ``AckSender``
    (checkpoint.py: restore, checkpoints, journal, Acks), ``TrackPublisher`` (publish.py),
    ``Cameras`` (cameras.py), ``ThumbnailFetcher`` (thumbnails.py), ``EventHistory``."""

    def __init__(self, session: zenoh.Session, s: TrackerSettings):
        self.s = s
        self.session = session
        # A stats query with ?reset restarts the unique counts, on the worker, between frames.
        self.svc = svc = Service(session, "tracker", s, on_reset=lambda: self.inbox.put(("reset", None)))
        self.lossless = s.flow == "lossless"
        self.inbox: queue.SimpleQueue = queue.SimpleQueue()
        self.outputs = ZenohOutputs(svc, self.lossless)
        zones = zone_settings(s.zones, s.lines, s.ground)
        self.state = TrackerState(
            run_id=f"{svc.instance}#{secrets.token_hex(3)}",
            spatial=Spatial(s.fusion_tolerance_m),  # 3D and one count across cameras (spatial.py)
            zones=TrackerZones(zones, self.outputs, svc.counters) if zones.zones or zones.lines else None,
        )
        self.history = EventHistory(s.history)
        checkpoint_path, journal_path = state_paths(s.state_dir, svc.instance)
        self.checkpointer = Checkpointer(
            CheckpointFile(checkpoint_path) if s.state_dir else None,
            EventJournal(journal_path) if s.state_dir else None,
            self._reorderer,
            svc.log,
            svc.counters,
            svc.info,
            s.checkpoint_interval_s,
            applied_below=lambda camera_id, cam: self.cameras.applied_below(camera_id, cam),
        )
        try:
            self.checkpointer.restore(self.state, self.history)  # it rewrites the journal: a full folder shows now
        except StateDiskError as exc:
            self._state_disk_failed(exc)
        svc.info["run"] = self.state.run_id
        self.ack_pubs: dict[str, zenoh.Publisher] = {}
        # New on every start, unlike run_id: tells the camera that a checkpoint was restored.
        self.acks = AckSender(
            self.state,
            secrets.token_hex(4),
            self.checkpointer.durable,
            self._send_ack,
            applied_below=lambda camera_id, cam: self.cameras.applied_below(camera_id, cam),
        )
        k = svc.keys
        self.thumbnails = ThumbnailFetcher(zenoh_query(session), k, self.inbox.put, svc.counters)
        self.publisher = TrackPublisher(
            PublishConfig(max_detections=s.max_detections, thumbnails=s.thumbnails),
            self.state,
            self.outputs,
            self.checkpointer.journal,
            self.history,
            self.thumbnails,
            svc.counters,
            self._counts_changed,
        )
        self.cameras = Cameras(
            CameraPolicy(
                lossless=self.lossless,
                max_cameras=s.max_cameras,
                update_interval_s=s.update_interval_s,
                update_score_delta=s.update_score_delta,
                end_idle_s=s.end_idle_s,
                camera_ttl_s=s.camera_ttl_s,
                fusion_wait_s=s.lossless_fusion_wait_s if self.lossless else s.fusion_wait_s,
                start_wait_s=s.lossless_start_wait_s if self.lossless else 0.0,
                fusion_cameras=frozenset(s.fusion_cameras),
            ),
            self.state,
            self.publisher,
            TrackerConfig(
                track_high=s.track_high, new_track=s.new_track, min_hits=s.min_hits, lost_buffer_s=s.lost_buffer_s
            ),
            self._reorderer,
            svc.counters,
            svc.warn,
            self.checkpointer.note_first_frame,
        )
        self._subs: list = [
            session.declare_subscriber(k.detections("*"), lambda smp: self.inbox.put(("det", smp))),
            session.declare_subscriber(k.status("camera", "*"), lambda smp: self.inbox.put(("status", smp))),
            session.declare_queryable(k.event_history("*"), self._on_history_query),
        ]

    def _reorderer(self) -> Reorderer:
        window = self.s.lossless_window_s if self.lossless else self.s.reorder_window_s
        return Reorderer(window, self.s.reorder_max, wait_for_gaps=self.lossless)

    # -- callbacks (Zenoh threads) ---------------------------------------------------------------
    def _on_history_query(self, query: zenoh.Query) -> None:
        camera = str(query.key_expr).split("/")[-3]
        since = -1
        for part in str(query.parameters).split(";"):
            name, _, value = part.partition("=")
            if name == "since" and value.lstrip("-").isdigit():
                since = int(value)
        for event in self.history.since(camera, since):
            query.reply(
                self.svc.keys.event_history(event.camera_id),
                m.encode(event),
                encoding=zenoh.Encoding(m.TrackEvent.wire_encoding()),
            )

    def _send_ack(self, camera_id: str, ack: m.Ack) -> None:
        pub = self.ack_pubs.get(camera_id)
        if pub is None:
            pub = self.ack_pubs[camera_id] = self.svc.publisher(self.svc.keys.ack(camera_id), m.Ack, express=True)
        with self.svc.guard("publish"):
            pub.put(m.encode(ack))

    def _counts_changed(self) -> None:
        self._update_stats()
        self.svc.publish_status()

    def _state_disk_failed(self, exc: StateDiskError) -> None:
        """The state folder refused a write: what we promised to keep is not kept, so carrying on
        would hang a lossless run or lie after a restart. Say so and exit 70 for the supervisor."""
        self.svc.info["error"] = exc.message
        self.svc.state = "error"
        self.svc.publish_status()
        # fatal() puts it once more and exits at once: a moment for the puts to leave first
        self.svc.stop_event.wait(STATUS_GRACE_S)
        self.svc.fatal(exc.message)

    # -- the worker ------------------------------------------------------------------------------
    def run(self) -> int:
        try:
            return self._run()
        except StateDiskError as exc:  # the last checkpoint, at the end
            self._state_disk_failed(exc)
            return 70

    def _run(self) -> int:
        self.svc.info["starting"] = "warming the tracker"
        warm()  # numpy's first calls, before ready rather than in the first frame (~1 ms: nothing compiles)
        self.svc.info.pop("starting", None)
        self.svc.ready()
        self._send_acks()  # a restored run tells its cameras what it needs again, first thing
        rate = RateWindow()
        last_ack = time.monotonic()
        while not self.svc.stop_event.is_set():
            try:
                kind, sample = self.inbox.get(timeout=0.05)
            except queue.Empty:
                kind, sample = None, None
            now = time.monotonic()
            with self.svc.guard("handler"):  # one bad message must not take the tracker down
                try:
                    fps = rate.tick(self._handle(kind, sample, now))
                    if fps is not None:
                        self.svc.gauges["fps"] = fps
                        self._update_stats()
                    if self.lossless and self.checkpointer.due(self.state, now):
                        self.checkpointer.save(self.state, self.history, now)
                        last_ack = 0.0
                except StateDiskError as exc:  # a full disk is not one bad message
                    self._state_disk_failed(exc)
                if self.lossless and now - last_ack >= 0.25:
                    self._send_acks()
                    last_ack = now
        self.cameras.flush_all()
        if self.lossless:
            self.checkpointer.save(self.state, self.history, time.monotonic())
            self._send_acks()
        self.checkpointer.close()
        return 0

    def _send_acks(self) -> None:
        if self.lossless:
            self.acks.send_all()

    def _handle(self, kind: str | None, sample, now: float) -> int:
        """One inbox item, then whatever the reorder windows release; returns frames applied."""
        applied = 0
        if kind == "det":
            msg = self.svc.decode(sample, m.Detections)
            if msg is not None:
                applied += self.cameras.on_detections(msg, now)
        elif kind == "status":
            self._on_camera_status(sample, now)
        elif kind == "thumb":
            self.publisher.on_thumbnail(*sample)
        elif kind == "thumb_done":
            self.thumbnails.done(*sample)
        elif kind == "reset":
            self.cameras.reset_counts()
            for key in [k for k in self.svc.counters if k.startswith(("unique.", "unique_total."))]:
                del self.svc.counters[key]
            self._update_stats()
        return applied + self.cameras.tick(now)

    def _on_camera_status(self, sample: zenoh.Sample, now: float) -> None:
        status = self.svc.decode(sample, m.Status)
        if status is None:
            return
        if status.state in ("starting", "ready"):  # it runs: fuse none of its media time without it
            self.cameras.on_camera_running(status.info.get("camera_id", status.instance))
            return
        if status.state != "end_of_stream":
            return
        refused = self.cameras.on_end_of_stream(status, now)
        if refused is not None:
            self.svc.counters["decode_errors"] += 1
            self.svc.warn.warning(
                f"decode:{sample.key_expr}", f"rejected message on {sample.key_expr}: Status: {refused}"
            )

    def _update_stats(self) -> None:
        fill_stats(self.state, self.svc.counters, self.svc.gauges, self.svc.info)
        self.cameras.fill_order_stats(self.svc.counters, self.svc.gauges)
        # Only what is already here counts as waiting: a seq the reorderer waits for is the camera's.
        self.svc.gauges["work_waiting"] = float(self.inbox.qsize())

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self.svc.close()


def add_arguments(parser) -> None:
    add_flags(parser, TrackerSettings, skip=ZONE_TABLES)


def main(args) -> int:
    s = load(TrackerSettings, "tracker", args)
    zone_settings(s.zones, s.lines, s.ground)  # a bad zone: one line and exit 2, before any Zenoh
    return serve(s, lambda session: TrackerService(session, s))
