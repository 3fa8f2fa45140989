"""The monitor's book of cameras: each camera's statistics and what else it keeps per camera
(its latest annotated picture, when that was last asked for, when its end of stream came), all
bounded together. Pure, no Zenoh.

A new camera beyond ``max_cameras`` is refused (``Refused``, counted in ``cameras_refused``), so
invented cameras cannot push the real ones out; a camera silent for ``camera_ttl_s`` is evicted
with everything kept for it (``evicted.cameras``).
"""

from __future__ import annotations

from collections.abc import Callable

from services.monitor.limits import BoundedMap, LabelCap, Registry
from services.monitor.stats import CameraStats


class CameraBook:
    """Every camera's ``CameraStats`` and its side state, at most ``cap`` cameras."""

    def __init__(self, cap: int, ttl_s: float, window_s: float, labels: LabelCap):
        self.labels = labels
        self.registry: Registry[CameraStats] = Registry(
            cap, ttl_s, lambda c: CameraStats(c, window_s, labels=self.labels)
        )
        self.stats: dict[str, CameraStats] = self.registry.entries
        self.jpeg: BoundedMap[str, bytes] = BoundedMap(cap)
        self.view_wanted: BoundedMap[str, float] = BoundedMap(cap)  # camera -> when its picture was asked for
        self.end_seen_ns: BoundedMap[str, int] = BoundedMap(cap)  # camera -> when its end of stream came

    def camera(self, camera_id: str, now: float) -> CameraStats:
        """Its stats (``now``: monotonic seconds, its last-heard time); ``Refused`` when full."""
        return self.registry.get(camera_id, now)

    def get(self, camera_id: str) -> CameraStats | None:
        """Its stats if the camera is known, without refreshing it."""
        return self.stats.get(camera_id)

    def expire(self, now: float, keep: Callable[[CameraStats], bool]) -> list[str]:
        """Evict the cameras silent for ``ttl_s`` (unless ``keep``) with their side state; their ids."""
        gone = self.registry.expire(now, keep)
        for camera_id in gone:
            for per_camera in (self.jpeg, self.view_wanted, self.end_seen_ns):
                per_camera.pop(camera_id, None)
        return gone

    def counters(self) -> dict[str, int]:
        """What the bounds cut, for the Status."""
        evicted_views = self.jpeg.evicted + self.view_wanted.evicted + self.end_seen_ns.evicted
        return {
            "cameras_refused": self.registry.refused,
            "cameras_forgotten": self.registry.expired,
            "evicted.cameras": self.registry.expired,
            "evicted.camera_views": evicted_views,
            "labels_capped": self.labels.capped,
        }

    def __contains__(self, camera_id: object) -> bool:
        return camera_id in self.stats

    def __len__(self) -> int:
        return len(self.stats)
