"""The monitor's annotated web view: a recent frame from the camera with its tracks drawn on it,
drawn only while someone watches.

A mixin of Monitor (service.py), which owns ``s``, ``svc``, ``session``, ``keys``, ``lock``,
``cameras``, ``jpeg`` and ``view_wanted``.
"""

from __future__ import annotations

import time

import cv2
import numpy as np

from services.monitor.annotate import annotate
from shared import messages as m
from shared.frames import MAX_PIXELS, jpeg_dimensions

VIEW_IDLE_S = 10.0
"""The annotated view is drawn while its picture was asked for within this long."""


class AnnotatedView:
    """The monitor's annotated view (a mixin of Monitor)."""

    def latest_jpeg(self, camera_id: str) -> bytes | None:
        """The camera's latest annotated picture (None before the first); asking keeps it drawn."""
        self.view_wanted[camera_id] = time.monotonic()
        return self.jpeg.get(camera_id)

    def _view_worker(self) -> None:
        period = 1.0 / self.s.view_fps
        while not self.svc.stop_event.wait(period):
            now = time.monotonic()
            with self.lock:
                cameras = list(self.cameras)
            for camera_id in cameras:
                # Drawing costs a snapshot, a decode and a JPEG encode per period: only while
                # someone watches (and once, so that the first request finds a picture).
                seen = self.view_wanted.get(camera_id)
                if camera_id in self.jpeg and (seen is None or now - seen > VIEW_IDLE_S):
                    continue
                with self.svc.guard("view"):
                    self._draw(camera_id)

    def _snapshot(self, camera_id: str, seq: int | None, stream: str):
        """(header, BGR image) of a recent frame from the camera, or None."""
        selector = self.keys.snapshot(camera_id) + (f"?seq={seq};stream={stream}" if seq is not None else "")
        for reply in self.session.get(selector, timeout=0.5):
            if reply.ok is None:
                continue
            header = m.decode_header(reply.ok.attachment)
            payload = reply.ok.payload.to_bytes()
            size = jpeg_dimensions(payload)
            if header is None or size is None or size[0] * size[1] > MAX_PIXELS:
                self.svc.counters["view_rejected"] += 1
                return None
            image = cv2.imdecode(np.frombuffer(payload, np.uint8), cv2.IMREAD_COLOR)
            return (header, image) if image is not None else None
        return None

    def _draw(self, camera_id: str) -> None:
        with self.lock:
            cam = self.cameras.get(camera_id)
            tracks = cam.last_tracks if cam else None
            trails = {k: list(v) for k, v in cam.trails.items()} if cam else {}
            distances = cam.space.distances() if cam else {}
            snap = cam.snapshot(time.time_ns()) if cam else {}
        # The frame the latest tracks belong to, if the camera still has it; else the newest.
        got = self._snapshot(camera_id, tracks.seq, tracks.stream) if tracks is not None else None
        got = got or self._snapshot(camera_id, None, "")
        if got is None:
            return
        header, image = got
        lat = snap.get("latency_ms", {}).get("tracks", {})
        overlay = (
            f"{camera_id} #{header.seq}  {snap.get('stages', {}).get('frame', {}).get('fps', 0):.1f} fps"
            f"  e2e p50 {lat.get('p50', 0):.0f} ms  tracks {snap.get('active_tracks', 0)}"
        )
        shown = tracks.tracks if tracks is not None else []
        out = annotate(image, shown, trails, overlay, distances)
        ok, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, 80])
        if ok:
            self.jpeg[camera_id] = buf.tobytes()
