"""The monitor's annotated web view: a recent frame from the camera with its tracks drawn on it,
drawn only while someone watches. No Zenoh: the shell hands it ``fetch``, which asks the
camera's snapshot queryable for a frame (snapshot_query.py)."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from contextlib import AbstractContextManager

import cv2
import numpy as np

from services.monitor.annotate import annotate
from services.monitor.book import CameraBook
from shared import messages as m

VIEW_IDLE_S = 10.0
"""The annotated view is drawn while its picture was asked for within this long."""

Fetch = Callable[[str, "int | None", str], "tuple[m.FrameHeader, np.ndarray] | None"]
"""``fetch(camera, seq, stream)``: (header, BGR image) of that frame (``seq`` None: the newest), or None."""


class AnnotatedView:
    """Draws each watched camera's latest tracks on a recent frame, ``view_fps`` times a second.

    ``lock`` guards ``cameras`` (the statistics worker writes them); ``guard(what)`` counts and
    logs what a drawing raises."""

    def __init__(
        self,
        cameras: CameraBook,
        lock: threading.Lock,
        fetch: Fetch,
        view_fps: float,
        guard: Callable[[str], AbstractContextManager],
        stop_event: threading.Event,
    ):
        self.cameras, self.lock, self.fetch = cameras, lock, fetch
        self.period = 1.0 / view_fps
        self.guard, self.stop_event = guard, stop_event

    def latest_jpeg(self, camera_id: str) -> bytes | None:
        """The camera's latest annotated picture (None before the first, or for a camera the
        monitor does not know); asking keeps it drawn."""
        with self.lock:
            if camera_id not in self.cameras:
                return None
            self.cameras.view_wanted[camera_id] = time.monotonic()
            return self.cameras.jpeg.get(camera_id)

    def step(self) -> None:
        """One turn of the view worker: wait a period, then draw (nothing once stopped)."""
        if not self.stop_event.wait(self.period):
            self.draw_watched(time.monotonic())

    def draw_watched(self, now: float) -> None:
        """Draw each camera someone watched within ``VIEW_IDLE_S`` (and each once, so that the
        first request finds a picture): drawing costs a snapshot, a decode and a JPEG encode."""
        with self.lock:
            cameras = [
                c
                for c in self.cameras.stats
                if c not in self.cameras.jpeg or now - self.cameras.view_wanted.get(c, -1e18) <= VIEW_IDLE_S
            ]
        for camera_id in cameras:
            with self.guard("view"):
                self.draw(camera_id)

    def draw(self, camera_id: str) -> None:
        """Draw the camera's latest tracks on the frame they belong to (or the newest)."""
        with self.lock:
            cam = self.cameras.get(camera_id)
            if cam is None:
                return
            tracks = cam.last_tracks
            trails = {k: list(v) for k, v in cam.trails.items()}
            distances = cam.space.distances()
            snap = cam.snapshot(time.time_ns())
        got = self.fetch(camera_id, tracks.seq, tracks.stream) if tracks is not None else None
        got = got or self.fetch(camera_id, None, "")
        if got is None:
            return
        header, image = got
        lat = snap.get("latency_ms", {}).get("tracks", {})
        overlay = (
            f"{camera_id} #{header.seq}  {snap.get('stages', {}).get('frame', {}).get('fps', 0):.1f} fps"
            f"  e2e p50 {lat.get('p50', 0):.0f} ms  tracks {snap.get('active_tracks', 0)}"
        )
        shown: list = tracks.tracks if tracks is not None else []
        out = annotate(image, shown, trails, overlay, distances)
        ok, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, 80])
        if ok:
            with self.lock:
                if camera_id in self.cameras:
                    self.cameras.jpeg[camera_id] = buf.tobytes()
