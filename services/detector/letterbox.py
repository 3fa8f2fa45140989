"""Letterbox preprocessing for YOLO-family detectors and its inverse. Pure: numpy + cv2.

Two styles, each matching its reference implementation pixel for pixel:

* ``"yolox"`` (YOLOX ``preproc``): scale ``r = min(H/h, W/w)``, resize to
  ``(int(w*r), int(h*r))`` with INTER_LINEAR, paste at the top-left of a 114-grey canvas,
  BGR, float 0..255.
* ``"ultralytics"`` (Ultralytics ``LetterBox(auto=False)``): resize to
  ``(round(w*r), round(h*r))``, centre with 114 padding (the odd pixel goes bottom/right),
  RGB, divided by 255.

The hot path writes into one preallocated NCHW tensor: the padding is painted only when the
resized size changes (a camera or video keeps its size), and each frame then costs one
resize, one channel split and three plane copies.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

STYLES = ("yolox", "ultralytics")
PAD_VALUE = 114


@dataclass(frozen=True, slots=True)
class LetterboxTransform:
    """How a source image was placed into the model input: ``input = source * scale + pad``."""

    scale: float
    pad_x: int
    pad_y: int
    src_w: int
    src_h: int

    def to_source(self, boxes: np.ndarray, clip: bool = True) -> np.ndarray:
        """``boxes`` (N, 4) x1, y1, x2, y2 in the model's input, in the source image's pixels
        (clipped to the image unless ``clip`` is False)."""
        return boxes_to_source(boxes, self, clip=clip)


def compute_transform(
    src_w: int, src_h: int, size: tuple[int, int], style: str = "yolox"
) -> tuple[LetterboxTransform, int, int]:
    """The transform plus the resized (width, height) for a source of ``src_w x src_h``."""
    dst_w, dst_h = size
    r = min(dst_h / src_h, dst_w / src_w)
    if style == "yolox":
        # int() truncation, as YOLOX's preproc; the image sits at the top-left corner.
        new_w, new_h = int(src_w * r), int(src_h * r)
        pad_x = pad_y = 0
    elif style == "ultralytics":
        new_w, new_h = int(round(src_w * r)), int(round(src_h * r))
        # Ultralytics' "- 0.1" makes an odd padding pixel go to the bottom/right side.
        pad_x = int(round((dst_w - new_w) / 2 - 0.1))
        pad_y = int(round((dst_h - new_h) / 2 - 0.1))
    else:
        raise ValueError(f"unknown letterbox style {style!r} (known: {', '.join(STYLES)})")
    # Extreme aspect ratios would otherwise ask cv2.resize for a zero-sized image.
    new_w, new_h = max(1, min(new_w, dst_w)), max(1, min(new_h, dst_h))
    return LetterboxTransform(r, pad_x, pad_y, int(src_w), int(src_h)), new_w, new_h


def as_bgr(image: np.ndarray) -> np.ndarray:
    """A 3-channel uint8 view/copy of a mono8, BGR or BGRA image."""
    if image.dtype != np.uint8:
        raise ValueError(f"expected a uint8 image, got {image.dtype}")
    if image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 1):
        return cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    if image.ndim == 3 and image.shape[2] == 3:
        return image
    if image.ndim == 3 and image.shape[2] == 4:
        return cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
    raise ValueError(f"expected an HxW or HxWx{{1,3,4}} image, got shape {image.shape}")


class Letterbox:
    """Reusable preprocessor owning one ``[1,3,H,W]`` input tensor.

    Each call overwrites and returns that same tensor, so consume it (run the model)
    before the next call; use one instance per thread.
    """

    def __init__(self, size: tuple[int, int], style: str = "yolox", dtype=np.float32):
        if style not in STYLES:
            raise ValueError(f"unknown letterbox style {style!r} (known: {', '.join(STYLES)})")
        self.size = (int(size[0]), int(size[1]))
        self.style = style
        self.tensor = np.empty((1, 3, self.size[1], self.size[0]), dtype=dtype)
        self._pad = PAD_VALUE / 255.0 if style == "ultralytics" else float(PAD_VALUE)
        self._layout: tuple[int, int, int, int] | None = None  # (new_w, new_h, pad_x, pad_y)
        self._resized: np.ndarray | None = None
        self._planes: list[np.ndarray] = []

    def __call__(self, image: np.ndarray) -> tuple[np.ndarray, LetterboxTransform]:
        image = as_bgr(image)
        src_h, src_w = image.shape[:2]
        t, new_w, new_h = compute_transform(src_w, src_h, self.size, self.style)
        layout = (new_w, new_h, t.pad_x, t.pad_y)
        if layout != self._layout:
            # Only the image region is rewritten per frame, so repaint the border on change.
            y0, y1, x0, x1 = t.pad_y, t.pad_y + new_h, t.pad_x, t.pad_x + new_w
            tensor = self.tensor[0]
            tensor[:, :y0] = tensor[:, y1:] = self._pad
            tensor[:, y0:y1, :x0] = tensor[:, y0:y1, x1:] = self._pad
            self._resized = np.empty((new_h, new_w, 3), np.uint8)
            self._planes = [np.empty((new_h, new_w), np.uint8) for _ in range(3)]
            self._layout = layout
        if (new_w, new_h) == (src_w, src_h):
            resized = image
        else:
            resized = cv2.resize(image, (new_w, new_h), dst=self._resized, interpolation=cv2.INTER_LINEAR)
        ys, xs = slice(t.pad_y, t.pad_y + new_h), slice(t.pad_x, t.pad_x + new_w)
        # Contiguous planes, into buffers of our own: faster than strided HWC->CHW casts, and
        # no fresh allocation per frame.
        planes = cv2.split(resized, self._planes)
        if self.style == "yolox":
            for c in range(3):
                self.tensor[0, c, ys, xs] = planes[c]
        else:
            for c in range(3):  # BGR -> RGB, as float32 x / 255 like Ultralytics
                np.divide(planes[2 - c], np.float32(255.0), out=self.tensor[0, c, ys, xs], casting="unsafe")
        return self.tensor, t


def letterbox(image: np.ndarray, size: tuple[int, int], style: str = "yolox") -> tuple[np.ndarray, LetterboxTransform]:
    """One-off letterbox into a fresh tensor (use :class:`Letterbox` in loops)."""
    return Letterbox(size, style)(image)


def boxes_to_source(boxes: np.ndarray, t: LetterboxTransform, clip: bool = True) -> np.ndarray:
    """Map ``(N,4)`` x1,y1,x2,y2 boxes from model-input pixels to source pixels (float32).

    Clipping is to ``[0, w] x [0, h]``: coordinates are pixel edges, so a box that touches
    the right border ends at ``w``.
    """
    b = np.asarray(boxes, dtype=np.float32).reshape(-1, 4)
    out = b - np.array([t.pad_x, t.pad_y, t.pad_x, t.pad_y], np.float32)
    out /= np.float32(t.scale)
    if clip:
        np.clip(out[:, 0::2], 0, t.src_w, out=out[:, 0::2])
        np.clip(out[:, 1::2], 0, t.src_h, out=out[:, 1::2])
    return out


def boxes_to_input(boxes: np.ndarray, t: LetterboxTransform) -> np.ndarray:
    """Inverse of :func:`boxes_to_source` (without clipping): source pixels -> model input."""
    b = np.asarray(boxes, dtype=np.float32).reshape(-1, 4)
    return b * np.float32(t.scale) + np.array([t.pad_x, t.pad_y, t.pad_x, t.pad_y], np.float32)
