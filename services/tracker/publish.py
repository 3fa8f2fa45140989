"""The tracker service's per-camera output: a frame's detections applied to its tracker, and
its Tracks and TrackEvents published.

A mixin of TrackerService (service.py), which owns ``s``, ``svc``, ``spatial``, ``journal``,
``thumbnails``, ``history`` (under ``history_lock``), ``event_id``, ``run_id``, ``dirty``,
``lossless`` and ``pubs``, and answers ``_update_stats``.
"""

from __future__ import annotations

import time

import numpy as np
import zenoh

from services.tracker.camera_state import CameraState
from shared import messages as m

THUMBNAIL_WAIT_S = 0.5
"""How long a 'new' event waits for its object's first thumbnail, which the camera crops."""


class TrackPublishing:
    """Detections applied, Tracks and events published (a mixin of TrackerService)."""

    def _apply(self, state: CameraState, msg: m.Detections) -> None:
        detections = msg.detections
        if len(detections) > self.s.max_detections:  # the best ones: the cost grows with n squared
            self.svc.counters["detections_cut"] += len(detections) - self.s.max_detections
            detections = sorted(detections, key=lambda d: -d.score)[: self.s.max_detections]
        n = len(detections)
        boxes = np.array([d.box for d in detections], np.float32).reshape(n, 4)
        scores = np.fromiter((d.score for d in detections), np.float32, n)
        class_ids = np.fromiter((d.class_id for d in detections), np.int64, n)
        for d in detections:
            state.labels.setdefault(d.class_id, d.label)
        t0 = time.perf_counter()
        out = state.tracker.update(boxes, scores, class_ids, msg.stamp_ns)
        tracking_ms = (time.perf_counter() - t0) * 1e3
        events = state.events.process(out, msg.camera_id, msg.seq, msg.stamp_ns)
        tracks = [
            m.Track(
                track_id=int(t.track_id),
                class_id=int(t.class_id),
                label=state.labels.get(int(t.class_id), str(t.class_id)),
                score=float(t.score),
                box=[float(v) for v in t.box],
                velocity=[float(v) for v in t.velocity],
                age_s=float(t.age_s),
                hits=int(t.hits),
                state=t.state,
            )
            for t in out
        ]
        self.spatial.on_tracks(msg, tracks, out.removed)
        with self.svc.guard("publish"):
            self._pub(msg.camera_id, "tracks").put(
                m.encode(
                    m.Tracks(
                        camera_id=msg.camera_id,
                        seq=msg.seq,
                        stamp_ns=msg.stamp_ns,
                        stream=msg.stream,
                        detections_publish_ns=msg.publish_ns,
                        tracking_ms=tracking_ms,
                        publish_ns=time.time_ns(),
                        frame_read_ns=msg.frame_read_ns,
                        tracks=tracks,
                    )
                )
            )
        self.svc.counters["frames_tracked"] += 1
        state.frames_tracked += 1
        self.dirty = True
        if self.s.thumbnails:
            for t in out:
                best = state.thumbs.get(int(t.track_id))
                if t.state == "tracked" and (best is None or t.score > best[0] + 0.02):
                    self.thumbnails.request(msg.camera_id, msg.stream, msg.seq, int(t.track_id), float(t.score), t.box)
        self._publish_events(state, msg.camera_id, events)

    def _publish_events(self, state: CameraState, camera_id: str, events, final: bool = False) -> None:
        """Publish ``events`` in order; a 'new' one without a thumbnail yet holds back itself and
        what follows it (event ids stay in order) until one exists or its wait is over."""
        now = time.monotonic()
        state.held.extend((now + THUMBNAIL_WAIT_S, ev) for ev in events)
        counted = False
        try:
            while state.held:
                deadline, ev = state.held[0]
                if deadline == 0.0:  # restored from a checkpoint: wait from now
                    deadline = now + THUMBNAIL_WAIT_S
                    state.held[0] = (deadline, ev)
                if (
                    not final
                    and self.s.thumbnails
                    and ev.kind == "new"
                    and ev.track_id not in state.thumbs
                    and now < deadline
                ):
                    return
                state.held.popleft()
                thumb = state.thumbs.get(ev.track_id, (0.0, b""))[1]
                if not thumb and self.s.thumbnails:
                    self.svc.counters["events_without_thumbnail"] += 1
                if ev.kind == "end":
                    state.thumbs.pop(ev.track_id, None)
                msg = m.TrackEvent(
                    camera_id=camera_id,
                    event_id=self.event_id,
                    tracker=self.run_id,
                    kind=ev.kind,
                    track_id=ev.track_id,
                    class_id=ev.class_id,
                    label=ev.label,
                    seq=ev.seq,
                    stamp_ns=ev.stamp_ns,
                    first_seen_ns=ev.first_seen_ns,
                    last_seen_ns=ev.last_seen_ns,
                    frames_seen=ev.frames_seen,
                    best_score=float(ev.best_score),
                    best_box=[float(v) for v in ev.best_box],
                    best_seq=ev.best_seq,
                    publish_ns=time.time_ns(),
                    thumbnail_jpeg=thumb,
                )
                self.spatial.on_event(msg)
                self.event_id += 1
                self.dirty = True
                with self.history_lock:
                    self.history.append(msg)
                if self.journal is not None:
                    self.journal.append(msg)
                with self.svc.guard("publish"):
                    self._pub(camera_id, "events").put(m.encode(msg))
                self.svc.counters["events_published"] += 1
                self.svc.counters[f"events_{ev.kind}"] += 1
                counted = counted or ev.kind == "new"
        finally:
            if counted:  # the unique counts in Status keep up with the events (the monitor shows both)
                self._update_stats()
                self.svc.publish_status()

    def _flush(self, camera_id: str, state: CameraState) -> None:
        if state.flushed:
            return
        state.flushed = True
        self.dirty = True
        out = state.tracker.flush()
        self._publish_events(state, camera_id, state.events.flush(out, camera_id), final=True)
        self._update_stats()
        self.svc.publish_status()

    def _pub(self, camera_id: str, stream: str) -> zenoh.Publisher:
        pub = self.pubs.get((camera_id, stream))
        if pub is None:
            # Events must never be lost: reliable and blocking. Tracks follow the flow mode.
            lossless = stream == "events" or self.lossless
            msg_type = m.TrackEvent if stream == "events" else m.Tracks
            pub = self.pubs[(camera_id, stream)] = self.svc.publisher(
                self.svc.keys.stream(camera_id, stream), msg_type, lossless=lossless
            )
        return pub
