"""Draw tracks (boxes, labels, ids, ranges, short trails) and an fps/latency overlay on a frame. Pure."""

from __future__ import annotations

import cv2
import numpy as np


def color_for(track_id: int) -> tuple[int, int, int]:
    """A stable, well-spread colour per id (golden-ratio hue steps)."""
    hue = int((track_id * 0.618033988749895 % 1.0) * 179)
    hsv = np.array([[[hue, 200, 255]]], np.uint8)
    b, g, r = (int(c) for c in cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)[0, 0])
    return b, g, r


OVERLAY_BAR_PX = 24
"""Height of the fps/latency bar drawn across the top of the frame."""


def label_origin(box, text_w: int, text_h: int, width: int, reserved_top: int) -> tuple[int, int]:
    """Top-left corner of a box's label tab (``text_w + 4`` by ``text_h + 6`` pixels).

    Above the box when it fits there below ``reserved_top`` (the overlay bar); else inside the
    box at its top edge, still below the bar; never past the frame's right edge."""
    x1, y1 = int(box[0]), int(box[1])
    tab_h = text_h + 6
    top = y1 - tab_h if y1 - tab_h >= reserved_top else max(y1, reserved_top)
    left = max(0, min(x1, width - text_w - 4))
    return left, top


def track_label(track, distance_m: float | None = None) -> str:
    """``person #3 0.91``, and its range where known: ``person #3 0.91 4.2 m``."""
    text = f"{track.label} #{track.track_id} {track.score:.2f}"
    return text if distance_m is None else f"{text} {distance_m:.1f} m"


def annotate(image: np.ndarray, tracks=None, trails=None, overlay: str = "", distances=None) -> np.ndarray:
    """A copy of ``image`` with ``tracks`` drawn;
    ``trails``: track id -> pixel points; ``distances``: track id -> range in metres."""
    out = np.ascontiguousarray(image).copy()
    for t in tracks or []:
        x1, y1, x2, y2 = (int(v) for v in t.box)
        color = color_for(t.track_id)
        cv2.rectangle(out, (x1, y1), (x2, y2), color, 2)
        label = track_label(t, (distances or {}).get(t.track_id))
        (tw, th), _ = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, 0.5, 1)
        lx, ly = label_origin(t.box, tw, th, out.shape[1], OVERLAY_BAR_PX if overlay else 0)
        cv2.rectangle(out, (lx, ly), (lx + tw + 4, ly + th + 6), color, -1)
        cv2.putText(out, label, (lx + 2, ly + th + 2), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
        points = (trails or {}).get(t.track_id)
        if points and len(points) > 1:
            pts = np.array(points, np.int32).reshape(-1, 1, 2)
            cv2.polylines(out, [pts], False, color, 2, cv2.LINE_AA)
    if overlay:
        cv2.rectangle(out, (0, 0), (out.shape[1], OVERLAY_BAR_PX), (0, 0, 0), -1)
        cv2.putText(out, overlay, (6, 17), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return out
