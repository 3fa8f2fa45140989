"""A synthetic RGB-D scene with known ground truth: flat figures at known 3D positions. Pure,
except that a scene without figures of its own reads its people from the assets folder once.

Each figure is an image (a person crop, or a drawn stand-in) on a billboard that faces the
camera: ``height_m`` tall, as wide as its aspect ratio says, centred at ``position`` in the base
frame and swinging back and forth. A camera at a static pose renders the figures far to near
through an ideal pinhole, then applies its lens distortion to colour and depth alike (each
distorted pixel samples the ideal image where its undistorted ray lands), so depth is aligned
to colour. Depth is z in the optical frame, in millimetres (``16UC1``), with Gaussian noise
relative to range, and holes (zeros) scattered and in blobs, as a real sensor has. A far wall
behind everything has a depth too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from shared import assets
from shared.geometry import Intrinsics, StaticTransform, undistort


@dataclass
class Figure:
    image: np.ndarray  # BGR sprite
    position: tuple[float, float, float]  # centre, base frame, metres, at t = 0
    height_m: float = 1.7
    swing: tuple[float, float, float] = (0.0, 0.0, 0.0)  # amplitude of a back-and-forth, metres
    period_s: float = 10.0
    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)  # a straight walk, m/s

    def at(self, t_s: float) -> np.ndarray:
        """The centre at time ``t_s``: ``position + velocity * t + swing * sin(2 pi t / period_s)``."""
        phase = math.sin(2 * math.pi * t_s / self.period_s)
        walked = np.asarray(self.velocity, np.float64) * t_s
        return np.asarray(self.position, np.float64) + walked + np.asarray(self.swing, np.float64) * phase


@dataclass(frozen=True)
class Truth:
    """Where a figure is in one rendered frame."""

    index: int
    position_base: np.ndarray  # (3,)
    position_optical: np.ndarray  # (3,)
    size_m: tuple[float, float]  # width, height
    box: tuple[float, float, float, float]  # its outline's bounding box in the distorted image


@dataclass
class Scene:
    figures: list[Figure]
    intrinsics: Intrinsics
    pose: StaticTransform  # the camera's optical frame in the base frame
    wall_m: float = 8.0
    noise: float = 0.005  # depth noise std, relative to range
    holes: float = 0.03  # fraction of pixels with no reading
    seed: int = 0
    _maps: tuple | None = field(default=None, repr=False)

    def render(self, t_s: float, frame_index: int = 0) -> tuple[np.ndarray, np.ndarray, list[Truth]]:
        """(BGR image, depth in mm as uint16, ground truth per visible figure) at time ``t_s``."""
        intr = self.intrinsics
        w, h = intr.width, intr.height
        ideal = _background(w, h)
        ideal_z = np.full((h, w), self.wall_m, np.float32)
        rot, trans = self.pose.matrix, np.asarray(self.pose.translation)
        placed = []
        for i, fig in enumerate(self.figures):
            base = fig.at(t_s)
            opt = rot.T @ (base - trans)
            if opt[2] > 0.3:
                placed.append((opt[2], i, base, opt, fig))
        truths = []
        for z, i, base, opt, fig in sorted(placed, key=lambda p: -p[0]):
            sh, sw = fig.image.shape[:2]
            size = (fig.height_m * sw / sh, fig.height_m)
            u, v = intr.fx * opt[0] / z + intr.cx, intr.fy * opt[1] / z + intr.cy
            pw, ph = intr.fx * size[0] / z, intr.fy * size[1] / z
            x1, y1, x2, y2 = (round(u - pw / 2), round(v - ph / 2), round(u + pw / 2), round(v + ph / 2))
            cx1, cy1, cx2, cy2 = max(x1, 0), max(y1, 0), min(x2, w), min(y2, h)
            if cx2 - cx1 < 4 or cy2 - cy1 < 4:
                continue
            sprite = cv2.resize(fig.image, (x2 - x1, y2 - y1), interpolation=cv2.INTER_AREA)
            ideal[cy1:cy2, cx1:cx2] = sprite[cy1 - y1 : cy2 - y1, cx1 - x1 : cx2 - x1]
            ideal_z[cy1:cy2, cx1:cx2] = z
            truths.append(Truth(i, base, opt, size, self._outline_box(opt, size)))
        colour, depth = self._distort(ideal, ideal_z)
        return colour, self._sensor(depth, frame_index), sorted(truths, key=lambda t: t.index)

    def _outline_box(self, opt: np.ndarray, size: tuple[float, float]) -> tuple[float, float, float, float]:
        """The bounding box of the billboard's outline as the lens images it (cv2.projectPoints)."""
        s = np.linspace(-0.5, 0.5, 21)
        edge = np.concatenate(
            [np.column_stack((s, np.full_like(s, k))) for k in (-0.5, 0.5)]
            + [np.column_stack((np.full_like(s, k), s)) for k in (-0.5, 0.5)]
        )
        pts = np.column_stack(
            (opt[0] + edge[:, 0] * size[0], opt[1] + edge[:, 1] * size[1], np.full(len(edge), opt[2]))
        )
        intr = self.intrinsics
        dist = intr.coefficients if intr.coefficients.size else None
        uv, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), intr.matrix, dist)
        uv = uv.reshape(-1, 2)
        x1, y1 = np.clip(uv.min(axis=0), 0, None)
        x2, y2 = np.minimum(uv.max(axis=0), (intr.width, intr.height))
        return float(x1), float(y1), float(x2), float(y2)

    def _distort(self, ideal: np.ndarray, ideal_z: np.ndarray):
        intr = self.intrinsics
        if intr.coefficients.size == 0:
            return ideal, ideal_z
        if self._maps is None:
            grid = np.stack(np.meshgrid(np.arange(intr.width), np.arange(intr.height)), -1).reshape(-1, 2)
            norm = undistort(grid.astype(np.float64), intr)
            map_x = (norm[:, 0] * intr.fx + intr.cx).reshape(intr.height, intr.width).astype(np.float32)
            map_y = (norm[:, 1] * intr.fy + intr.cy).reshape(intr.height, intr.width).astype(np.float32)
            self._maps = (map_x, map_y)
        map_x, map_y = self._maps
        colour = cv2.remap(ideal, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        depth = cv2.remap(ideal_z, map_x, map_y, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        return colour, depth

    def _sensor(self, depth_m: np.ndarray, frame_index: int) -> np.ndarray:
        rng = np.random.default_rng((self.seed, frame_index))
        noisy = depth_m * (1 + rng.normal(0, self.noise, depth_m.shape).astype(np.float32))
        mm = np.clip(np.round(noisy * 1000), 0, 65535).astype(np.uint16)
        mm[rng.random(depth_m.shape) < self.holes] = 0
        h, w = depth_m.shape
        for _ in range(3):  # a few larger dropouts (glare, edges)
            x, y = int(rng.integers(0, w)), int(rng.integers(0, h))
            cv2.circle(mm, (x, y), int(rng.integers(4, max(5, w // 30))), 0, -1)
        return mm


def _background(w: int, h: int) -> np.ndarray:
    """A plain textured backdrop: something for the eye, nothing a detector calls an object."""
    y = np.linspace(90, 150, h, dtype=np.float32)[:, None]
    x = np.linspace(0, 20, w, dtype=np.float32)[None, :]
    grey = (y + x).astype(np.uint8)
    return cv2.merge([grey, grey, (grey * 0.9).astype(np.uint8)])


PERSON_CROPS = (
    ("000000007511.jpg", (379, 242, 508, 480)),
    ("000000009483.jpg", (37, 62, 182, 480)),
    ("000000001000.jpg", (510, 190, 639, 471)),
)
"""People cut from the assets' COCO images (``images/``) with YOLOX-Nano's own boxes on them:
composited at 3-6 m, each scores above 0.8, so a synthetic scene shows people the model finds."""


def person_crop(index: int, images: Path | None = None) -> np.ndarray | None:
    """Person ``index`` (mod the list) of PERSON_CROPS, from ``images`` (default: the assets
    folder's ``images/``, ``--assets`` / ``$VISIONMESH_ASSETS``); None where it is not there."""
    if images is None:
        folder = assets.override_dir()
        images = folder / "images" if folder is not None else None
    if images is None:
        return None
    name, (x1, y1, x2, y2) = PERSON_CROPS[index % len(PERSON_CROPS)]
    img = cv2.imread(str(images / name), cv2.IMREAD_COLOR)
    if img is None or img.shape[0] < y2 or img.shape[1] < x2:
        return None
    return img[y1:y2, x1:x2].copy()


def drawn_figure(seed: int, width: int = 60, height: int = 180) -> np.ndarray:
    """A figure for a scene with none of its own: a real person (``person_crop``) where the
    assets folder has its image, so the model detects it; else a drawn stand-in, which it does not."""
    crop = person_crop(seed)
    return crop if crop is not None else cartoon_figure(seed, width, height)


def cartoon_figure(seed: int, width: int = 60, height: int = 180) -> np.ndarray:
    """A drawn stand-in for a person (head, body, legs): YOLOX-Nano finds nothing in it."""
    rng = np.random.default_rng(seed)
    img = np.full((height, width, 3), 120, np.uint8)
    colour = tuple(int(c) for c in rng.integers(40, 220, 3))
    cv2.circle(img, (width // 2, height // 9), height // 11, (150, 180, 220), -1)
    cv2.rectangle(img, (width // 5, height // 5), (4 * width // 5, 3 * height // 5), colour, -1)
    cv2.rectangle(img, (width // 4, 3 * height // 5), (3 * width // 4, height - 1), (60, 50, 40), -1)
    return img
