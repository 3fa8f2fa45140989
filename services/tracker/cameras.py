"""Each camera's life in the tracker: made on its first detections (up to a limit), a new camera
run, the end of its stream, a live camera forgotten once silent; and the Status figures of all of
them. No Zenoh: detections and Status messages come in decoded, output goes to the publisher.
"""

from __future__ import annotations

from collections.abc import Callable, MutableMapping
from dataclasses import dataclass

from services.tracker.byte_tracker import ByteTracker, TrackerConfig
from services.tracker.camera_state import CameraState, TrackerState
from services.tracker.events import EventBuilder
from services.tracker.publish import TrackPublisher
from services.tracker.reorder import FusionOrder, Reorderer
from shared import messages as m
from shared.service import RateLimitedLog


@dataclass(frozen=True)
class CameraPolicy:
    lossless: bool = False
    max_cameras: int = 64
    update_interval_s: float = 5.0
    update_score_delta: float = 0.05
    end_idle_s: float = 1.0
    """Live: after an end of stream, end the tracks once idle this long."""
    camera_ttl_s: float = 300.0
    """Live: forget a camera silent this long."""
    fusion_wait_s: float = 1.0
    """The longest a camera's frame waits for the other cameras' frames of its media time."""
    start_wait_s: float = 0.0
    """After the first frame: hold every camera's frames this long, for cameras started later."""
    fusion_cameras: frozenset[str] = frozenset()
    """The cameras that will come, where known: the start wait ends once each has sent."""


class Cameras:
    """Every camera the tracker follows, in ``state.cameras``.

    Args:
        policy: limits and timings.
        state: the shared tracker state.
        publisher: applies detections and publishes (publish.py).
        tracker_config: each new camera's tracker settings.
        new_reorderer: a fresh reorderer (per camera, and per camera run).
        counters: the service's counters.
        warn: rate-limited warnings.
        on_first_frame: told the seq of the first frame applied after start (checkpoint.py).
    """

    def __init__(
        self,
        policy: CameraPolicy,
        state: TrackerState,
        publisher: TrackPublisher,
        tracker_config: TrackerConfig,
        new_reorderer: Callable[[], Reorderer],
        counters: MutableMapping[str, int],
        warn: RateLimitedLog,
        on_first_frame: Callable[[int], None] = lambda seq: None,
    ):
        self.policy = policy
        self.state = state
        self.publisher = publisher
        self.tracker_config = tracker_config
        self.new_reorderer = new_reorderer
        self.counters = counters
        self.warn = warn
        self.on_first_frame = on_first_frame
        # Every camera's frames are tracked in media-time order (reorder.py): fusion across
        # cameras then sees the same sequence on every machine and layout.
        self.order = FusionOrder(
            self._apply_ordered,
            max_wait_s=policy.fusion_wait_s,
            start_wait_s=policy.start_wait_s,
            cameras=policy.fusion_cameras,
        )

    def _camera(self, camera_id: str) -> CameraState | None:
        cam = self.state.cameras.get(camera_id)
        if cam is not None:
            return cam
        if len(self.state.cameras) >= self.policy.max_cameras:
            self.counters["cameras_refused"] += 1
            self.warn.warning(
                "cameras", f"refused camera {camera_id!r}: already tracking {self.policy.max_cameras} (--max-cameras)"
            )
            return None
        labels: dict[int, str] = {}  # filled from the detections, named in the events
        cam = self.state.cameras[camera_id] = CameraState(
            tracker=ByteTracker(self.tracker_config),
            events=EventBuilder(
                update_interval_s=self.policy.update_interval_s,
                score_delta=self.policy.update_score_delta,
                labels=labels,
            ),
            reorder=self.new_reorderer(),
            labels=labels,
        )
        return cam

    def on_detections(self, msg: m.Detections, now: float) -> int:
        """Take one frame's detections; returns the frames applied (those the reorderer released)."""
        cam = self._camera(msg.camera_id)
        if cam is None:
            return 0
        self.on_first_frame(msg.seq)
        cam.last_activity = now
        if msg.stream != cam.stream:
            self._new_stream(msg.camera_id, cam, msg.stream)
        applied = 0
        if cam.reorder.next_seq is None or msg.seq >= cam.reorder.next_seq:
            cam.received.add(msg.seq)
        for ready in cam.reorder.push(msg.seq, msg, now, msg.instance):
            applied += self.order.take(ready, now)
        return applied

    def _apply_ordered(self, msg: m.Detections) -> None:
        """A frame whose turn came in media-time order: tracked, if its camera is still here."""
        cam = self.state.cameras.get(msg.camera_id)
        if cam is not None:
            cam.received.discard(msg.seq)
            self.publisher.apply(cam, msg)

    def applied_below(self, camera_id: str, cam: CameraState) -> int | None:
        """The seq below which every frame of the camera is tracked (None: none released yet):
        what Acks and checkpoints may count as done. Frames waiting for the media-time order
        are not."""
        if cam.reorder.next_seq is None:
            return None
        return self.order.applied_below(camera_id, cam.reorder.next_seq)

    def on_camera_running(self, camera_id: str) -> None:
        """A camera's Status says it runs: its frames are waited for before later ones are fused."""
        self.order.expect(camera_id)

    def _new_stream(self, camera_id: str, cam: CameraState, stream: str) -> None:
        """The camera started a new run: its seqs start again, so ordering starts again too. What is
        still buffered from the old run goes first; the tracks live on (stamps keep rising)."""
        for ready in cam.reorder.flush():
            self.order.take(ready, cam.last_activity)
        self.order.forget(camera_id)  # the old run's frames are tracked before the new run's
        stats = cam.reorder.stats
        cam.reorder = self.new_reorderer()
        cam.reorder.stats = stats
        # Unique counts are per camera run (a looping file starts a run at each loop), with the
        # runs before kept apart: the same six people seen on every loop are six, not 6 x loops.
        for class_id, n in cam.events.unique_counts().items():
            cam.unique_before[class_id] = cam.unique_before.get(class_id, 0) + n
        cam.events.reset()
        cam.stream = stream
        cam.end_of_stream_seq, cam.flushed, cam.saved_flushed = None, False, False
        cam.frames_tracked, cam.saved_below = 0, 0

    def on_end_of_stream(self, status: m.Status, now: float) -> str | None:
        """A camera's ``end_of_stream`` Status; returns why it was refused (None: taken or not ours)."""
        try:
            last_seq = int(status.info.get("last_seq", "-1"))
        except ValueError:  # free-form info: a well-formed Status may still carry nonsense
            return "last_seq is not an integer"
        cam = self.state.cameras.get(status.info.get("camera_id", status.instance))
        if cam is None or status.info.get("stream", cam.stream) != cam.stream:
            return None  # the end of a run we never saw, or of an older one
        if cam.end_of_stream_seq is None:
            cam.end_of_stream_seq = last_seq
            cam.last_activity = now
        return None

    def tick(self, now: float) -> int:
        """Between inbox items: what the reorder windows release, held events whose wait is over,
        ended streams, forgotten cameras. Returns the frames applied."""
        applied = self.order.tick(now)
        for camera_id, cam in list(self.state.cameras.items()):
            for ready in cam.reorder.pop_ready(now):
                applied += self.order.take(ready, now)
            if cam.held:  # a held event's wait may be over with no new detections
                self.publisher.publish_events(cam, camera_id, [])
            applied += self._maybe_end(camera_id, cam, now)
            if not self.policy.lossless and cam.last_activity and now - cam.last_activity > self.policy.camera_ttl_s:
                self._forget(camera_id, cam)
        return applied

    def _forget(self, camera_id: str, cam: CameraState) -> None:
        """A live camera silent too long: what it still had waiting is tracked, its tracks end."""
        self.order.forget(camera_id)
        self.publisher.flush(camera_id, cam)
        self.state.spatial.forget(camera_id)
        del self.state.cameras[camera_id]
        self.counters["cameras_forgotten"] += 1

    def _maybe_end(self, camera_id: str, cam: CameraState, now: float) -> int:
        """At end of stream, end every track once the last frame is in (or, live, all went quiet)
        and tracked: a frame still waiting for the media-time order is not. Returns the frames
        applied."""
        if cam.end_of_stream_seq is None or cam.flushed:
            return 0
        done = cam.reorder.next_seq is not None and cam.reorder.next_seq > cam.end_of_stream_seq
        if not (done or (not self.policy.lossless and now - cam.last_activity > self.policy.end_idle_s)):
            return 0
        applied = sum(self.order.take(ready, now) for ready in cam.reorder.flush())
        applied += self.order.end(camera_id, now)
        if not self.order.holds(camera_id):
            self.publisher.flush(camera_id, cam)
        return applied

    def fill_order_stats(self, counters: MutableMapping[str, int], gauges: MutableMapping[str, float]) -> None:
        """The media-time order's figures: frames applied late (a camera that joined late), waits
        given up on (a silent camera), frames waiting now."""
        counters["fusion_order_late"] = self.order.stats.late
        counters["fusion_order_waited_out"] = self.order.stats.waited_out
        gauges["fusion_order_held"] = float(self.order.order.pending())

    def reset_counts(self) -> None:
        """Restart the unique counts (a stats query with ``?reset``)."""
        for cam in self.state.cameras.values():
            cam.events.reset()
            cam.unique_before.clear()
        self.state.spatial.reset()
        self.state.dirty = True

    def flush_all(self) -> None:
        """The tracker stops: every frame still waiting is tracked, then every track ends."""
        self.order.flush()
        for camera_id, cam in self.state.cameras.items():
            self.publisher.flush(camera_id, cam)


def fill_stats(
    state: TrackerState, counters: MutableMapping[str, int], gauges: MutableMapping[str, float], info: dict[str, str]
) -> None:
    """The Status figures of every camera: active tracks, reorder counts, tracked frames, ends,
    streams and unique counts (3D cameras: counted once across the cameras of their frame), and
    the zones' counts."""
    cams = state.cameras
    gauges["active_tracks"] = float(sum(len(c.tracker.active_ids()) for c in cams.values()))
    counters["reorder_late"] = sum(c.reorder.stats.late for c in cams.values())
    counters["reorder_gaps"] = sum(c.reorder.stats.gaps for c in cams.values())
    counters["reorder_duplicates"] = sum(c.reorder.stats.duplicates for c in cams.values())
    counters["seq_jumps"] = sum(c.reorder.stats.jumps for c in cams.values())
    # Boxes a frame's cost bound left out (a pile of thousands of overlapping boxes, #26).
    counters["rejected.zenoh.shed_boxes"] = sum(c.tracker.shed_detections for c in cams.values())
    counters["work_done"] = counters["frames_tracked"]
    for camera_id, cam in cams.items():
        counters[f"tracked.{camera_id}"] = cam.frames_tracked
        if cam.end_of_stream_seq is not None:  # relayed: a monitor started after the camera ended
            counters[f"end_seq.{camera_id}"] = cam.end_of_stream_seq
        info[f"stream.{camera_id}"] = cam.stream
        counts = state.spatial.unique_counts(camera_id)  # None: a camera without 3D counts its own
        for class_id, n in (cam.events.unique_counts() if counts is None else counts).items():
            counters[f"unique.{camera_id}.{cam.labels.get(class_id, str(class_id))}"] = n
    if state.zones is not None:
        state.zones.fill_status(counters, gauges)
