"""One clip's file: MCAP in the recorder's own ROS 2 format (``Mirror`` into a file of its own),
or MP4 from the frames (OpenCV's ``VideoWriter``)."""

from __future__ import annotations

from pathlib import Path
from typing import Protocol

import cv2
import foxglove
import numpy as np
from foxglove.mcap import MCAPCompression, MCAPWriteOptions

from services.recorder.convert import Images, Mirror, file_metadata
from shared import messages as m
from shared.frames import frame_image

FRAME_ENCODING = m.Frame.wire_encoding()


class ClipFile(Protocol):
    def write(self, key: str, encoding: str, payload: bytes, recv_ns: int) -> None: ...

    def close(self) -> None: ...


class McapClip:
    """A ROS 2 bag file (profile ``ros2``, ``cdr`` channels), as ``visionmesh record`` writes."""

    def __init__(self, path: Path, prefix: str, images: Images, jpeg_quality: int, distro: str):
        self.ctx = foxglove.Context()  # a context of its own: only this clip's messages reach the file
        options = MCAPWriteOptions(compression=MCAPCompression.Zstd, profile="ros2", compression_threads=0)
        self.writer = foxglove.open_mcap(path, allow_overwrite=True, context=self.ctx, writer_options=options)
        self.writer.write_metadata("visionmesh", file_metadata(prefix, False))
        self.mirror = Mirror(self.ctx, images, jpeg_quality, distro)

    def write(self, key: str, encoding: str, payload: bytes, recv_ns: int) -> None:
        self.mirror.handle(key, encoding, payload, recv_ns)

    def close(self) -> None:
        self.writer.close()


class Mp4Clip:
    """The clip's frames as MP4 (``mp4v``) at ``fps``; other messages are not in it. Frames of
    another size than the first are scaled to it."""

    def __init__(self, path: Path, fps: float):
        self.path, self.fps = path, fps
        self.video: cv2.VideoWriter | None = None
        self.size: tuple[int, int] = (0, 0)

    def write(self, key: str, encoding: str, payload: bytes, recv_ns: int) -> None:
        if encoding != FRAME_ENCODING:
            return
        image = frame_image(m.decode(payload, m.Frame, encoding))
        if self.video is None:
            self.size = (image.shape[1], image.shape[0])
            fourcc = cv2.VideoWriter.fourcc(*"mp4v")
            self.video = cv2.VideoWriter(str(self.path), fourcc, self.fps, self.size)
            if not self.video.isOpened():
                raise OSError(f"OpenCV cannot write {self.path}")
        if (image.shape[1], image.shape[0]) != self.size:
            image = cv2.resize(image, self.size)
        self.video.write(np.ascontiguousarray(image))

    def close(self) -> None:
        if self.video is not None:
            self.video.release()
