"""Draw tracks (boxes, labels, ids, short trails) and an fps/latency overlay on a frame. Pure."""
from __future__ import annotations

import cv2
import numpy as np


def color_for(track_id: int) -> tuple[int, int, int]:
    """A stable, well-spread colour per id (golden-ratio hue steps)."""
    hue = int((track_id * 0.618033988749895 % 1.0) * 179)
    hsv = np.uint8([[[hue, 200, 255]]])
    return tuple(int(c) for c in cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)[0, 0])


def annotate(image: np.ndarray, tracks=None, detections=None, trails=None, overlay: str = "") -> np.ndarray:
    out = np.ascontiguousarray(image).copy()
    for t in tracks or []:
        x1, y1, x2, y2 = (int(v) for v in t.box)
        color = color_for(t.track_id)
        cv2.rectangle(out, (x1, y1), (x2, y2), color, 2)
        label = f"#{t.track_id} {t.label} {t.score:.2f}"
        (tw, th), _ = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, 0.5, 1)
        cv2.rectangle(out, (x1, max(0, y1 - th - 6)), (x1 + tw + 4, y1), color, -1)
        cv2.putText(out, label, (x1 + 2, max(th, y1 - 4)), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1,
                    cv2.LINE_AA)
        points = (trails or {}).get(t.track_id)
        if points and len(points) > 1:
            pts = np.array(points, np.int32).reshape(-1, 1, 2)
            cv2.polylines(out, [pts], False, color, 2, cv2.LINE_AA)
    if not tracks:
        for d in detections or []:
            x1, y1, x2, y2 = (int(v) for v in d.box)
            cv2.rectangle(out, (x1, y1), (x2, y2), (0, 255, 255), 1)
    if overlay:
        cv2.rectangle(out, (0, 0), (out.shape[1], 24), (0, 0, 0), -1)
        cv2.putText(out, overlay, (6, 17), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return out
