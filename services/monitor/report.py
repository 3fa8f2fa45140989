"""The monitor's stats document (``/api/stats``, ``<prefix>/monitor/stats``, ``visionmesh stats``):
every camera's statistics with its authorities' counts, and every service. Pure, no Zenoh."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

from services.monitor.authority import AuthorityCounts
from services.monitor.book import CameraBook
from services.monitor.detector_counts import QUANTITIES, camera_split, totals
from services.monitor.stats import Services
from services.monitor.zone_counts import ZoneCounts


class StatsReport:
    """``snapshot()`` of what the monitor knows; ``lock`` guards the parts it reads."""

    def __init__(
        self,
        cameras: CameraBook,
        authority: AuthorityCounts,
        services: Services,
        lock: threading.Lock,
        clock: Callable[[], int] = time.time_ns,
        zones: ZoneCounts | None = None,
    ):
        self.cameras, self.authority, self.services = cameras, authority, services
        self.zones = zones
        self.lock, self.clock = lock, clock

    def snapshot(self) -> dict:
        """The stats document, JSON-ready. Each camera's frames are counted in one place each:
        ``frames_detected``, ``frames_gate_skipped`` (the motion gate), ``frames_dropped`` (live
        flow), and ``lost`` what none of them explains; ``detectors``: the three summed over
        every detector and camera; ``zones`` and ``lines``: their counts (zone_counts.py)."""
        now = self.clock()
        with self.lock:
            cameras = {
                cid: self.authority.with_authority(cid, cam.snapshot(now))
                for cid, cam in sorted(self.cameras.stats.items())
            }
            services = self.services.snapshot()
            zones = self.zones.snapshot() if self.zones is not None else {"zones": {}, "lines": {}}
        detectors = totals(services)
        for cid, cam in cameras.items():
            cam.update(camera_split(cid, cam, detectors, len(cameras) == 1))
        return {
            "stamp_ns": now,
            "cameras": cameras,
            "services": services,
            "detectors": {q: sum(detectors.get(q, {}).values()) for q in QUANTITIES},
            **zones,
        }
