"""Frame sources: video file, image folder, webcam, network stream, synthetic pattern.

Every source yields BGR images through ``read()``; pacing, encoding and publishing belong to
the camera service. Problems with what the user named raise ``UsageError`` (one line, exit 2);
problems met while running (a corrupt frame, a dropped stream) raise ``SourceError`` so the
service can count them, reconnect, or report them.
"""

from __future__ import annotations

import contextlib
import math
import os
import re
import time
from pathlib import Path

import cv2
import numpy as np

# The base types live in services/sources/base.py, where the other sources import them from (no
# import goes round through open_source); the camera and the tools still import them from here.
from services.sources.base import EndOfStream, Source, SourceError, SourceInfo
from shared.settings import UsageError

IMAGE_SUFFIXES = {".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp", ".ppm", ".pgm", ".pnm"}
STREAM_SCHEMES = ("rtsp://", "rtsps://", "http://", "https://", "rtmp://", "udp://", "tcp://")


def redact(spec: str) -> str:
    """``spec`` with a URL's password masked (rtsp://user:***@host/...): it goes into logs,
    errors and the Status heartbeat, which anyone on the Zenoh network can read."""
    return re.sub(r"^([a-z][a-z0-9+.-]*://[^/@:]*):[^/@]*@", r"\1:***@", spec, flags=re.IGNORECASE)


MAX_SYNTHETIC_PIXELS = 4096 * 4096
"""A synthetic frame at most this big (shared.frames.MAX_PIXELS, which consumers decode)."""


@contextlib.contextmanager
def opencv_quiet():
    """OpenCV's own log silenced while we probe a device: its warnings (about ten lines for a
    missing webcam) would precede our one-line error. Scoped, so nothing else loses them."""
    level = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    try:
        yield
    finally:
        cv2.utils.logging.setLogLevel(level)


class SyntheticSource(Source):
    """Deterministic moving shapes with the frame number drawn in: tests need no assets."""

    def __init__(self, width: int = 640, height: int = 480, fps: float = 30.0):
        self.width, self.height = width, height
        self.index = 0
        self.info = SourceInfo("synthetic", fps, None)

    def read(self) -> np.ndarray:
        i = self.index
        self.index += 1
        w, h = self.width, self.height
        img = np.full((h, w, 3), 40, np.uint8)
        # Three shapes on closed paths with periods that differ, so frames never repeat soon.
        x = int((i * 4) % (w + 100)) - 50
        cv2.rectangle(img, (x, h // 4), (x + 80, h // 4 + 120), (0, 200, 255), -1)
        cx = int(w / 2 + w / 3 * np.cos(i / 25))
        cy = int(h / 2 + h / 3 * np.sin(i / 25))
        cv2.circle(img, (cx, cy), 40, (255, 120, 0), -1)
        y = int((i * 3) % (h + 60)) - 30
        cv2.rectangle(img, (w - 160, y), (w - 60, y + 60), (80, 255, 80), -1)
        cv2.putText(img, f"#{i}", (10, h - 20), cv2.FONT_HERSHEY_SIMPLEX, 1.2, (255, 255, 255), 2)
        return img


class VideoSource(Source):
    """A video file, a webcam or a network stream, through OpenCV's VideoCapture."""

    def __init__(self, spec: str, kind: str, offline_ok: bool = False):
        """``offline_ok``: a stream or webcam that cannot be opened yet is opened again by the
        camera's reconnect loop (read() raises SourceError until then), like a later drop."""
        self.spec = spec
        self.shown = redact(spec)
        self.kind = kind
        try:
            self.cap: cv2.VideoCapture | None = self._open()
        except SourceError:
            if not offline_ok:
                raise
            self.cap = None
        fps = (self.cap.get(cv2.CAP_PROP_FPS) or 0.0) if self.cap is not None else 0.0
        count = int(self.cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0) if self.cap is not None else 0
        self.info = SourceInfo(kind, fps if 0 < fps < 1000 else 30.0, count if kind == "file" and count > 0 else None)
        self.position = 0
        self.offset_ns: int | None = None
        """A file's stream timestamp of the image read last, from its start (CAP_PROP_POS_MSEC);
        None for streams and webcams, whose OpenCV timestamps are not a clock we can map."""
        self._timestamps = kind == "file"

    def _open(self) -> cv2.VideoCapture:
        # FFmpeg's own complaints ("moov atom not found") would precede our one-line errors on
        # stderr: only fatal ones stay. OpenCV reads it when the first capture opens; set the
        # variable to see more.
        os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "8")
        target: int | str = int(self.spec) if self.spec.isdigit() else self.spec
        params = []
        if self.kind == "stream":  # bound how long a dead server can stall us
            params = [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, 5000, cv2.CAP_PROP_READ_TIMEOUT_MSEC, 5000]
        with opencv_quiet() if self.kind == "webcam" else contextlib.nullcontext():
            cap = cv2.VideoCapture(target, cv2.CAP_ANY, params)
        if not cap.isOpened():
            cap.release()
            raise SourceError(f"cannot open {self.kind} {self.shown}")
        return cap

    def reopen(self) -> None:
        if self.cap is not None:
            self.cap.release()
        self.cap = None
        self.cap = self._open()

    def seek(self, frame: int) -> None:
        # Seeking to 0 matters too: it is how a looping file starts again.
        if self.cap is None or (not self.cap.set(cv2.CAP_PROP_POS_FRAMES, frame) and frame == 0):
            self.reopen()
        self.position = frame
        self.offset_ns = None

    def _timestamp(self) -> int | None:
        """The image's own timestamp, while the file's timestamps rise (some containers have
        none: 0 for every frame; then index / fps for the rest of the file)."""
        if not self._timestamps or self.cap is None:
            return None
        ms = self.cap.get(cv2.CAP_PROP_POS_MSEC)
        ns = round(ms * 1e6) if math.isfinite(ms) and ms >= 0 else -1
        if ns < 0 or (self.offset_ns is not None and ns <= self.offset_ns):
            self._timestamps = False
            return None
        return ns

    def read(self) -> np.ndarray:
        if self.cap is None:
            raise SourceError(f"cannot open {self.kind} {self.shown} (offline?)")
        ok, img = self.cap.read()
        if not ok or img is None:
            if self.kind == "file" and (self.info.frame_count is None or self.position >= self.info.frame_count):
                raise EndOfStream
            if self.kind == "file":
                raise SourceError(
                    f"{self.shown}: cannot decode frame {self.position} of "
                    f"{self.info.frame_count} (truncated or corrupt file?)"
                )
            raise SourceError(f"{self.kind} {self.shown}: read failed")
        self.position += 1
        self.offset_ns = self._timestamp()
        return img

    def close(self) -> None:
        if self.cap is not None:
            self.cap.release()


class FolderSource(Source):
    def __init__(self, folder: Path, fps: float = 10.0):
        # Regular files only: opening a FIFO named x.jpg would block for ever.
        self.files = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file())
        if not self.files:
            raise UsageError(f"image folder {folder} has no images ({', '.join(sorted(IMAGE_SUFFIXES))})")
        self.position = 0
        self.info = SourceInfo("folder", fps, len(self.files))

    def seek(self, frame: int) -> None:
        self.position = frame

    def read(self) -> np.ndarray:
        if self.position >= len(self.files):
            raise EndOfStream
        path = self.files[self.position]
        self.position += 1
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if img is None:
            raise SourceError(f"cannot decode image {path}")
        return img


def _check_readable_folder(path: Path) -> None:
    """Every kind of folder source (images, TUM RGB-D, a ros2 bag) looks inside first."""
    try:
        if path.is_dir():
            os.listdir(path)
            if not os.access(path, os.R_OK | os.X_OK):
                raise PermissionError
    except PermissionError:
        raise UsageError(f"image folder {path} is not readable") from None


def open_source(spec: str, offline_ok: bool = False) -> Source:
    """Recognise ``spec`` and open it; UsageError naming the problem if it cannot be.
    ``offline_ok``: a stream or webcam that does not answer yet is returned unopened."""
    _check_readable_folder(Path(spec).expanduser())
    from services.sources.rgbd import open_rgbd_source  # tum:DIR, TUM folders, synthetic-rgbd

    rgbd = open_rgbd_source(spec)
    if rgbd is not None:
        return rgbd
    if spec == "synthetic" or spec.startswith("synthetic:"):
        return _synthetic(spec.partition(":")[2] or "640x480")
    if spec.startswith("ros2:"):  # a ROS 2 topic over rmw_zenoh; zenoh and rosbags load only then
        from services.sources.ros2_topic import Ros2Source

        return Ros2Source(spec)
    if spec.startswith(STREAM_SCHEMES) or spec.isdigit() or spec.startswith("/dev/video"):
        return _live(spec, offline_ok)
    # A recording: FILE.mcap[#TOPIC], a ros2 bag folder, split files (mcap, rosbags load on open).
    from services.sources import recording as mcap_source

    if mcap_source.claims(spec):
        return mcap_source.RecordingSource(spec)
    return _local(spec)


def _synthetic(size: str) -> SyntheticSource:
    try:
        w, h = (int(v) for v in size.lower().split("x"))
    except ValueError:
        raise UsageError(f"bad synthetic size {size!r}: expected WxH") from None
    if w < 1 or h < 1 or w * h > MAX_SYNTHETIC_PIXELS or max(w, h) > 16384:
        raise UsageError(f"bad synthetic size {size!r}: each side 1-16384, at most {MAX_SYNTHETIC_PIXELS} pixels")
    return SyntheticSource(w, h)


def _live(spec: str, offline_ok: bool) -> VideoSource:
    """A network stream or a webcam."""
    if spec.startswith(STREAM_SCHEMES):
        try:
            return VideoSource(spec, "stream", offline_ok)
        except SourceError as exc:
            raise UsageError(str(exc)) from None
    try:
        # A device that is not there at all is fatal, like a missing file; one that is there
        # but busy or not yet answering is retried, like a stream.
        device = Path(f"/dev/video{spec}" if spec.isdigit() else spec)
        return VideoSource(spec, "webcam", offline_ok and (device.exists() or not Path("/dev").is_dir()))
    except SourceError as exc:
        raise UsageError(f"{exc} (is the device there, and readable?)") from None


def _local(spec: str) -> Source:
    """An image folder or a video file."""
    path = Path(spec).expanduser()
    if path.is_dir():
        if not os.access(path, os.R_OK | os.X_OK):
            raise UsageError(f"image folder {path} is not readable")
        try:
            return FolderSource(path)
        except PermissionError:
            raise UsageError(f"image folder {path} is not readable") from None
    if not path.exists():
        raise UsageError(f"source not found: {spec}")
    if not os.access(path, os.R_OK):
        raise UsageError(f"source {spec} is not readable")
    if path.suffix.lower() in IMAGE_SUFFIXES:
        raise UsageError(f"source {spec} is a single image; give its folder instead")
    try:
        source = VideoSource(str(path), "file")
    except SourceError:
        raise UsageError(f"cannot open video {spec}: not a video OpenCV can decode") from None
    if source.info.frame_count is None:
        source.close()
        raise UsageError(f"cannot open video {spec}: it has no frames (corrupt or truncated?)")
    return source


def backoff_delays(first_s: float = 0.5, max_s: float = 10.0):
    """0.5, 1, 2, 4 ... capped: the waits between reconnect attempts."""
    delay = first_s
    while True:
        yield delay
        delay = min(delay * 2, max_s)


def sleep_until(deadline: float, stop) -> bool:
    """Sleep until ``deadline`` (monotonic) unless ``stop`` is set; True if stopped."""
    remaining = deadline - time.monotonic()
    return stop.wait(remaining) if remaining > 0 else stop.is_set()
