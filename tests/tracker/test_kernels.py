"""The tracker's numeric kernels against textbook references written out in full.

kalman.py keeps P as its 2x2 blocks per coordinate, and matching.py has its own IoU and
its thresholded assignment over candidate pairs (scipy's solver inside); these check them
against the plain 8x8 Kalman filter, a per-pair IoU loop and scipy's linear_sum_assignment
(with its optimum written out as a brute force over permutations where that is small enough).
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from services.tracker import kalman
from services.tracker.matching import assign, iou_and_ioa, iou_matrix, linear_assignment, xyxy_to_xywh

NOISE = kalman.NoiseModel()


def _boxes(rng, n):
    xy = rng.uniform(0, 500, (n, 2))
    return np.concatenate([xy, xy + rng.uniform(5, 120, (n, 2))], axis=1)


def _full(P: np.ndarray) -> np.ndarray:
    """(n, 3, 4) blocks -> (n, 8, 8) covariance over (cx cy w h, their velocities)."""
    out = np.zeros((len(P), 8, 8))
    i = np.arange(4)
    out[:, i, i], out[:, i, i + 4], out[:, i + 4, i], out[:, i + 4, i + 4] = (P[:, 0], P[:, 1], P[:, 1], P[:, 2])
    return out


def test_predict_and_update_match_the_8x8_filter():
    rng = np.random.default_rng(3)
    n, dt = 6, 0.04
    mean, P = kalman.initiate(_boxes(rng, n), NOISE)
    mean[:, 4:] = rng.normal(0, 20, (n, 4))
    P[:, 1] = 0.3 * np.sqrt(P[:, 0] * P[:, 2])  # some position-velocity correlation
    m0, P0 = mean.copy(), _full(P)

    kalman.predict(mean, P, dt, NOISE)
    F = np.eye(8)
    F[np.arange(4), np.arange(4) + 4] = dt
    size = np.concatenate([m0[:, 2:4]] * 2, axis=1)  # (w h w h) before the move
    q = (NOISE.accel_std * size) ** 2
    walk = (NOISE.pos_walk_std * size) ** 2 * dt
    Q = np.zeros((n, 8, 8))
    i = np.arange(4)
    Q[:, i, i] = q * dt**3 / 3 + walk
    Q[:, i, i + 4] = Q[:, i + 4, i] = q * dt**2 / 2
    Q[:, i + 4, i + 4] = q * dt
    m1 = m0 @ F.T
    P1 = F @ P0 @ F.T + Q
    np.testing.assert_allclose(mean, m1, rtol=1e-12)
    np.testing.assert_allclose(_full(P), P1, rtol=1e-12, atol=1e-9)

    rows = np.array([0, 2, 5])
    det = _boxes(rng, len(rows))
    kalman.update(mean, P, rows, det, NOISE)
    H = np.eye(4, 8)
    R = np.zeros((len(rows), 4, 4))
    R[:, i, i] = (NOISE.meas_std * np.concatenate([m1[rows, 2:4]] * 2, axis=1)) ** 2
    S = H @ P1[rows] @ H.T + R
    K = P1[rows] @ H.T @ np.linalg.inv(S)
    innov = xyxy_to_xywh(det) - m1[rows, :4]
    np.testing.assert_allclose(mean[rows], m1[rows] + (K @ innov[..., None])[..., 0], rtol=1e-10)
    np.testing.assert_allclose(_full(P)[rows], (np.eye(8) - K @ H) @ P1[rows], rtol=1e-9, atol=1e-6)
    others = np.setdiff1d(np.arange(n), rows)
    np.testing.assert_array_equal(mean[others], m1[others])


def _iou_loop(a, b, pad=None):
    out = np.zeros((len(a), len(b)))
    for r, p in enumerate(a):
        px, py = (0.0, 0.0) if pad is None else pad[r]
        for k, q in enumerate(b):
            x1, y1 = max(p[0], q[0]) - px, max(p[1], q[1]) - py
            x2, y2 = min(p[2], q[2]) + px, min(p[3], q[3]) + py
            inter = max(x2 - x1, 0.0) * max(y2 - y1, 0.0)
            area = (p[2] - p[0] + 2 * px) * (p[3] - p[1] + 2 * py) + (q[2] - q[0] + 2 * px) * (q[3] - q[1] + 2 * py)
            out[r, k] = inter / (area - inter)
    return out


def test_iou_kernels_match_a_per_pair_loop():
    rng = np.random.default_rng(5)
    a, b = _boxes(rng, 7), _boxes(rng, 9)
    b[:3] = a[:3] + rng.normal(0, 3, (3, 4))  # some real overlaps
    pad = rng.uniform(0, 15, (7, 2))
    np.testing.assert_allclose(iou_matrix(a, b), _iou_loop(a, b), rtol=1e-12)
    np.testing.assert_allclose(iou_matrix(a, b, pad=pad), _iou_loop(a, b, pad), rtol=1e-12)
    iou, ioa = iou_and_ioa(a, b)
    np.testing.assert_allclose(iou, _iou_loop(a, b), rtol=1e-12)
    inter = iou * 0
    for r, p in enumerate(a):
        for k, q in enumerate(b):
            inter[r, k] = max(min(p[2], q[2]) - max(p[0], q[0]), 0) * max(min(p[3], q[3]) - max(p[1], q[1]), 0)
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    np.testing.assert_allclose(ioa, inter / area_a[:, None], rtol=1e-12)
    np.testing.assert_allclose(iou_matrix(a, b, of_a=True), ioa, rtol=1e-12)
    assert iou_matrix(a[:0], b).shape == (0, 9) and iou_matrix(a, b[:0], pad=pad).shape == (7, 0)


@pytest.mark.parametrize("shape", [(1, 1), (3, 3), (4, 7), (7, 4), (12, 12), (30, 45), (45, 30)])
def test_linear_assignment_is_optimal_like_scipy(shape):
    rng = np.random.default_rng(shape[0] * 100 + shape[1])
    for trial in range(20):
        # integer costs make ties common: the optimum's value must match, whichever one is picked
        cost = rng.integers(0, 6, shape).astype(float) if trial % 2 else rng.uniform(0, 1, shape)
        r, c = linear_sum_assignment(cost)
        best = cost[r, c].sum()
        if shape[0] <= shape[1]:
            cols = linear_assignment(cost)
            assert len(set(cols.tolist())) == shape[0]
            assert cost[np.arange(shape[0]), cols].sum() == pytest.approx(best, abs=1e-12)
        rows, cols = assign(cost, np.inf)
        assert cost[rows, cols].sum() == pytest.approx(best, abs=1e-12)
        assert (np.diff(rows) > 0).all() and len(set(cols.tolist())) == len(cols) == min(shape)


def _brute_force_with_unmatched(cost, thresh):
    """Least total cost over every partial matching, each row and column left unmatched
    costing thresh / 2 (lapjv's cost_limit): the definition assign() promises to meet."""
    n, m = cost.shape
    best = (n + m) * thresh / 2
    for k in range(1, min(n, m) + 1):
        for rows in itertools.combinations(range(n), k):
            for cols in itertools.permutations(range(m), k):
                total = cost[list(rows), list(cols)].sum() + (n - k + m - k) * thresh / 2
                best = min(best, total)
    return best


def test_assign_leaves_out_what_costs_more_than_thresh():
    rng = np.random.default_rng(11)
    for _ in range(40):
        n, m = rng.integers(1, 5, 2)
        cost = rng.uniform(0, 1, (n, m))
        cost[rng.uniform(0, 1, (n, m)) < 0.4] = 1.0  # no overlap at all
        rows, cols = assign(cost, 0.8)
        assert (cost[rows, cols] < 0.8).all()
        total = cost[rows, cols].sum() + (n - len(rows) + m - len(cols)) * 0.8 / 2
        assert total == pytest.approx(_brute_force_with_unmatched(cost, 0.8), abs=1e-12)
