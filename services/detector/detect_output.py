"""What ``visionmesh detect`` writes besides its JSON Lines, as ``yolo predict`` does: the
per-image line, YOLO-format label files and annotated videos. Pure except ``VideoSink``."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import cv2
import numpy as np


def counts_text(dets: list[dict]) -> str:
    """'2 persons, 1 tie' in order of first appearance; '(no detections)' for none."""
    counts = Counter(d["label"] for d in dets)
    return ", ".join(f"{n} {label}{'s' if n > 1 else ''}" for label, n in counts.items()) or "(no detections)"


def video_name(name: str) -> str:
    """The annotated video's file name for a source named ``name``: ``clip.mp4`` stays
    ``clip.mp4``; any other format keeps its own in the name (``clip.gif`` -> ``clip_gif.mp4``),
    so a GIF and an mp4 with the same stem never take each other's name."""
    path = Path(name)
    suffix = path.suffix.lower().lstrip(".")
    return f"{path.stem}.mp4" if suffix in ("", "mp4") else f"{path.stem}_{suffix}.mp4"


def frame_stem(stem: str, frame: int) -> str:
    """A frame's output name (label file, annotated image): ``<stem>_<frame>``, frames numbered
    from 1 as on stderr and in the JSON, as Ultralytics numbers them."""
    return f"{stem}_{frame}"


def speed_line(totals: dict[str, float], count: int, shape: tuple[int, ...], last: str = "postprocess") -> str:
    """Ultralytics' closing line: ``Speed: 1.2ms preprocess, 20.1ms inference, 0.8ms
    postprocess per image at shape (1, 3, 416, 416)``; ``last`` names the third stage
    (``track`` for visionmesh track)."""
    n = max(count, 1)
    parts = ", ".join(f"{totals.get(k, 0.0) / n:.1f}ms {k}" for k in ("preprocess", "inference", last))
    return f"Speed: {parts} per image at shape {shape}"


def progress_line(
    kind: str,
    index: int,
    total: int,
    name: str,
    width: int,
    height: int,
    dets: list[dict],
    ms: float,
    frame: int | None = None,
    frames: int = 0,
) -> str:
    """Ultralytics' line: ``image 3/20 name.jpg: 640x480 2 persons, 1 tie, 8.1ms``; a video's
    adds ``(frame i/n)``, ``frame`` counting from 1."""
    where = f"{kind} {index}/{total}"
    if frame is not None:
        where += f" (frame {frame}/{frames or '?'})"
    return f"{where} {name}: {width}x{height} {counts_text(dets)}, {ms:.1f}ms"


def yolo_lines(dets: list[dict], width: int, height: int, conf: bool = False) -> list[str]:
    """YOLO label lines ``class cx cy w h [conf]``, box values normalised by the image size."""
    lines = []
    for d in dets:
        x1, y1, x2, y2 = d["box"]
        x1, x2 = max(0.0, x1), min(float(width), x2)
        y1, y2 = max(0.0, y1), min(float(height), y2)
        values = [(x1 + x2) / 2 / width, (y1 + y2) / 2 / height, (x2 - x1) / width, (y2 - y1) / height]
        text = f"{d['class_id']} " + " ".join(f"{v:.6f}" for v in values)
        lines.append(text + (f" {d['score']:.6f}" if conf else ""))
    return lines


def write_labels(path: Path, lines: list[str]) -> None:
    """A label file per image with detections (none for an image without, as Ultralytics)."""
    if lines:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("\n".join(lines) + "\n")


def next_run_dir(base: Path) -> Path:
    """``base`` if free, else ``base2``, ``base3``... (``runs/detect/predict2``)."""
    if not base.exists():
        return base
    n = 2
    while base.with_name(f"{base.name}{n}").exists():
        n += 1
    return base.with_name(f"{base.name}{n}")


class VideoSink:
    """An annotated mp4 (mp4v), opened at the first frame's size."""

    def __init__(self, path: Path, fps: float):
        self.path, self.fps = path, fps
        self.writer: cv2.VideoWriter | None = None

    def write(self, image: np.ndarray) -> None:
        if self.writer is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            h, w = image.shape[:2]
            self.writer = cv2.VideoWriter(str(self.path), cv2.VideoWriter.fourcc(*"mp4v"), self.fps, (w, h))
            if not self.writer.isOpened():
                raise OSError(f"cannot write video {self.path}")
        self.writer.write(image)

    def close(self) -> None:
        if self.writer is not None:
            self.writer.release()
