"""``visionmesh tracker``: Detections in; Tracks per frame and object events out.

One tracker state per camera. Detections from several replicas are put back in seq order
(reorder.py); events go out reliably and stay in a history that late subscribers can query.
"""
from __future__ import annotations

import queue
import secrets
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import zenoh

from services.tracker.byte_tracker import ByteTracker, TrackerConfig
from services.tracker.events import EventBuilder
from services.tracker.reorder import Reorderer
from shared import messages as m
from shared.frames import frame_image, jpeg_crop
from shared.service import Service, serve
from shared.settings import CommonSettings, add_flags, doc, load

FRAME_RING = 8
"""Frames held per camera for thumbnails: those newer than the detections being applied."""
THUMBNAIL_WAIT_S = 0.5
"""How long a 'new' event waits for its object's first thumbnail when that frame was missed
(at start-up a camera may not yet route frames to us while the detector already does)."""


class TrackerSettings(CommonSettings, kw_only=True, forbid_unknown_fields=True):
    flow: doc(Literal["live", "lossless"], "lossless: wait for every seq (within the window)") = "live"
    reorder_window_s: doc(float, "longest wait for a missing seq (live)", gt=0) = 0.3
    lossless_window_s: doc(float, "longest wait for a missing seq (lossless)", gt=0) = 5.0
    reorder_max: doc(int, "most messages held for reordering", ge=1) = 64
    history: doc(int, "events kept for the history queryable", ge=1) = 1000
    update_interval_s: doc(float, "'update' events at most this often per object (0: none)", ge=0) = 5.0
    update_score_delta: doc(float, "also an 'update' when the best score rises by this much", ge=0) = 0.05
    thumbnails: doc(bool, "attach a JPEG crop of each object's best view to its events") = True
    end_idle_s: doc(float, "after a camera's end of stream, end its tracks once idle this long", gt=0) = 1.0
    track_high: doc(float, "detections at or above this score start the first association", ge=0, le=1) = TrackerConfig.track_high
    new_track: doc(float, "an unmatched detection needs this score to start a track", ge=0, le=1) = TrackerConfig.new_track
    min_hits: doc(int, "hits before a track is confirmed (and its 'new' event sent)", ge=1) = TrackerConfig.min_hits
    lost_buffer_s: doc(float, "seconds a lost track is kept before it ends", gt=0) = TrackerConfig.lost_buffer_s


@dataclass
class CameraState:
    tracker: ByteTracker
    events: EventBuilder
    reorder: Reorderer
    labels: dict[int, str] = field(default_factory=dict)
    thumbs: dict[int, tuple[float, bytes]] = field(default_factory=dict)
    held: deque = field(default_factory=deque)  # (deadline, event): events not yet published
    stream: str = ""
    end_of_stream_seq: int | None = None
    last_activity: float = 0.0
    flushed: bool = False


class TrackerService:
    def __init__(self, session: zenoh.Session, s: TrackerSettings):
        self.s = s
        self.session = session
        self.svc = Service(session, "tracker", s)
        self.run_id = f"{self.svc.instance}#{secrets.token_hex(3)}"
        self.tracker_config = TrackerConfig(track_high=s.track_high, new_track=s.new_track,
                                            min_hits=s.min_hits, lost_buffer_s=s.lost_buffer_s)
        self.cameras: dict[str, CameraState] = {}
        # Recent frames per camera for thumbnails, (stream, seq, sample), kept apart from
        # CameraState so the frames that arrive before a camera's first detections are kept.
        self.frames: dict[str, deque] = {}
        self.inbox: queue.SimpleQueue = queue.SimpleQueue()
        self.history: deque[m.TrackEvent] = deque(maxlen=s.history)
        self.history_lock = threading.Lock()
        self.event_id = 0
        self.pubs: dict[tuple[str, str], zenoh.Publisher] = {}
        self.svc.on_reset = self.reset_unique
        self.svc.info["run"] = self.run_id
        k = self.svc.keys
        self._subs = [
            session.declare_subscriber(k.detections("*"), lambda smp: self.inbox.put(("det", smp))),
            session.declare_subscriber(k.status("camera", "*"), lambda smp: self.inbox.put(("status", smp))),
            session.declare_queryable(k.event_history("*"), self._on_history_query),
        ]
        if s.thumbnails:
            self._subs.append(session.declare_subscriber(k.frame("*"), self._on_frame))

    def _camera(self, camera_id: str) -> CameraState:
        state = self.cameras.get(camera_id)
        if state is None:
            lossless = self.s.flow == "lossless"
            state = self.cameras[camera_id] = CameraState(
                tracker=ByteTracker(self.tracker_config),
                events=EventBuilder(update_interval_s=self.s.update_interval_s,
                                    score_delta=self.s.update_score_delta),
                reorder=Reorderer(self.s.lossless_window_s if lossless else self.s.reorder_window_s,
                                  self.s.reorder_max, wait_for_gaps=lossless))
        return state

    # -- callbacks -------------------------------------------------------------------------------
    def _on_frame(self, sample: zenoh.Sample) -> None:
        header = m.decode_header(sample.attachment)
        if header is None:
            return
        camera_id = str(sample.key_expr).rsplit("/", 2)[-2]
        ring = self.frames.get(camera_id)
        if ring is None:
            ring = self.frames.setdefault(camera_id, deque(maxlen=FRAME_RING))
        ring.append((header.stream, header.seq, sample))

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
            query.reply(self.svc.keys.event_history(event.camera_id), m.encode(event),
                        encoding=zenoh.Encoding(m.TrackEvent.wire_encoding()))

    def reset_unique(self) -> None:
        """From the stats queryable's thread: the worker does it, between two frames."""
        self.inbox.put(("reset", None))

    # -- the worker ------------------------------------------------------------------------------
    def run(self) -> int:
        self.svc.ready()
        window_t, window_n = time.monotonic(), 0
        while not self.svc.stop_event.is_set():
            try:
                kind, sample = self.inbox.get(timeout=0.05)
            except queue.Empty:
                kind, sample = None, None
            now = time.monotonic()
            try:
                window_n += self._handle(kind, sample, now)
            except Exception as exc:  # one bad message must not take the tracker down
                self.svc.counters["handler_errors"] += 1
                self.svc.warn.warning("handler", f"cannot handle {kind}: {exc!r}")
            if now - window_t >= 1.0:
                self.svc.gauges["fps"] = window_n / (now - window_t)
                window_t, window_n = now, 0
                self._update_stats()
        for camera_id, state in self.cameras.items():
            self._flush(camera_id, state)
        return 0

    def _handle(self, kind: str | None, sample, now: float) -> int:
        """One inbox item, then whatever the reorder windows release; returns frames applied."""
        applied = 0
        if kind == "det":
            msg = self.svc.decode(sample, m.Detections)
            if msg is not None:
                state = self._camera(msg.camera_id)
                state.last_activity = now
                if msg.stream != state.stream:
                    self._new_stream(state, msg.stream, now)
                for ready in state.reorder.push(msg.seq, msg, now, msg.instance):
                    self._apply(state, ready)
                    applied += 1
        elif kind == "status":
            self._on_camera_status(sample)
        elif kind == "reset":
            for state in self.cameras.values():
                state.events.reset()
            for key in [k for k in self.svc.counters if k.startswith("unique.")]:
                del self.svc.counters[key]
            self._update_stats()
        for camera_id, state in self.cameras.items():
            for ready in state.reorder.pop_ready(now):
                self._apply(state, ready)
                applied += 1
            if state.held:  # a held event's wait may be over with no new detections
                self._publish_events(state, camera_id, [])
            self._maybe_end(camera_id, state, now)
        return applied

    def _new_stream(self, state: CameraState, stream: str, now: float) -> None:
        """The camera restarted: its seqs start again, so ordering starts again too. What is
        still buffered from the old run goes first; the tracks live on (stamps are wall-clock)."""
        for ready in state.reorder.flush():
            self._apply(state, ready)
        stats = state.reorder.stats
        state.reorder = Reorderer(state.reorder.max_delay_s, state.reorder.max_count,
                                  wait_for_gaps=state.reorder.wait_for_gaps, stats=stats)
        state.stream = stream
        state.end_of_stream_seq, state.flushed = None, False

    def _on_camera_status(self, sample) -> None:
        status = self.svc.decode(sample, m.Status)
        if status is None or status.state != "end_of_stream":
            return
        try:
            last_seq = int(status.info.get("last_seq", "-1"))
        except ValueError:  # free-form info: a well-formed Status may still carry nonsense
            self.svc.counters["decode_errors"] += 1
            self.svc.warn.warning(f"decode:{sample.key_expr}", f"rejected message on"
                                  f" {sample.key_expr}: Status: last_seq is not an integer")
            return
        state = self._camera(status.info.get("camera_id", status.instance))
        if state.end_of_stream_seq is None:
            state.end_of_stream_seq = last_seq
            state.last_activity = time.monotonic()

    def _maybe_end(self, camera_id: str, state: CameraState, now: float) -> None:
        """At end of stream, end every track once the last frame is in (or all went quiet)."""
        if state.end_of_stream_seq is None or state.flushed:
            return
        done = state.reorder.next_seq is not None and state.reorder.next_seq > state.end_of_stream_seq
        if done or now - state.last_activity > self.s.end_idle_s:
            for ready in state.reorder.flush():
                self._apply(state, ready)
            self._flush(camera_id, state)

    def _apply(self, state: CameraState, msg: m.Detections) -> None:
        n = len(msg.detections)
        boxes = np.array([d.box for d in msg.detections], np.float32).reshape(n, 4)
        scores = np.fromiter((d.score for d in msg.detections), np.float32, n)
        class_ids = np.fromiter((d.class_id for d in msg.detections), np.int64, n)
        for d in msg.detections:
            state.labels.setdefault(d.class_id, d.label)
        t0 = time.perf_counter()
        out = state.tracker.update(boxes, scores, class_ids, msg.stamp_ns)
        tracking_ms = (time.perf_counter() - t0) * 1e3
        events = state.events.process(out, msg.camera_id, msg.seq, msg.stamp_ns)
        tracks = [m.Track(track_id=int(t.track_id), class_id=int(t.class_id),
                          label=state.labels.get(int(t.class_id), str(t.class_id)), score=float(t.score),
                          box=[float(v) for v in t.box], velocity=[float(v) for v in t.velocity],
                          age_s=float(t.age_s), hits=int(t.hits), state=t.state) for t in out]
        self._pub(msg.camera_id, "tracks").put(m.encode(m.Tracks(
            camera_id=msg.camera_id, seq=msg.seq, stamp_ns=msg.stamp_ns, stream=msg.stream,
            detections_publish_ns=msg.publish_ns, tracking_ms=tracking_ms, publish_ns=time.time_ns(),
            tracks=tracks)))
        self.svc.counters["frames_tracked"] += 1
        # Thumbnails after the tracks are out: cropping and JPEG encoding stay off their latency.
        if self.s.thumbnails:
            self._update_thumbnails(state, out, msg)
        self._publish_events(state, msg.camera_id, events)

    def _frame_sample(self, msg: m.Detections):
        """The frame these detections were made on, if still held; older ones are let go."""
        ring = self.frames.get(msg.camera_id)
        if ring is None:
            return None
        # Detections are applied in seq order, so no earlier frame of this stream is needed
        # again: releasing them early also gives their shared-memory buffers back.
        while ring and ring[0][0] == msg.stream and ring[0][1] < msg.seq:
            ring.popleft()
        for stream, seq, sample in list(ring):
            if stream == msg.stream and seq == msg.seq:
                return sample
        return None

    def _update_thumbnails(self, state: CameraState, out, msg: m.Detections) -> None:
        sample = self._frame_sample(msg)
        if sample is None:
            if len(out):
                self.svc.counters["thumbnail_frames_missed"] += 1
            return
        seq = msg.seq
        image = None
        for t in out:
            best = state.thumbs.get(int(t.track_id))
            if best is not None and t.score <= best[0] + 0.02:
                continue
            if image is None:
                frame = self.svc.decode(sample, m.Frame)
                if frame is None:
                    return
                try:
                    image = frame_image(frame)
                except m.DecodeError as exc:  # a JPEG that does not decode
                    self.svc.counters["decode_errors"] += 1
                    self.svc.warn.warning("jpeg", f"rejected frame {frame.camera_id}/{seq}: {exc}")
                    return
            state.thumbs[int(t.track_id)] = (float(t.score), jpeg_crop(image, t.box))

    def _publish_events(self, state: CameraState, camera_id: str, events, final: bool = False) -> None:
        """Publish ``events`` in order; a 'new' one without a thumbnail yet holds back itself and
        what follows it (event ids stay in order) until one exists or its wait is over."""
        now = time.monotonic()
        state.held.extend((now + THUMBNAIL_WAIT_S, ev) for ev in events)
        while state.held:
            deadline, ev = state.held[0]
            if (not final and self.s.thumbnails and ev.kind == "new" and ev.track_id not in state.thumbs
                    and now < deadline):
                return
            state.held.popleft()
            thumb = state.thumbs.get(ev.track_id, (0.0, b""))[1]
            if ev.kind == "end":
                state.thumbs.pop(ev.track_id, None)
            msg = m.TrackEvent(
                camera_id=camera_id, event_id=self.event_id, tracker=self.run_id, kind=ev.kind,
                track_id=ev.track_id, class_id=ev.class_id,
                label=state.labels.get(ev.class_id, str(ev.class_id)), seq=ev.seq, stamp_ns=ev.stamp_ns,
                first_seen_ns=ev.first_seen_ns, last_seen_ns=ev.last_seen_ns, frames_seen=ev.frames_seen,
                best_score=float(ev.best_score), best_box=[float(v) for v in ev.best_box],
                best_seq=ev.best_seq, publish_ns=time.time_ns(), thumbnail_jpeg=thumb)
            self.event_id += 1
            with self.history_lock:
                self.history.append(msg)
            self._pub(camera_id, "events").put(m.encode(msg))
            self.svc.counters["events_published"] += 1
            self.svc.counters[f"events_{ev.kind}"] += 1

    def _flush(self, camera_id: str, state: CameraState) -> None:
        if state.flushed:
            return
        state.flushed = True
        out = state.tracker.flush()
        self._publish_events(state, camera_id, state.events.flush(out, camera_id), final=True)
        self._update_stats()
        self.svc.publish_status()

    def _pub(self, camera_id: str, stream: str) -> zenoh.Publisher:
        pub = self.pubs.get((camera_id, stream))
        if pub is None:
            # Events must never be lost: reliable and blocking. Tracks follow the flow mode.
            lossless = stream == "events" or self.s.flow == "lossless"
            msg_type = m.TrackEvent if stream == "events" else m.Tracks
            pub = self.pubs[(camera_id, stream)] = self.svc.publisher(
                self.svc.keys.stream(camera_id, stream), msg_type, lossless=lossless)
        return pub

    def _update_stats(self) -> None:
        c, g = self.svc.counters, self.svc.gauges
        g["active_tracks"] = float(sum(len(s.tracker.active_ids()) for s in self.cameras.values()))
        c["reorder_late"] = sum(s.reorder.stats.late for s in self.cameras.values())
        c["reorder_gaps"] = sum(s.reorder.stats.gaps for s in self.cameras.values())
        c["reorder_duplicates"] = sum(s.reorder.stats.duplicates for s in self.cameras.values())
        for camera_id, state in self.cameras.items():
            for class_id, n in state.events.unique_counts().items():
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
