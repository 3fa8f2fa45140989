"""Motion detection, the motion stage's pure core (numpy and OpenCV, no I/O, no clock).

Per frame, on a small grey copy (``width`` pixels wide, INTER_AREA so that sensor noise is
averaged away): Gaussian blur, difference against a background model, a threshold, dilation
and external contours. Boxes come back in source pixels.

Background model: a running average (``cv2.accumulateWeighted``) with global lighting
compensation, the median of the frame-minus-background difference is subtracted before the
threshold, so a uniform brightness change (auto exposure, a cloud, a light ramp) is not
motion. MOG2 is available as ``background="mog2"``; bench/motion.py measures both side by
side. With the compensation the average reports no motion on a lighting step where MOG2 flags
the whole frame, and it boxes a slow uniform object whole, where MOG2 at the same learning rate
absorbs the object's overlap with its last positions within a few frames and boxes only the
leading edge; so the average is the default.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import cv2
import numpy as np

Background = Literal["average", "mog2"]
MAX_BOXES = 64
"""The largest boxes kept per frame: a message stays small even when everything moves."""


@dataclass(frozen=True)
class MotionConfig:
    """What the motion stage detects. Masks are polygons in source pixels whose inside is
    ignored (a clock, a tree in the wind)."""

    width: int = 160  # processing width; height keeps the aspect ratio
    blur: int = 5  # Gaussian kernel, odd
    sensitivity: int = 75  # 1-100: a pixel moves when it changes by > 101 - sensitivity
    min_area: float = 0.001  # a box's contour area, as a fraction of the frame
    alpha: float = 0.05  # background learning rate per frame
    dilate: int = 2  # 3x3 dilation iterations (joins the pieces of one object)
    background: Background = "average"
    masks: tuple[tuple[tuple[float, float], ...], ...] = ()
    edges: bool = False  # also report Canny edge density
    canny_low: int = 50
    canny_high: int = 150

    def __post_init__(self) -> None:
        if self.width < 16 or self.blur < 1 or self.blur % 2 == 0:
            raise ValueError("width must be >= 16 and blur a positive odd number")
        if not 1 <= self.sensitivity <= 100 or not 0 <= self.min_area < 1 or not 0 < self.alpha <= 1:
            raise ValueError("need 1 <= sensitivity <= 100, 0 <= min_area < 1, 0 < alpha <= 1")
        if self.background not in ("average", "mog2"):
            raise ValueError(f"unknown background model {self.background!r} (known: average, mog2)")
        for poly in self.masks:
            if len(poly) < 3:
                raise ValueError(f"a mask polygon needs at least 3 points, got {len(poly)}")

    @property
    def threshold(self) -> int:
        """The grey-level change above which a pixel moves: ``101 - sensitivity`` (100 to 1)."""
        return 101 - self.sensitivity


@dataclass(frozen=True)
class MotionResult:
    """What moved in one frame."""

    boxes: np.ndarray  # (k, 4) float x1 y1 x2 y2 in source pixels, largest first
    moving_fraction: float  # share of the unmasked pixels that changed (before dilation)
    edge_density: float | None = None  # share of edge pixels (Canny), when asked for
    size: tuple[int, int] = field(default=(0, 0))  # source (width, height)

    @property
    def moving(self) -> bool:
        """Whether anything moved (at least one motion box)."""
        return len(self.boxes) > 0


def parse_polygon(text: str) -> tuple[tuple[float, float], ...]:
    """``"x:y x:y x:y ..."`` (source pixels) into points; ValueError names what is wrong."""
    points = []
    for chunk in text.replace(";", " ").split():
        x, sep, y = chunk.partition(":")
        try:
            points.append((float(x), float(y)))
        except ValueError:
            raise ValueError(f"bad mask point {chunk!r} in {text!r}: expected X:Y") from None
        if not sep:
            raise ValueError(f"bad mask point {chunk!r} in {text!r}: expected X:Y")
    if len(points) < 3:
        raise ValueError(f"mask {text!r} needs at least 3 points X:Y")
    return tuple(points)


class MotionDetector:
    """Stateful per camera: the background model. Call it once per frame, in order."""

    def __init__(self, config: MotionConfig = MotionConfig()):
        self.config = config
        self._size: tuple[int, int] | None = None
        self._kernel = np.ones((3, 3), np.uint8)

    def reset(self) -> None:
        """Forget the background (a new camera run, a jump in the scene)."""
        self._size = None

    def _setup(self, src_w: int, src_h: int) -> None:
        c = self.config
        w = min(c.width, src_w)
        h = max(1, round(src_h * w / src_w))
        self._small = (w, h)
        self._scale = (src_w / w, src_h / h)
        keep = np.full((h, w), 255, np.uint8)
        for poly in c.masks:
            pts = np.array([[x / self._scale[0], y / self._scale[1]] for x, y in poly], np.float32)
            cv2.fillPoly(keep, [np.round(pts).astype(np.int32)], 0)
        self._keep = keep if (keep == 0).any() else None
        self._keep_bool = None if self._keep is None else self._keep > 0
        self._counted = int(np.count_nonzero(keep))
        self._min_area = c.min_area * w * h
        self._bg: np.ndarray | None = None
        self._mog = (
            cv2.createBackgroundSubtractorMOG2(history=500, varThreshold=16, detectShadows=False)
            if c.background == "mog2"
            else None
        )
        self._size = (src_w, src_h)

    def __call__(self, image: np.ndarray) -> MotionResult:
        """Motion in ``image`` (BGR or grey uint8) against the frames before it. The first
        frame (and the first after a size change) only seeds the background: no motion."""
        c = self.config
        src_h, src_w = image.shape[:2]
        if self._size != (src_w, src_h):
            self._setup(src_w, src_h)
        # Grey first: INTER_AREA on one channel costs a quarter of what it does on three.
        grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
        small = cv2.resize(grey, self._small, interpolation=cv2.INTER_AREA)
        blurred = cv2.GaussianBlur(small, (c.blur, c.blur), 0)
        edges = None
        if c.edges:
            edges = float(np.count_nonzero(cv2.Canny(blurred, c.canny_low, c.canny_high))) / blurred.size
        moving = self._foreground(blurred)
        if moving is None:
            return MotionResult(np.empty((0, 4)), 0.0, edges, (src_w, src_h))
        if self._keep is not None:
            cv2.bitwise_and(moving, self._keep, dst=moving)
        fraction = float(np.count_nonzero(moving)) / max(self._counted, 1)
        boxes = self._boxes(moving) if fraction > 0 else np.empty((0, 4))
        return MotionResult(boxes, fraction, edges, (src_w, src_h))

    def _foreground(self, blurred: np.ndarray) -> np.ndarray | None:
        """uint8 0/255 mask of changed pixels, or None while the background is being seeded."""
        c = self.config
        if self._mog is not None:
            fg = self._mog.apply(blurred, learningRate=c.alpha)
            if self._bg is None:
                self._bg = blurred  # only marks "seeded"
                return None
            return cv2.threshold(fg, 127, 255, cv2.THRESH_BINARY)[1]
        if self._bg is None:
            self._bg = blurred.astype(np.float32)
            return None
        diff = cv2.subtract(blurred, self._bg, dtype=cv2.CV_32F)
        # Lighting: a uniform change moves the median; an object covers less than half the frame.
        sample = diff if self._keep_bool is None else diff[self._keep_bool]
        offset = float(np.median(sample))
        cv2.accumulateWeighted(blurred, self._bg, c.alpha)
        np.subtract(diff, offset, out=diff)
        np.abs(diff, out=diff)
        return cv2.threshold(diff, c.threshold, 255, cv2.THRESH_BINARY)[1].astype(np.uint8)

    def _boxes(self, moving: np.ndarray) -> np.ndarray:
        if self.config.dilate:
            moving = cv2.dilate(moving, self._kernel, iterations=self.config.dilate)
        contours, _ = cv2.findContours(moving, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        rects = [cv2.boundingRect(cnt) for cnt in contours if cv2.contourArea(cnt) >= self._min_area]
        if not rects:
            return np.empty((0, 4))
        rects.sort(key=lambda r: r[2] * r[3], reverse=True)
        r = np.array(rects[:MAX_BOXES], np.float64)
        assert self._size is not None  # set by the first frame, before any box
        sx, sy = self._scale
        src_w, src_h = self._size
        boxes = np.stack([r[:, 0] * sx, r[:, 1] * sy, (r[:, 0] + r[:, 2]) * sx, (r[:, 1] + r[:, 3]) * sy], 1)
        np.clip(boxes[:, 0::2], 0, src_w, out=boxes[:, 0::2])
        np.clip(boxes[:, 1::2], 0, src_h, out=boxes[:, 1::2])
        return boxes


def union_box(boxes: Sequence[Sequence[float]]) -> tuple[float, float, float, float] | None:
    """The smallest box holding every box, or None for none."""
    if not len(boxes):
        return None
    b = np.asarray(boxes, np.float64)
    return float(b[:, 0].min()), float(b[:, 1].min()), float(b[:, 2].max()), float(b[:, 3].max())
