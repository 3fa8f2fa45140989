"""A ground plane for a plain RGB camera: the image→ground homography from point pairs.

Four or more pixels whose ground positions (metres) are known give the plane, as Frigate's speed
zones take four distances. The fit is OpenCV's (``cv2.findHomography``, least squares over every
pair); its reprojection error says how far, in metres, the fitted plane puts the given points.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from services.zones.shapes import apply_homography
from services.zones.spec import ZoneSettings
from shared.settings import UsageError


@dataclass(frozen=True)
class GroundFit:
    homography: tuple[float, ...]
    """3x3 image→ground, row-major, normalised so its last entry is 1."""
    rms_error_m: float
    max_error_m: float


class CalibrationError(ValueError):
    """The point pairs give no plane (too few, collinear, or not finite)."""


def fit_ground(pairs: Sequence[Sequence[float]]) -> GroundFit:
    """The homography from ``[u, v, x, y]`` pairs (pixel, ground metres), and its error."""
    import cv2
    import numpy as np

    if len(pairs) < 4:
        raise CalibrationError(f"a homography needs 4 or more point pairs, got {len(pairs)}")
    values = np.asarray(pairs, dtype=np.float64)
    if values.ndim != 2 or values.shape[1] != 4 or not np.isfinite(values).all():
        raise CalibrationError("each pair is 4 finite numbers: u v x y")
    h, _ = cv2.findHomography(values[:, :2], values[:, 2:], 0)
    if h is None or not np.isfinite(h).all() or abs(h[2, 2]) < 1e-12:
        raise CalibrationError("the points give no plane: are three of them on one line?")
    flat = tuple(float(v) for v in (h / h[2, 2]).ravel())
    errors = []
    for u, v, x, y in values:
        mapped = apply_homography(flat, (u, v))
        errors.append(math.inf if mapped is None else math.hypot(mapped[0] - x, mapped[1] - y))
    return GroundFit(flat, math.sqrt(sum(e * e for e in errors) / len(errors)), max(errors))


def ground_planes(settings: ZoneSettings) -> dict[str, tuple[str, tuple[float, ...]]]:
    """camera → (frame, image→ground homography) of each ``[[ground]]``, fitted where it gives
    point pairs; UsageError where they give no plane."""
    planes: dict[str, tuple[str, tuple[float, ...]]] = {}
    for ground in settings.ground:
        if ground.homography:
            planes[ground.camera] = (ground.frame, tuple(ground.homography))
            continue
        try:
            planes[ground.camera] = (ground.frame, fit_ground(ground.points).homography)
        except CalibrationError as exc:
            raise UsageError(f"ground {ground.camera}: {exc}") from None
    return planes
