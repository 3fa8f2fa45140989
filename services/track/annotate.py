"""The annotated frame: each matched track's box with its id, label and score, and with
``--show-trails`` the path of its box centre. Pure but for the ``Trails`` it keeps."""

from __future__ import annotations

from collections import deque

import cv2
import numpy as np

from services.detector.detect_cli import draw
from shared import messages as m

TRAIL_POINTS = 30
"""Box centres kept per track (3 s of a 10 fps video)."""


def colour(track_id: int) -> tuple[int, int, int]:
    """A fixed, well-spread hue per track id, so an object keeps its colour across frames."""
    hue = (track_id * 47) % 180
    bgr = cv2.cvtColor(np.array([[[hue, 220, 255]]], np.uint8), cv2.COLOR_HSV2BGR)[0, 0]
    return int(bgr[0]), int(bgr[1]), int(bgr[2])


class Trails:
    """The recent box centres of each track, forgotten once the track ends."""

    def __init__(self, points: int = TRAIL_POINTS):
        self.points = points
        self.paths: dict[int, deque[tuple[int, int]]] = {}

    def update(self, tracks: list[m.Track]) -> None:
        live = {t.track_id for t in tracks}
        for track_id in [k for k in self.paths if k not in live]:
            del self.paths[track_id]
        for t in tracks:
            if t.state == "tracked":
                x1, y1, x2, y2 = t.box
                path = self.paths.setdefault(t.track_id, deque(maxlen=self.points))
                path.append((round((x1 + x2) / 2), round((y1 + y2) / 2)))


def annotate(image: np.ndarray, tracks: list[m.Track], trails: Trails | None) -> np.ndarray:
    """A copy of ``image`` with the matched tracks drawn (detect's boxes, coloured by id)."""
    matched = [t for t in tracks if t.state == "tracked"]
    boxes = [
        {"class_id": t.track_id, "label": f"id:{t.track_id} {t.label}", "score": t.score, "box": t.box}
        for t in sorted(matched, key=lambda t: -t.score)
    ]
    # detect's draw colours by class_id; given the track id, each object keeps its own colour.
    out = draw(image, boxes)
    if trails is not None:
        thick = max(1, round(min(out.shape[:2]) / 300))
        for track_id, path in trails.paths.items():
            if len(path) > 1:
                points = np.array(path, np.int32).reshape(-1, 1, 2)
                cv2.polylines(out, [points], False, colour(track_id), thick + 1, cv2.LINE_AA)
    return out
