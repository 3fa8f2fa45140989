"""What ``visionmesh detect`` reads: image files and URLs, folders of images and videos,
video files, recordings (FILE.mcap, ros2 bags), animated images, webcams and streams.

Each source becomes one ``Item``; ``frames(item, stride)`` yields ``(index, image)``. Problems
raise ``DetectError`` with one line (the CLI prints it and exits 2).
"""

from __future__ import annotations

import urllib.error
import urllib.request
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from services.sources.source import IMAGE_SUFFIXES  # one set of image formats for both

VIDEO_EXTS = {".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg", ".wmv"}
MULTI_FRAME_EXTS = {".gif", ".png", ".apng", ".webp", ".tif", ".tiff"}
"""Image formats that may hold several frames (animated GIF/PNG/WebP, multi-page TIFF): read
as a video when they do."""
STREAM_SCHEMES = ("rtsp://", "rtsps://", "rtmp://", "http://", "https://", "udp://", "tcp://", "srt://")


class DetectError(Exception):
    """One line for ``visionmesh detect: error: ...``."""


@dataclass(frozen=True)
class Item:
    """One source named on the command line, and what kind it is."""

    spec: str
    kind: str
    """image | image_url | video | stream (webcam or network stream: endless, no count)"""

    @property
    def name(self) -> str:
        """The source's file name (a stream's last path part), for output names."""
        if self.kind == "stream":
            return self.spec.rstrip("/").rsplit("/", 1)[-1] or "stream"
        return Path(self.spec.split("?", 1)[0]).name

    @property
    def stem(self) -> str:
        """``name`` without its suffix (a webcam index: ``webcam<N>``), for output names."""
        stem = Path(self.name).stem
        return ("webcam" + stem) if self.spec.isdigit() else stem


def is_recording(spec: str) -> bool:
    """Whether ``spec`` names a recording (MCAP) that the camera's recording source reads."""
    from services.sources.recording import claims

    return claims(spec)


def image_count(path: Path) -> int:
    """Images in the file (a multi-page TIFF has several); 1 where OpenCV cannot count them."""
    try:
        return cv2.imcount(str(path))
    except cv2.error:  # not an image OpenCV can read: read_image reports it
        return 1


def _file_item(p: Path) -> Item | None:
    ext = p.suffix.lower()
    if ext in VIDEO_EXTS or (ext in MULTI_FRAME_EXTS and image_count(p) > 1):
        return Item(str(p), "video")
    return Item(str(p), "image") if ext in IMAGE_SUFFIXES else None


def expand(sources: list[str]) -> list[Item]:
    """Items in command-line order; a folder gives its images and videos, sorted by name."""
    items: list[Item] = []
    for s in sources:
        p = Path(s)
        if s.isdigit() or s.startswith("/dev/video"):
            items.append(Item(s, "stream"))
        elif s.startswith(STREAM_SCHEMES):
            is_image = Path(s.split("?", 1)[0]).suffix.lower() in IMAGE_SUFFIXES
            items.append(Item(s, "image_url" if is_image else "stream"))
        elif is_recording(s):  # FILE.mcap[#TOPIC] or a ros2 bag folder: read as a video
            items.append(Item(s, "video"))
        elif p.is_dir():
            items += [item for f in sorted(p.iterdir()) if f.is_file() and (item := _file_item(f))]
        elif p.is_file():
            items.append(_file_item(p) or Item(s, "image"))
        else:
            raise DetectError(f"source not found: {s}")
    return items


def read_image(item: Item) -> np.ndarray:
    """The image as BGR (downloaded for an ``image_url``); DetectError where it cannot be read."""
    if item.kind == "image_url":
        try:
            with urllib.request.urlopen(item.spec, timeout=30) as response:
                data = np.frombuffer(response.read(), np.uint8)
        except (urllib.error.URLError, OSError, TimeoutError) as e:
            raise DetectError(f"cannot download {item.spec} ({getattr(e, 'reason', e)})") from None
    else:
        try:
            data = np.fromfile(item.spec, dtype=np.uint8)  # imdecode: no cv2 warning, any name
        except OSError as e:
            raise DetectError(f"cannot read image: {item.spec} ({e.strerror or e})") from None
    img = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
    if img is None:
        raise DetectError(f"cannot read image: {item.spec}")
    return img


def _capture(item: Item) -> cv2.VideoCapture:
    target: int | str = int(item.spec) if item.spec.isdigit() else item.spec
    cap = cv2.VideoCapture(target)
    if not cap.isOpened():
        what = (
            "webcam"
            if item.kind == "stream" and not item.spec.startswith(STREAM_SCHEMES)
            else ("stream" if item.kind == "stream" else "video")
        )
        raise DetectError(f"cannot open {what}: {item.spec}")
    return cap


def frames(item: Item, stride: int = 1) -> Iterator[tuple[int, np.ndarray]]:
    """(frame index, BGR image) of every ``stride``-th frame of a video, recording or stream."""
    all_frames: Iterator[np.ndarray]
    if is_recording(item.spec):  # the replay source's frames, as fast as they decode
        from services.sources.recording import read_frames

        all_frames = (img for _, _, img in read_frames(item.spec))
    elif Path(item.spec).suffix.lower() in MULTI_FRAME_EXTS and item.kind == "video":
        ok, decoded = cv2.imreadmulti(item.spec, flags=cv2.IMREAD_COLOR)
        if not ok:
            raise DetectError(f"cannot read image: {item.spec}")
        all_frames = iter(decoded)
    else:
        all_frames = _read_capture(_capture(item))
    for i, img in enumerate(all_frames):
        if i % stride == 0:
            yield i, img


def _read_capture(cap: cv2.VideoCapture) -> Iterator[np.ndarray]:
    try:
        while True:
            ok, frame = cap.read()
            if not ok:
                return
            yield frame
    finally:
        cap.release()


def frame_count(item: Item) -> int:
    """Frames in a finite source (0: unknown or endless)."""
    if item.kind in ("image", "image_url"):
        return 1
    if item.kind == "stream":
        return 0
    if is_recording(item.spec):
        from services.sources.recording import RecordingSource

        return RecordingSource(item.spec).info.frame_count or 0
    if Path(item.spec).suffix.lower() in MULTI_FRAME_EXTS:
        return image_count(Path(item.spec))
    cap = cv2.VideoCapture(item.spec)
    try:
        return max(int(cap.get(cv2.CAP_PROP_FRAME_COUNT)), 0) if cap.isOpened() else 0
    finally:
        cap.release()


def source_fps(item: Item) -> float:
    """The frame rate to write an annotated video at: a video's own (30 where it has none
    that is sensible), 10 for a recording, 30 for a stream."""
    if item.kind != "video" or is_recording(item.spec):
        return 30.0 if item.kind != "video" else 10.0
    cap = cv2.VideoCapture(item.spec)
    try:
        fps = cap.get(cv2.CAP_PROP_FPS) if cap.isOpened() else 0.0
    finally:
        cap.release()
    return fps if 0 < fps < 1000 else 30.0
