"""The vectorised box depth (shared.geometry.box_depths, one array operation per step for all
boxes) against a plain per-box reference written from its docstring."""

from __future__ import annotations

import numpy as np
import pytest

from shared.geometry import Intrinsics, back_project, box_depths, undistort


def reference(depth: np.ndarray, box, scale_m: float, central=0.5, grid=8, min_m=0.1, max_m=20.0, min_valid=8):
    """One box, one sample at a time: the central fraction on a grid x grid lattice of cell
    centres, readings outside [min_m, max_m] ignored, the median of the rest, and the share of
    all samples within 5 % (at least 5 cm) of it."""
    h, w = depth.shape
    x1, y1, x2, y2 = box
    samples = []
    for j in range(grid):
        for i in range(grid):
            fx = 0.5 + ((i + 0.5) / grid * 2 - 1) * central / 2
            fy = 0.5 + ((j + 0.5) / grid * 2 - 1) * central / 2
            u = min(max(int(x1 + (x2 - x1) * fx), 0), w - 1)
            v = min(max(int(y1 + (y2 - y1) * fy), 0), h - 1)
            metres = float(depth[v, u]) * scale_m
            if min_m <= metres <= max_m:
                samples.append(metres)
    if len(samples) < min_valid:
        return float("nan"), 0.0
    med = float(np.median(samples))
    band = max(0.05 * med, 0.05)
    return med, sum(abs(s - med) <= band for s in samples) / grid**2


@pytest.mark.parametrize("kind", ["16UC1", "32FC1"])
def test_box_depths_match_the_per_box_reference(kind):
    rng = np.random.default_rng(11)
    if kind == "16UC1":
        depth = rng.integers(0, 24000, (120, 160)).astype(np.uint16)
        depth[rng.random(depth.shape) < 0.3] = 0
        scale = 0.001
    else:
        depth = rng.uniform(0.0, 24.0, (120, 160)).astype(np.float32)
        depth[rng.random(depth.shape) < 0.3] = np.nan
        scale = 1.0
    corner = np.column_stack((rng.uniform(-10, 150, 40), rng.uniform(-10, 110, 40)))
    boxes = np.column_stack((corner, corner + rng.uniform(2, 60, (40, 2))))
    boxes[0] = [50.0, 50.0, 50.5, 50.5]  # a box smaller than a pixel
    z, conf = box_depths(depth, boxes, scale_m=scale)
    for k, box in enumerate(boxes):
        want_z, want_conf = reference(depth, box, scale)
        if np.isnan(want_z):
            assert np.isnan(z[k]) and conf[k] == 0.0, k
        else:
            assert z[k] == pytest.approx(want_z, rel=1e-6), k
            assert abs(conf[k] - want_conf) <= 1 / 64 + 1e-12, k  # a sample on a band's edge


def test_back_project_matches_undistorting_each_point():
    intr = Intrinsics(640, 480, 525.0, 525.0, 319.5, 239.5, "plumb_bob", (-0.18, 0.04, 0.0007, -0.0005, 0.0))
    boxes = np.array([[10.0, 20.0, 200.0, 400.0], [300.0, 100.0, 320.0, 150.0]])
    z = np.array([2.0, 5.0])
    centre, size = back_project(boxes, z, intr)
    for k, (x1, y1, x2, y2) in enumerate(boxes):
        cx, cy = (x1 + x2) / 2, (y1 + y2) / 2
        c, left, right, top, bottom = undistort(np.array([[cx, cy], [x1, cy], [x2, cy], [cx, y1], [cx, y2]]), intr)
        assert centre[k] == pytest.approx([c[0] * z[k], c[1] * z[k], z[k]], abs=1e-12)
        assert size[k] == pytest.approx(
            [np.linalg.norm(right - left) * z[k], np.linalg.norm(bottom - top) * z[k]], abs=1e-12
        )
