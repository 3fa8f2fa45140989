"""The ground plane recovered from point pairs, against the plane the pairs were made from."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

from services.zones.homography import CalibrationError, fit_ground
from services.zones.shapes import apply_homography

# A camera 3 m up, pitched down, seeing the floor: any invertible 3x3 with the plane in front.
TRUE_H = (0.004, 0.0003, -1.2, -0.0001, 0.011, -2.1, 0.00002, 0.0011, 1.0)


def pairs(points, noise_m: float = 0.0, seed: int = 3):
    rnd = random.Random(seed)
    out = []
    for u, v in points:
        x, y = apply_homography(TRUE_H, (u, v))
        out.append([u, v, x + rnd.gauss(0, noise_m), y + rnd.gauss(0, noise_m)])
    return out


CORNERS = [(50, 300), (600, 310), (620, 470), (30, 460), (320, 380), (200, 420)]


def test_exact_pairs_give_the_plane_back():
    fit = fit_ground(pairs(CORNERS))
    assert np.allclose(fit.homography, TRUE_H, rtol=1e-6, atol=1e-9)
    assert fit.rms_error_m < 1e-6  # a micrometre: OpenCV's solver, not the data


def test_the_reprojection_error_is_what_the_fitted_plane_makes_of_the_given_points():
    measured = pairs(CORNERS, noise_m=0.02)
    fit = fit_ground(measured)
    errors = [math.dist(apply_homography(fit.homography, (u, v)), (x, y)) for u, v, x, y in measured]
    assert fit.rms_error_m == pytest.approx(math.sqrt(sum(e * e for e in errors) / len(errors)))
    assert fit.max_error_m == pytest.approx(max(errors))
    assert 0.001 < fit.rms_error_m < 0.05  # noise of 2 cm on six points: a least-squares fit absorbs some


def test_too_few_or_degenerate_pairs_are_refused():
    with pytest.raises(CalibrationError, match="4 or more"):
        fit_ground(pairs(CORNERS[:3]))
    with pytest.raises(CalibrationError):
        fit_ground([[0, 0, 0, 0], [1, 1, 1, 1], [2, 2, 2, 2], [3, 3, 3, 3]])  # all on one line
