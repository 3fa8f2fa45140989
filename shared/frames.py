"""Frame pixels in and out of the wire format, without copying raw data where possible."""
from __future__ import annotations

import cv2
import numpy as np

from shared import messages as m


def frame_image(frame: m.Frame) -> np.ndarray:
    """BGR pixels of a frame; raw bgr8 data is viewed, not copied (read-only)."""
    if frame.encoding == "jpeg":
        img = cv2.imdecode(np.frombuffer(frame.data, np.uint8), cv2.IMREAD_COLOR)
        if img is None:
            raise m.DecodeError("Frame: undecodable JPEG")
        return img
    channels = m.CHANNELS[frame.encoding]
    img = np.frombuffer(frame.data, np.uint8).reshape(frame.height, frame.width, channels)
    if frame.encoding == "rgb8":
        return cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    if frame.encoding == "mono8":
        return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    return img


def jpeg_crop(image: np.ndarray, box, max_side: int = 160, quality: int = 80) -> bytes:
    """A small JPEG of ``box`` (x1, y1, x2, y2), for event thumbnails."""
    h, w = image.shape[:2]
    x1, y1 = max(0, int(box[0])), max(0, int(box[1]))
    x2, y2 = min(w, int(np.ceil(box[2]))), min(h, int(np.ceil(box[3])))
    if x2 <= x1 or y2 <= y1:
        return b""
    crop = image[y1:y2, x1:x2]
    scale = max_side / max(crop.shape[:2])
    if scale < 1:
        crop = cv2.resize(crop, (max(1, int(crop.shape[1] * scale)), max(1, int(crop.shape[0] * scale))),
                          interpolation=cv2.INTER_AREA)
    ok, buf = cv2.imencode(".jpg", crop, [cv2.IMWRITE_JPEG_QUALITY, quality])
    return buf.tobytes() if ok else b""
