"""The files one ``visionmesh track`` run writes: JSON Lines (``--json-out``), per source an
annotated mp4 (``--save``) and MOTChallenge rows (``--save-txt``), in ``runs/track/track``,
``track2``... as ``visionmesh detect`` names its runs."""

from __future__ import annotations

from pathlib import Path
from typing import IO

import cv2
import msgspec
import numpy as np

from services.detector.detect_output import VideoSink, next_run_dir, video_name
from services.track.annotate import Trails, annotate
from shared import messages as m
from shared.settings import UsageError

RUNS = Path("runs/track/track")


def _mkdir(folder: Path) -> None:
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UsageError(f"cannot create {folder} ({e.strerror or e})") from None


def _open(path: Path) -> IO[bytes]:
    try:
        return open(path, "wb")  # noqa: SIM115 - closed in close(): it outlives the call
    except OSError as e:
        raise UsageError(f"cannot write {path} ({e.strerror or e})") from None


class TrackFiles:
    """Everything written to disk; ``start(name, fps)`` before each source's frames."""

    def __init__(self, save: bool, save_txt: bool, show_trails: bool, json_out: Path | None, save_dir: Path | None):
        self.save, self.save_txt, self.show_trails = save, save_txt, show_trails
        self.save_dir = (save_dir or next_run_dir(RUNS)) if save or save_txt else None
        if self.save_dir is not None:
            _mkdir(self.save_dir)
        self.json = _open(json_out) if json_out is not None else None
        self.encoder = msgspec.json.Encoder()
        self.used: set[str] = set()
        self.video: VideoSink | None = None
        self.video_size: tuple[int, int] | None = None
        """(width, height) of the video being written: its first frame's."""
        self.mot: IO[bytes] | None = None
        self.trails = Trails()

    def _unique(self, name: str) -> str:
        stem, suffix, n = Path(name).stem, Path(name).suffix, 1
        while name in self.used:  # two sources with the same file name
            name, n = f"{stem}_{n}{suffix}", n + 1
        self.used.add(name)
        return name

    def start(self, name: str, fps: float) -> None:
        """A new source: its own video and MOT file, named after it, and fresh trails."""
        self.end_source()
        self.trails = Trails()
        if self.save_dir is None:
            return
        if self.save:
            self.video_size = None
            self.video = VideoSink(self.save_dir / self._unique(video_name(name)), fps)
        if self.save_txt:
            _mkdir(self.save_dir / "mot")
            self.mot = _open(self.save_dir / "mot" / self._unique(f"{Path(name).stem}.txt"))

    def record(self, record: dict) -> None:
        if self.json is not None:
            self.json.write(self.encoder.encode(record) + b"\n")

    def frame(self, image: np.ndarray, tracks: list[m.Track], rows: list[str]) -> None:
        """A frame's annotated image and MOT rows."""
        self.trails.update(tracks)
        if self.video is not None:
            drawn = annotate(image, tracks, self.trails if self.show_trails else None)
            size = self.video_size = self.video_size or (drawn.shape[1], drawn.shape[0])
            if (drawn.shape[1], drawn.shape[0]) != size:  # a folder of mixed sizes: the first one's
                drawn = cv2.resize(drawn, size, interpolation=cv2.INTER_AREA)
            try:
                self.video.write(drawn)
            except OSError as e:
                raise UsageError(str(e)) from None
        if self.mot is not None and rows:
            self.mot.write(("\n".join(rows) + "\n").encode())

    def end_source(self) -> None:
        if self.video is not None:
            self.video.close()
            self.video = None
        if self.mot is not None:
            self.mot.close()
            self.mot = None
        if self.json is not None:
            self.json.flush()

    def close(self) -> None:
        self.end_source()
        if self.json is not None:
            self.json.close()
            self.json = None
