"""The tracker service's own parts, in process: ``Cameras`` and ``TrackPublisher`` over one
``TrackerState`` and ``EventHistory``, configured from ``TrackerSettings()`` exactly as
``TrackerService.__init__`` maps them (lossless flow, as ``up --flow lossless`` starts it), with
thumbnails off and ``Outputs`` that collect what the service would publish.
"""

from __future__ import annotations

import logging
import secrets
import time
from collections import defaultdict
from dataclasses import dataclass, field

import msgspec

from services.tracker.byte_tracker import TrackerConfig, warm
from services.tracker.camera_state import TrackerState
from services.tracker.cameras import CameraPolicy, Cameras, fill_stats
from services.tracker.history import EventHistory
from services.tracker.publish import PublishConfig, TrackPublisher
from services.tracker.reorder import Reorderer
from services.tracker.service import TrackerSettings
from services.tracker.spatial import Spatial
from shared import messages as m
from shared.service import RateLimitedLog

LOG = logging.getLogger("visionmesh.track")


@dataclass
class Collected:
    """Where the tracker's ``Outputs`` go: what it published since the last ``take``."""

    tracks: list[m.Tracks] = field(default_factory=list)
    events: list[m.TrackEvent] = field(default_factory=list)

    def take(self) -> tuple[list[m.Tracks], list[m.TrackEvent]]:
        out = (self.tracks, self.events)
        self.tracks, self.events = [], []
        return out


class CollectingOutputs:
    """``services.tracker.publish.Outputs`` into a ``Collected``."""

    def __init__(self, into: Collected):
        self.into = into

    def tracks(self, msg: m.Tracks) -> None:
        self.into.tracks.append(msg)

    def event(self, msg: m.TrackEvent) -> None:
        self.into.events.append(msg)


def lossless_settings() -> TrackerSettings:
    """The tracker's settings in a ``up --flow lossless`` run: its defaults, lossless flow."""
    return msgspec.structs.replace(TrackerSettings(), flow="lossless", thumbnails=False)


class LocalTracker:
    """Detections in (in seq order), Tracks and events out, as the tracker service makes them."""

    def __init__(self, s: TrackerSettings | None = None, instance: str = "track"):
        self.s = s = s or lossless_settings()
        lossless = s.flow == "lossless"
        self.counters: defaultdict[str, int] = defaultdict(int)
        self.state = TrackerState(run_id=f"{instance}#{secrets.token_hex(3)}", spatial=Spatial(s.fusion_tolerance_m))
        self.history = EventHistory(s.history)
        self.collected = Collected()
        self.publisher = TrackPublisher(
            PublishConfig(max_detections=s.max_detections, thumbnails=False),
            self.state,
            CollectingOutputs(self.collected),
            lambda _event: None,  # no state folder: nothing is journalled
            self.history,
            None,
            self.counters,
            lambda: None,
        )
        self.cameras = Cameras(
            CameraPolicy(
                lossless=lossless,
                max_cameras=s.max_cameras,
                update_interval_s=s.update_interval_s,
                update_score_delta=s.update_score_delta,
                end_idle_s=s.end_idle_s,
                camera_ttl_s=s.camera_ttl_s,
            ),
            self.state,
            self.publisher,
            TrackerConfig(
                track_high=s.track_high, new_track=s.new_track, min_hits=s.min_hits, lost_buffer_s=s.lost_buffer_s
            ),
            self._reorderer,
            self.counters,
            RateLimitedLog(LOG),
        )
        warm()  # the service's first-use cost, before the first frame

    def _reorderer(self) -> Reorderer:
        lossless = self.s.flow == "lossless"
        window = self.s.lossless_window_s if lossless else self.s.reorder_window_s
        return Reorderer(window, self.s.reorder_max, wait_for_gaps=lossless)

    def apply(self, msg: m.Detections) -> tuple[list[m.Tracks], list[m.TrackEvent]]:
        """One frame's Detections, as the service's worker handles an inbox item."""
        now = time.monotonic()
        self.cameras.on_detections(msg, now)
        self.cameras.tick(now)
        return self.collected.take()

    def end_of_stream(self, status: m.Status) -> list[m.TrackEvent]:
        """The camera's end-of-stream Status: its tracks end once its last frame is in (the
        service's path); a camera that never got that far (no frames) ends as at the service's
        exit (``Cameras.flush_all``, one camera)."""
        now = time.monotonic()
        refused = self.cameras.on_end_of_stream(status, now)
        if refused is not None:
            raise ValueError(f"end of stream refused: {refused}")
        self.cameras.tick(now)
        camera_id = status.info.get("camera_id", status.instance)
        cam = self.state.cameras.get(camera_id)
        if cam is not None:
            self.publisher.flush(camera_id, cam)  # once: a no-op where the tick ended it
        return self.collected.take()[1]

    def unique(self, camera_id: str) -> dict[str, int]:
        """The unique counts per label of ``camera_id``, as the tracker's Status reports them."""
        counters: defaultdict[str, int] = defaultdict(int)
        fill_stats(self.state, counters, {}, {})
        prefix = f"unique.{camera_id}."
        return {k.removeprefix(prefix): n for k, n in counters.items() if k.startswith(prefix)}
