"""The tracker's per-camera output: a frame's detections applied to its tracker, and its Tracks
and TrackEvents published, in order, each event journalled before it goes out.

``TrackPublisher`` knows no Zenoh: it is handed an ``Outputs`` (``ZenohOutputs`` in the
service, a list in a test), the journal, the history and the thumbnail fetcher.
"""

from __future__ import annotations

import time
from collections.abc import Callable, MutableMapping
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import zenoh

from services.tracker.camera_state import CameraState, TrackerState
from services.tracker.events import ObjectEvent
from services.tracker.history import EventHistory
from shared import messages as m
from shared.service import Service

THUMBNAIL_WAIT_S = 2.0
"""The longest a 'new' event waits for its object's first thumbnail, which the camera crops:
long enough for a loaded machine's replies (0.5 s missed 72 of 106), and it goes out sooner
once the fetches failed ``thumbnails.MAX_TRIES`` times. Waiting here, rather than sending the
crop in a follow-up event, keeps the events (ids, kinds, counts) the same whatever the timing."""


class Outputs(Protocol):
    """Where Tracks and events go."""

    def tracks(self, msg: m.Tracks) -> None: ...

    def event(self, msg: m.TrackEvent) -> None: ...


class Thumbnails(Protocol):
    """Asks for the crop of a track's box (thumbnails.ThumbnailFetcher)."""

    def request(self, camera_id: str, stream: str, seq: int, track_id: int, score: float, box) -> None: ...

    def gave_up(self, camera_id: str, track_id: int) -> bool: ...

    def why_missing(self, camera_id: str, track_id: int) -> str: ...

    def forget(self, camera_id: str, track_id: int) -> None: ...


class ZenohOutputs:
    """Tracks and events on their keys: events reliable and blocking (never lost), Tracks as the
    flow says. Each publisher is declared on first use."""

    def __init__(self, svc: Service, lossless: bool):
        self.svc = svc
        self.lossless = lossless
        self.pubs: dict[tuple[str, str], zenoh.Publisher] = {}

    def _pub(self, camera_id: str, stream: str) -> zenoh.Publisher:
        pub = self.pubs.get((camera_id, stream))
        if pub is None:
            msg_type = _STREAM_TYPES[stream]
            reliable = stream != "tracks"  # events and zone events are never lost
            pub = self.pubs[(camera_id, stream)] = self.svc.publisher(
                self.svc.keys.stream(camera_id, stream), msg_type, lossless=reliable or self.lossless
            )
        return pub

    def tracks(self, msg: m.Tracks) -> None:
        with self.svc.guard("publish"):
            self._pub(msg.camera_id, "tracks").put(m.encode(msg))

    def event(self, msg: m.TrackEvent) -> None:
        with self.svc.guard("publish"):
            self._pub(msg.camera_id, "events").put(m.encode(msg))

    def zone(self, msg: m.ZoneEvent) -> None:
        with self.svc.guard("publish"):
            self._pub(msg.camera_id, "zones").put(m.encode(msg))


_STREAM_TYPES: dict[str, type[m.Message]] = {"tracks": m.Tracks, "events": m.TrackEvent, "zones": m.ZoneEvent}
"""The message type of each stream the tracker publishes (keys.stream's last part)."""


@dataclass(frozen=True)
class PublishConfig:
    max_detections: int = 300
    """Detections per frame taken (the best): the cost grows with n squared."""
    thumbnails: bool = True


def _tracks(out, labels: dict[int, str]) -> list[m.Track]:
    return [
        m.Track(
            track_id=int(t.track_id),
            class_id=int(t.class_id),
            label=labels.get(int(t.class_id), str(t.class_id)),
            score=float(t.score),
            box=[float(v) for v in t.box],
            velocity=[float(v) for v in t.velocity],
            age_s=float(t.age_s),
            hits=int(t.hits),
            state=t.state,
        )
        for t in out
    ]


class TrackPublisher:
    """Applies each frame's detections to its camera's tracker and publishes what follows.

    Args:
        config: detections cap and thumbnails on/off.
        state: the shared tracker state (event ids, the 3D state, dirty).
        outputs: where Tracks and events go.
        journal: keeps an event before it is published (raises if the state folder refuses).
        history: the published events, for the history queryable.
        thumbnails: asks cameras for crops (None: no thumbnails).
        counters: the service's counters.
        on_counts: called after events that change the unique counts (Status keeps up).
    """

    def __init__(
        self,
        config: PublishConfig,
        state: TrackerState,
        outputs: Outputs,
        journal: Callable[[m.TrackEvent], None],
        history: EventHistory,
        thumbnails: Thumbnails | None,
        counters: MutableMapping[str, int],
        on_counts: Callable[[], None],
    ):
        self.config = config
        self.state = state
        self.outputs = outputs
        self.journal = journal
        self.history = history
        self.thumbnails = thumbnails if config.thumbnails else None
        self.counters = counters
        self.on_counts = on_counts

    def apply(self, cam: CameraState, msg: m.Detections) -> None:
        detections = msg.detections
        if len(detections) > self.config.max_detections:
            self.counters["detections_cut"] += len(detections) - self.config.max_detections
            detections = sorted(detections, key=lambda d: -d.score)[: self.config.max_detections]
        n = len(detections)
        boxes = np.array([d.box for d in detections], np.float32).reshape(n, 4)
        scores = np.fromiter((d.score for d in detections), np.float32, n)
        class_ids = np.fromiter((d.class_id for d in detections), np.int64, n)
        for d in detections:
            cam.labels.setdefault(d.class_id, d.label)
        t0 = time.perf_counter()
        out = cam.tracker.update(boxes, scores, class_ids, msg.stamp_ns)
        tracking_ms = (time.perf_counter() - t0) * 1e3
        events = cam.events.process(out, msg.camera_id, msg.seq, msg.stamp_ns)
        tracks = _tracks(out, cam.labels)
        self.state.spatial.on_tracks(msg, tracks, out.removed)
        zones = self.state.zones
        self.outputs.tracks(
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
        if zones is not None:  # after 3D: ground zones need the positions and fused object ids
            zones.on_tracks(msg.camera_id, msg.seq, msg.stamp_ns, tracks, self.state.run_id)
        self.counters["frames_tracked"] += 1
        cam.frames_tracked += 1
        self.state.dirty = True
        self._ask_thumbnails(cam, msg, out)
        self.publish_events(cam, msg.camera_id, events)

    def _ask_thumbnails(self, cam: CameraState, msg: m.Detections, out) -> None:
        if self.thumbnails is None:
            return
        for t in out:
            best = cam.thumbs.get(int(t.track_id))
            if t.state == "tracked" and (best is None or t.score > best[0] + 0.02):
                self.thumbnails.request(msg.camera_id, msg.stream, msg.seq, int(t.track_id), float(t.score), t.box)

    def on_thumbnail(self, camera_id: str, track_id: int, score: float, jpeg: bytes) -> None:
        """A crop came back: kept if it is the best view of that track so far."""
        cam = self.state.cameras.get(camera_id)
        best = cam.thumbs.get(track_id) if cam else None
        if cam is not None and jpeg and (best is None or score > best[0]):
            cam.thumbs[track_id] = (score, jpeg)

    def _waits(self, cam: CameraState, ev: ObjectEvent, deadline: float, now: float, final: bool) -> bool:
        """A 'new' event without a thumbnail waits for one, until its deadline or until its
        fetches have failed too often."""
        if final or self.thumbnails is None or ev.kind != "new" or ev.track_id in cam.thumbs:
            return False
        return now < deadline and not self.thumbnails.gave_up(ev.camera_id, ev.track_id)

    def publish_events(self, cam: CameraState, camera_id: str, events, final: bool = False) -> None:
        """Publish ``events`` in order; a 'new' one without a thumbnail yet holds back itself and
        what follows it (event ids stay in order) until one exists or its wait is over."""
        now = time.monotonic()
        if self.state.zones is not None:  # the zones as of this frame, however long it is held
            events = [self.state.zones.with_zones(ev) for ev in events]
        cam.held.extend((now + THUMBNAIL_WAIT_S, ev) for ev in events)
        counted = False
        try:
            while cam.held:
                deadline, ev = cam.held[0]
                if deadline == 0.0:  # restored from a checkpoint: wait from now
                    deadline = now + THUMBNAIL_WAIT_S
                    cam.held[0] = (deadline, ev)
                if self._waits(cam, ev, deadline, now, final):
                    return
                cam.held.popleft()
                self._publish_event(cam, camera_id, ev)
                counted = counted or ev.kind == "new"
        finally:
            if counted:  # the unique counts in Status keep up with the events (the monitor shows both)
                self.on_counts()

    def _publish_event(self, cam: CameraState, camera_id: str, ev: ObjectEvent) -> None:
        thumb = cam.thumbs.get(ev.track_id, (0.0, b""))[1]
        note = ""
        if not thumb and self.thumbnails is not None:
            self.counters["events_without_thumbnail"] += 1
            note = self.thumbnails.why_missing(camera_id, ev.track_id)[:200]
        if ev.kind == "end":
            cam.thumbs.pop(ev.track_id, None)
            if self.thumbnails is not None:
                self.thumbnails.forget(camera_id, ev.track_id)
        msg = m.TrackEvent(
            camera_id=camera_id,
            event_id=self.state.event_id,
            tracker=self.state.run_id,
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
            thumbnail_note=note,
            current_zones=list(ev.current_zones),
            entered_zones=list(ev.entered_zones),
        )
        self.state.spatial.on_event(msg)
        self.state.event_id += 1
        self.state.dirty = True
        self.history.append(msg)
        self.journal(msg)
        self.outputs.event(msg)
        self.counters["events_published"] += 1
        self.counters[f"events_{ev.kind}"] += 1

    def flush(self, camera_id: str, cam: CameraState) -> None:
        """End every track of ``cam`` (end of stream, or a camera forgotten), once."""
        if cam.flushed:
            return
        cam.flushed = True
        self.state.dirty = True
        out = cam.tracker.flush()
        if self.state.zones is not None:  # objects inside exit before their tracks' 'end' events
            self.state.zones.end_camera(camera_id, self.state.run_id)
        self.publish_events(cam, camera_id, cam.events.flush(out, camera_id), final=True)
        self.on_counts()
