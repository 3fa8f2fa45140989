"""The counts the monitor takes from their authorities, so that a restarted monitor misses
none: the camera's end-of-stream status (frames in) and the tracker's status (frames tracked,
unique objects, the camera's end as the tracker heard it). Pure, no Zenoh.
"""

from __future__ import annotations

import contextlib
import time

from services.monitor.book import CameraBook
from services.monitor.limits import BoundedMap, Refused
from shared import messages as m


class AuthorityCounts:
    """What the camera and the tracker report of each camera, kept per camera in bounded maps;
    ``cameras``: the monitor's book, where the camera's end of stream is noted."""

    def __init__(self, cameras: CameraBook, cap: int):
        self.cameras = cameras
        self.camera_frames: BoundedMap[str, tuple[str, int]] = BoundedMap(cap)  # camera -> (stream, frames)
        self.tracker_counts: BoundedMap[str, dict] = BoundedMap(cap)  # camera -> what the tracker says it did
        self.skipped: BoundedMap[str, int] = BoundedMap(cap)  # camera -> frames the motion gate skipped

    def on_status(self, status: m.Status) -> None:
        """What the camera and the tracker say they did: the counts a restarted monitor missed."""
        if status.service == "tracker":
            for key, value in status.counters.items():
                with contextlib.suppress(Refused):  # a camera beyond max_cameras: counted there
                    self._on_tracker_counter(status, key, value)
        elif status.service == "camera" and status.state == "end_of_stream":
            try:
                frames = int(status.info.get("frames", "-1"))
            except ValueError:
                return
            camera_id = status.info.get("camera_id", status.instance)
            self.camera_frames[camera_id] = (status.info.get("stream", ""), frames)

    def _on_tracker_counter(self, status: m.Status, key: str, value: int) -> None:
        kind, _, rest = key.partition(".")
        if kind == "tracked":
            told = self.tracker_counts.setdefault(rest, {})
            told["tracked"] = value
            told["stream"] = status.info.get(f"stream.{rest}", "")
        elif kind == "end_seq":
            # The camera's end of stream as the tracker heard it: a monitor that started after
            # the camera had ended and gone learns of the end here.
            cam = self.cameras.camera(rest, time.monotonic())
            if cam.end_of_stream_seq is None:
                cam.end_of_stream_seq = value
                self.cameras.end_seen_ns[rest] = time.time_ns()
            self.camera_frames.setdefault(rest, (status.info.get(f"stream.{rest}", ""), value + 1))
        elif kind in ("unique", "unique_total"):
            camera_id, _, label = rest.partition(".")
            self.tracker_counts.setdefault(camera_id, {}).setdefault(kind, {})[label] = value

    def count_skipped(self, camera_id: str) -> None:
        """A Detections the motion gate skipped (not looked at, not detected)."""
        self.skipped[camera_id] = self.skipped.get(camera_id, 0) + 1

    @property
    def evicted(self) -> int:
        """Cameras' counts evicted from the bounded maps (more cameras named than ``cap``)."""
        return self.camera_frames.evicted + self.tracker_counts.evicted + self.skipped.evicted

    def forget(self, camera_id: str) -> None:
        """An evicted camera's counts go with it."""
        for per_camera in (self.camera_frames, self.tracker_counts, self.skipped):
            per_camera.pop(camera_id, None)

    def with_authority(self, camera_id: str, snap: dict) -> dict:
        """A camera's snapshot with the authorities' counts where they know more (a restart)."""
        frames = self.camera_frames.get(camera_id)
        told = self.tracker_counts.get(camera_id, {})
        # The run these counts are about: the one we saw frames of, or, for a monitor that
        # started after the last frame, the one the camera (or the tracker) names.
        cam = self.cameras.get(camera_id)
        seen_stream = cam.stages["frame"].seqs.stream if cam is not None else ""
        stream = seen_stream or (frames[0] if frames else "") or told.get("stream", "")
        if frames is not None and frames[0] in ("", stream) and frames[1] >= 0:
            snap["frames_in"] = max(snap["frames_in"], frames[1])
        same_run = told.get("stream", stream) in ("", stream)
        if same_run and "tracked" in told:
            snap["frames_tracked"] = max(snap["frames_tracked"], told["tracked"])
        # Unique objects: this camera run's (a looping source starts a run per loop) from the
        # tracker when it has told us, and since start from the events and the tracker alike.
        since_start = dict(snap["unique"])
        for label, n in told.get("unique_total", {}).items():
            since_start[label] = max(since_start.get(label, 0), n)
        snap["unique_since_start"] = {k: v for k, v in sorted(since_start.items()) if v}
        if same_run and "unique" in told:
            snap["unique"] = {k: v for k, v in sorted(told["unique"].items()) if v}
        snap["frames_skipped"] = self.skipped.get(camera_id, 0)  # the motion gate's, as seen here
        if snap.get("end_of_stream_seq") is not None:
            snap["lost"] = {**snap["lost"], "frame": snap["end_of_stream_seq"] + 1 - snap["frames_in"]}
        return snap
