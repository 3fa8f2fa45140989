"""Frame pixels in and out of the wire format, without copying raw data where possible.

A JPEG of a few MB can declare 16384x16384 pixels (800 MB decoded): ``frame_image`` reads the
size from the JPEG header and refuses a frame over ``max_pixels``, or whose header disagrees
with the frame's own width and height, before anything is decoded.
"""

from __future__ import annotations

import cv2
import numpy as np

from shared import messages as m

MAX_PIXELS = 4096 * 4096
"""Default bound on the pixels of one frame (16.8 Mpx, 50 MB as BGR): 4K is 8.3 Mpx."""
# Start-of-frame markers (baseline, progressive, lossless, arithmetic); they carry the size.
_SOF_MARKERS = frozenset({0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF})


class FrameTooLarge(m.DecodeError):
    """A frame over the pixel bound, or a JPEG whose header does not match the frame; counted."""


def jpeg_dimensions(data) -> tuple[int, int] | None:
    """``(width, height)`` from a JPEG's start-of-frame header, reading only the header; None
    when there is none before the image data (not a JPEG, truncated, or a height left to DNL)."""
    buf = memoryview(data).cast("B")
    n, i = len(buf), 2
    if n < 4 or buf[0] != 0xFF or buf[1] != 0xD8:
        return None
    while i + 4 <= n:
        if buf[i] != 0xFF:
            return None
        marker = buf[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
        elif marker == 0x01 or 0xD0 <= marker <= 0xD7:  # markers without a length
            i += 2
        elif marker in (0xD9, 0xDA):  # end of image, or scan data before any frame header
            return None
        elif marker in _SOF_MARKERS:
            if i + 9 > n:
                return None
            height, width = (buf[i + 5] << 8) | buf[i + 6], (buf[i + 7] << 8) | buf[i + 8]
            return (width, height) if width and height else None
        else:
            i += 2 + ((buf[i + 2] << 8) | buf[i + 3])
    return None


def check_pixels(frame: m.Frame, max_pixels: int = MAX_PIXELS) -> None:
    """FrameTooLarge unless the frame is at most ``max_pixels`` and, for a JPEG, its header
    declares exactly the frame's width and height. Costs a header scan, never a decode."""
    if frame.width * frame.height > max_pixels:
        raise FrameTooLarge(f"Frame: {frame.width}x{frame.height} is over the {max_pixels}-pixel limit")
    if frame.encoding == "jpeg":
        size = jpeg_dimensions(frame.data)
        if size != (frame.width, frame.height):
            shown = "no size" if size is None else f"{size[0]}x{size[1]}"
            raise FrameTooLarge(f"Frame: JPEG header says {shown}, the frame {frame.width}x{frame.height}")


def frame_image(frame: m.Frame, max_pixels: int = MAX_PIXELS) -> np.ndarray:
    """BGR pixels of a frame; raw bgr8 data is viewed, not copied (read-only). The size is
    checked first (``check_pixels``)."""
    check_pixels(frame, max_pixels)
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
        crop = cv2.resize(
            crop, (max(1, int(crop.shape[1] * scale)), max(1, int(crop.shape[0] * scale))), interpolation=cv2.INTER_AREA
        )
    ok, buf = cv2.imencode(".jpg", crop, [cv2.IMWRITE_JPEG_QUALITY, quality])
    return buf.tobytes() if ok else b""
