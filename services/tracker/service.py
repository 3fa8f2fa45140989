"""``visionmesh tracker``: Detections in; Tracks per frame and object events out.

One tracker state per camera. Detections from several replicas are put back in seq order
(reorder.py); events go out reliably and stay in a history that late subscribers can query.
In lossless flow the tracker is the authority on what is done: it checkpoints its state
(durability.py) and its Ack tells the camera which frames it may forget.
"""

from __future__ import annotations

import queue
import secrets
import threading
import time
from collections import deque
from typing import Annotated, Literal

import zenoh
from msgspec import Meta

from services.tracker.byte_tracker import ByteTracker, TrackerConfig, warm
from services.tracker.camera_state import CameraState
from services.tracker.checkpoint import Checkpointing
from services.tracker.durability import CheckpointFile, EventJournal, StateDiskError, state_paths
from services.tracker.events import EventBuilder
from services.tracker.publish import TrackPublishing
from services.tracker.reorder import Reorderer
from services.tracker.spatial import Spatial
from services.tracker.thumbnails import ThumbnailFetcher
from shared import messages as m
from shared.rates import RateWindow
from shared.service import Service, serve
from shared.settings import CommonSettings, add_flags, load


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


class TrackerService(TrackPublishing, Checkpointing):
    """The tracker's Zenoh shell: its inbox, worker loop, cameras and stats; publishing and
    durability are its parts (publish.py, checkpoint.py)."""

    def __init__(self, session: zenoh.Session, s: TrackerSettings):
        self.s = s
        self.session = session
        # A stats query with ?reset restarts the unique counts, on the worker, between frames.
        self.svc = Service(session, "tracker", s, on_reset=lambda: self.inbox.put(("reset", None)))
        self.spatial = Spatial(s.fusion_tolerance_m)  # 3D and one count across cameras (spatial.py)
        self.lossless = s.flow == "lossless"
        self.process_run = secrets.token_hex(4)
        """New on every start, unlike run_id: tells the camera that a checkpoint was restored."""
        self.tracker_config = TrackerConfig(
            track_high=s.track_high, new_track=s.new_track, min_hits=s.min_hits, lost_buffer_s=s.lost_buffer_s
        )
        self.cameras: dict[str, CameraState] = {}
        self.inbox: queue.SimpleQueue = queue.SimpleQueue()
        self.history: deque[m.TrackEvent] = deque(maxlen=s.history)
        self.history_lock = threading.Lock()
        checkpoint_path, journal_path = state_paths(s.state_dir, self.svc.instance)
        self.checkpoint_file = CheckpointFile(checkpoint_path) if s.state_dir else None
        self.journal = EventJournal(journal_path) if s.state_dir else None
        self.restart_note = ""
        try:
            self._restore()  # it rewrites the journal: a full folder shows at once
        except StateDiskError as exc:
            self._state_disk_failed(exc)
        self.dirty = False
        self.last_checkpoint = 0.0
        self.pubs: dict[tuple[str, str], zenoh.Publisher] = {}
        self.ack_pubs: dict[str, zenoh.Publisher] = {}
        self.svc.info["run"] = self.run_id
        k = self.svc.keys
        self.thumbnails = ThumbnailFetcher(session, k, self.inbox, self.svc.counters)
        self._subs = [
            session.declare_subscriber(k.detections("*"), lambda smp: self.inbox.put(("det", smp))),
            session.declare_subscriber(k.status("camera", "*"), lambda smp: self.inbox.put(("status", smp))),
            session.declare_queryable(k.event_history("*"), self._on_history_query),
        ]

    def _reorderer(self) -> Reorderer:
        window = self.s.lossless_window_s if self.lossless else self.s.reorder_window_s
        return Reorderer(window, self.s.reorder_max, wait_for_gaps=self.lossless)

    def _camera(self, camera_id: str) -> CameraState | None:
        state = self.cameras.get(camera_id)
        if state is None:
            if len(self.cameras) >= self.s.max_cameras:
                self.svc.counters["cameras_refused"] += 1
                self.svc.warn.warning(
                    "cameras", f"refused camera {camera_id!r}: already tracking {self.s.max_cameras} (--max-cameras)"
                )
                return None
            labels: dict[int, str] = {}  # filled from the detections, named in the events
            state = self.cameras[camera_id] = CameraState(
                tracker=ByteTracker(self.tracker_config),
                events=EventBuilder(
                    update_interval_s=self.s.update_interval_s, score_delta=self.s.update_score_delta, labels=labels
                ),
                reorder=self._reorderer(),
                labels=labels,
            )
        return state

    # -- callbacks -------------------------------------------------------------------------------
    def _on_history_query(self, query: zenoh.Query) -> None:
        camera = str(query.key_expr).split("/")[-3]
        since = -1
        for part in str(query.parameters).split(";"):
            name, _, value = part.partition("=")
            if name == "since" and value.lstrip("-").isdigit():
                since = int(value)
        with self.history_lock:
            events = [e for e in self.history if e.event_id > since and camera in ("*", e.camera_id)]
        for event in events:
            query.reply(
                self.svc.keys.event_history(event.camera_id),
                m.encode(event),
                encoding=zenoh.Encoding(m.TrackEvent.wire_encoding()),
            )

    # -- the worker ------------------------------------------------------------------------------
    def _state_disk_failed(self, exc: StateDiskError) -> None:
        """The state folder refused a write: what we promised to keep is not kept, so carrying on
        would hang a lossless run or lie after a restart. Say so and exit 70 for the supervisor."""
        self.svc.info["error"] = exc.message
        self.svc.fatal(exc.message)

    def run(self) -> int:
        try:
            return self._run()
        except StateDiskError as exc:  # the last checkpoint, at the end
            self._state_disk_failed(exc)
            return 70

    def _run(self) -> int:
        spent = warm()  # compiled once after an install: before ready, not in the first frame
        if spent > 2.0:
            self.svc.log.info("compiled the tracker's update step in %.0f s (cached for the next start)", spent)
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
                    if self.lossless and self.dirty and now - self.last_checkpoint >= self.s.checkpoint_interval_s:
                        self._checkpoint(now)
                        last_ack = 0.0
                except StateDiskError as exc:  # a full disk is not one bad message
                    self._state_disk_failed(exc)
                if self.lossless and now - last_ack >= 0.25:
                    self._send_acks()
                    last_ack = now
        for camera_id, state in self.cameras.items():
            self._flush(camera_id, state)
        if self.lossless:
            self._checkpoint(time.monotonic())
            self._send_acks()
        if self.journal is not None:
            self.journal.close()
        return 0

    def _handle(self, kind: str | None, sample, now: float) -> int:
        """One inbox item, then whatever the reorder windows release; returns frames applied."""
        applied = 0
        if kind == "det":
            msg = self.svc.decode(sample, m.Detections)
            state = self._camera(msg.camera_id) if msg is not None else None
            if state is not None:
                self._note_first_frame(msg.seq)
                state.last_activity = now
                if msg.stream != state.stream:
                    self._new_stream(state, msg.stream)
                for ready in state.reorder.push(msg.seq, msg, now, msg.instance):
                    self._apply(state, ready)
                    applied += 1
        elif kind == "status":
            self._on_camera_status(sample)
        elif kind == "thumb":
            camera_id, track_id, score, jpeg = sample
            state = self.cameras.get(camera_id)
            best = state.thumbs.get(track_id) if state else None
            if state is not None and jpeg and (best is None or score > best[0]):
                state.thumbs[track_id] = (score, jpeg)
        elif kind == "thumb_done":
            self.thumbnails.done(sample)
        elif kind == "reset":
            for state in self.cameras.values():
                state.events.reset()
                state.unique_before.clear()
            self.spatial.reset()
            for key in [k for k in self.svc.counters if k.startswith(("unique.", "unique_total."))]:
                del self.svc.counters[key]
            self.dirty = True
            self._update_stats()
        for camera_id, state in list(self.cameras.items()):
            for ready in state.reorder.pop_ready(now):
                self._apply(state, ready)
                applied += 1
            if state.held:  # a held event's wait may be over with no new detections
                self._publish_events(state, camera_id, [])
            self._maybe_end(camera_id, state, now)
            if not self.lossless and now - state.last_activity > self.s.camera_ttl_s and state.last_activity:
                self._flush(camera_id, state)
                del self.cameras[camera_id]
                self.svc.counters["cameras_forgotten"] += 1
        return applied

    def _new_stream(self, state: CameraState, stream: str) -> None:
        """The camera started a new run: its seqs start again, so ordering starts again too. What is
        still buffered from the old run goes first; the tracks live on (stamps keep rising)."""
        for ready in state.reorder.flush():
            self._apply(state, ready)
        stats = state.reorder.stats
        state.reorder = self._reorderer()
        state.reorder.stats = stats
        # Unique counts are per camera run (a looping file starts a run at each loop), with the
        # runs before kept apart: the same six people seen on every loop are six, not 6 x loops.
        for class_id, n in state.events.unique_counts().items():
            state.unique_before[class_id] = state.unique_before.get(class_id, 0) + n
        state.events.reset()
        state.stream = stream
        state.end_of_stream_seq, state.flushed, state.saved_flushed = None, False, False
        state.frames_tracked, state.saved_below = 0, 0

    def _on_camera_status(self, sample) -> None:
        status = self.svc.decode(sample, m.Status)
        if status is None or status.state != "end_of_stream":
            return
        try:
            last_seq = int(status.info.get("last_seq", "-1"))
        except ValueError:  # free-form info: a well-formed Status may still carry nonsense
            self.svc.counters["decode_errors"] += 1
            self.svc.warn.warning(
                f"decode:{sample.key_expr}",
                f"rejected message on {sample.key_expr}: Status: last_seq is not an integer",
            )
            return
        state = self.cameras.get(status.info.get("camera_id", status.instance))
        if state is None or status.info.get("stream", state.stream) != state.stream:
            return  # the end of a run we never saw, or of an older one
        if state.end_of_stream_seq is None:
            state.end_of_stream_seq = last_seq
            state.last_activity = time.monotonic()

    def _maybe_end(self, camera_id: str, state: CameraState, now: float) -> None:
        """At end of stream, end every track once the last frame is in (or, live, all went quiet)."""
        if state.end_of_stream_seq is None or state.flushed:
            return
        done = state.reorder.next_seq is not None and state.reorder.next_seq > state.end_of_stream_seq
        if done or (not self.lossless and now - state.last_activity > self.s.end_idle_s):
            for ready in state.reorder.flush():
                self._apply(state, ready)
            self._flush(camera_id, state)

    def _update_stats(self) -> None:
        c, g = self.svc.counters, self.svc.gauges
        g["active_tracks"] = float(sum(len(s.tracker.active_ids()) for s in self.cameras.values()))
        c["reorder_late"] = sum(s.reorder.stats.late for s in self.cameras.values())
        c["reorder_gaps"] = sum(s.reorder.stats.gaps for s in self.cameras.values())
        c["reorder_duplicates"] = sum(s.reorder.stats.duplicates for s in self.cameras.values())
        c["seq_jumps"] = sum(s.reorder.stats.jumps for s in self.cameras.values())
        c["work_done"] = c["frames_tracked"]
        # Only what is already here counts as waiting: a seq the reorderer waits for is the camera's.
        g["work_waiting"] = float(self.inbox.qsize())
        for camera_id, state in self.cameras.items():
            c[f"tracked.{camera_id}"] = state.frames_tracked
            if state.end_of_stream_seq is not None:  # relayed: a monitor started after the camera ended
                c[f"end_seq.{camera_id}"] = state.end_of_stream_seq
            self.svc.info[f"stream.{camera_id}"] = state.stream
            counts = self.spatial.unique_counts(camera_id)  # None: a camera without 3D counts its own
            for class_id, n in (state.events.unique_counts() if counts is None else counts).items():
                c[f"unique.{camera_id}.{state.labels.get(class_id, str(class_id))}"] = n

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self.svc.close()


def add_arguments(parser) -> None:
    add_flags(parser, TrackerSettings)


def main(args) -> int:
    s = load(TrackerSettings, "tracker", args)
    return serve(s, lambda session: TrackerService(session, s))
