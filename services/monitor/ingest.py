"""What the monitor's statistics worker does with each message it receives: decode it, then
count it in the parts that keep it. Pure, no Zenoh: the shell hands it its decoder.

Items, as the shell's callbacks enqueue them:
``("frame", (key, FrameHeader))``, ``("detections" | "tracks" | "camera_info" | "event" |
"zone_event" | "status", sample)`` and ``("token", (key, alive))``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from services.monitor.authority import AuthorityCounts
from services.monitor.book import CameraBook
from services.monitor.events_log import RecordingPointer
from services.monitor.health import FramesWaiting
from services.monitor.metrics import Metrics
from services.monitor.stats import Services
from services.monitor.tally import EventTally
from services.monitor.zone_counts import ZoneCounts
from shared import messages as m

Decode = Callable[[Any, type], Any]
"""``decode(sample, MessageType)``: the message, or None (counted and logged by the decoder)."""
ParseService = Callable[[str], tuple[str, str]]
"""A liveliness key's (service, instance); ValueError for a key that is not one."""


class Ingest:
    """Routes each received item to the parts that count it."""

    def __init__(
        self,
        decode: Decode,
        parse_service: ParseService,
        cameras: CameraBook,
        authority: AuthorityCounts,
        services: Services,
        tally: EventTally,
        recordings: RecordingPointer,
        metrics: Metrics,
        waiting: FramesWaiting,
        zones: ZoneCounts | None = None,
    ):
        self.decode, self.parse_service = decode, parse_service
        self.cameras, self.authority, self.services = cameras, authority, services
        self.tally, self.recordings, self.metrics = tally, recordings, metrics
        self.waiting = waiting
        self.zones = zones
        self._handlers: dict[str, Callable[[Any, int], None]] = {
            "frame": self.on_frame,
            "detections": self.on_detections,
            "tracks": self.on_tracks,
            "camera_info": self.on_camera_info,
            "event": self.on_event,
            "status": self.on_status,
            "zone_event": self.on_zone_event,
            "token": self.on_token,
        }

    def handle(self, kind: str, item: Any, now: int) -> None:
        """One item that arrived at ``now`` (wall-clock ns); ``Refused`` for a camera past the cap."""
        self._handlers[kind](item, now)

    def _camera(self, camera_id: str):
        return self.cameras.camera(camera_id, time.monotonic())

    def on_frame(self, item: tuple[str, m.FrameHeader], now: int) -> None:
        key, header = item
        cam = self._camera(key.rsplit("/", 2)[-2])
        gaps = cam.stages["frame"].seqs.gaps
        since = header.read_ns or header.stamp_ns
        cam.on_frame(header.seq, since, now, header.stream)
        self.waiting.on_frame(cam.camera_id, now)
        self.metrics.stage(cam.camera_id, "frame", (now - since) / 1e9, cam.stages["frame"].seqs.gaps - gaps)

    def on_detections(self, sample: Any, now: int) -> None:
        msg = self.decode(sample, m.Detections)
        if msg is None:
            return
        cam = self._camera(msg.camera_id)
        self.waiting.on_detector()
        if msg.skipped:  # motion gating: not looked at, not detected
            self.authority.count_skipped(msg.camera_id)
            return
        gaps = cam.stages["detections"].seqs.gaps
        cam.on_detections(msg, now)
        self.metrics.inference.labels(msg.camera_id).observe(msg.inference_ms / 1e3)
        since = msg.frame_read_ns or msg.stamp_ns
        self.metrics.stage(msg.camera_id, "detections", (now - since) / 1e9, cam.stages["detections"].seqs.gaps - gaps)

    def on_tracks(self, sample: Any, now: int) -> None:
        msg = self.decode(sample, m.Tracks)
        if msg is None:
            return
        cam = self._camera(msg.camera_id)
        gaps = cam.stages["tracks"].seqs.gaps
        cam.on_tracks(msg, now)
        self.metrics.active_tracks.labels(msg.camera_id).set(cam.active_tracks)
        since = msg.frame_read_ns or msg.stamp_ns
        self.metrics.stage(msg.camera_id, "tracks", (now - since) / 1e9, cam.stages["tracks"].seqs.gaps - gaps)

    def on_camera_info(self, sample: Any, _now: int) -> None:
        info = self.decode(sample, m.CameraInfo)
        if info is not None:
            self._camera(info.camera_id).space.on_camera_info(info)

    def on_event(self, sample: Any, _now: int) -> None:
        event = self.decode(sample, m.TrackEvent)
        if event is not None:
            self.tally.on_event(event)

    def on_zone_event(self, sample: Any, _now: int) -> None:
        event = self.decode(sample, m.ZoneEvent)
        if event is not None and self.zones is not None:
            self.zones.on_event(event)

    def on_status(self, sample: Any, now: int) -> None:
        status = self.decode(sample, m.Status)
        if status is None:
            return
        if self.zones is not None:
            self.zones.on_status(status)
        self.services.on_status(status)
        self.recordings.on_status(status)
        self.authority.on_status(status)
        if (status.service, status.instance) in self.services.by_key:  # series only for those kept
            errors = status.counters.get("decode_errors", 0)
            self.metrics.decode_errors.labels(status.service, status.instance).set(errors)
            self.metrics.service_status(status, self.cameras)  # skipped frames per camera, CPU and RSS
        if status.service == "camera" and status.state == "end_of_stream":
            camera_id = status.info.get("camera_id", status.instance)
            cam = self._camera(camera_id)
            if cam.end_of_stream_seq is None:
                cam.end_of_stream_seq = int(status.info.get("last_seq", "-1"))
                self.cameras.end_seen_ns[camera_id] = now

    def on_token(self, item: tuple[str, bool], now: int) -> None:
        key, alive = item
        try:
            service, instance = self.parse_service(key)
        except ValueError:
            return
        self.services.on_token(service, instance, alive, now)
        st = self.services.by_key.get((service, instance))
        if st is None:
            return  # refused: max_services are tracked (services_refused)
        self.metrics.up.labels(service, instance).set(1 if alive else 0)
        self.metrics.restarts.labels(service, instance).set(st.restarts)
