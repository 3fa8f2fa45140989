"""Constant-velocity Kalman filter on (cx, cy, w, h), batched over tracks, in seconds.

Q, R and the initial P are diagonal and F only couples a coordinate with its own velocity,
so the 8-state filter is exactly four independent (position, velocity) filters. P is kept
as its 2x2 blocks, ``P[:, 0/1/2] = pp, pv, vv`` per coordinate, shape (n, 3, 4): no 8x8
algebra, no matrix inverse, a few scalar operations per row and coordinate.

Noise is stated per second, so the filter behaves the same at any frame rate:

* process noise is a continuous white-noise acceleration on each coordinate, scaled by the
  box size: over ``dt`` it adds ``q dt^3/3`` to pp, ``q dt^2/2`` to pv and ``q dt`` to vv
  (the exact discretisation), with ``q = (accel_std * size)^2``; plus a small position
  random walk ``(pos_walk_std * size)^2 dt`` (a detector's box jitters about a person's
  shape, not only their motion);
* measurement noise ``(meas_std * size)^2`` is per detection, not per time.

The ``*_rows`` kernels are compiled (numba) and take the noise as ``NoiseModel.vector()``;
the tracker's update step calls them directly. ``initiate``, ``predict`` and ``update``
take a ``NoiseModel`` instead, for the tests that check the kernels against the 8x8 filter.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

__all__ = ["NoiseModel", "initiate", "initiate_rows", "predict", "predict_rows", "update", "update_rows"]

# positions in NoiseModel.vector()
MEAS, ACCEL, WALK, INIT_POS, INIT_VEL = range(5)


@dataclass(frozen=True)
class NoiseModel:
    meas_std: float = 0.05  # detection box noise, relative to box size
    accel_std: float = 0.5  # white-noise acceleration, box sizes per s^2
    pos_walk_std: float = 0.27  # position random walk, box sizes per sqrt(s)
    init_pos_std: float = 0.1  # initial position uncertainty, box sizes
    init_vel_std: float = 1.9  # initial velocity uncertainty, box sizes per s

    def vector(self) -> np.ndarray:
        """The five stds as the float64 array the compiled kernels take (MEAS ... INIT_VEL)."""
        return np.array([self.meas_std, self.accel_std, self.pos_walk_std, self.init_pos_std, self.init_vel_std])


@njit(cache=True, nogil=True)
def initiate_rows(boxes: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean (n, 8) at rest and covariance blocks (n, 3, 4) for new tracks from x1y1x2y2 boxes."""
    n = len(boxes)
    mean, P = np.zeros((n, 8)), np.zeros((n, 3, 4))
    for i in range(n):
        w, h = boxes[i, 2] - boxes[i, 0], boxes[i, 3] - boxes[i, 1]
        mean[i, 0], mean[i, 1], mean[i, 2], mean[i, 3] = boxes[i, 0] + w / 2, boxes[i, 1] + h / 2, w, h
        for k in range(4):
            size = w if k % 2 == 0 else h  # x and width scale with the width, y and height with the height
            P[i, 0, k] = (q[INIT_POS] * size) ** 2
            P[i, 2, k] = (q[INIT_VEL] * size) ** 2
    return mean, P


@njit(cache=True, nogil=True)
def predict_rows(mean: np.ndarray, P: np.ndarray, dt: float, q: np.ndarray) -> None:
    """Advance every row by ``dt`` seconds, in place (nothing moves for dt <= 0)."""
    if dt <= 0:
        return
    a2 = q[ACCEL] ** 2
    add_pp = a2 * dt**3 / 3 + q[WALK] ** 2 * dt
    add_pv, add_vv = a2 * dt**2 / 2, a2 * dt
    for i in range(len(mean)):
        w, h = mean[i, 2], mean[i, 3]  # the noise scales with the size before the move
        for k in range(4):
            size2 = (w if k % 2 == 0 else h) ** 2
            mean[i, k] += dt * mean[i, 4 + k]
            pp, pv, vv = P[i, 0, k], P[i, 1, k], P[i, 2, k]
            P[i, 0, k] = pp + dt * (2.0 * pv + dt * vv) + add_pp * size2
            P[i, 1, k] = pv + dt * vv + add_pv * size2
            P[i, 2, k] = vv + add_vv * size2
        mean[i, 2] = max(mean[i, 2], 1.0)  # a shrinking lost box stays a box
        mean[i, 3] = max(mean[i, 3], 1.0)


@njit(cache=True, nogil=True)
def update_rows(mean: np.ndarray, P: np.ndarray, rows: np.ndarray, boxes: np.ndarray, q: np.ndarray) -> None:
    """Correct track ``rows[i]`` with the x1y1x2y2 detection ``boxes[i]``, in place."""
    m2 = q[MEAS] ** 2
    for r in range(len(rows)):
        i = rows[r]
        w, h = boxes[r, 2] - boxes[r, 0], boxes[r, 3] - boxes[r, 1]
        z = (boxes[r, 0] + w / 2, boxes[r, 1] + h / 2, w, h)
        sw, sh = mean[i, 2], mean[i, 3]  # the measurement noise scales with the prior size
        for k in range(4):
            size = sw if k % 2 == 0 else sh
            pp, pv, vv = P[i, 0, k], P[i, 1, k], P[i, 2, k]
            s = pp + m2 * size**2
            kp, kv = pp / s, pv / s
            innov = z[k] - mean[i, k]
            mean[i, k] += kp * innov
            mean[i, 4 + k] += kv * innov
            P[i, 2, k] = vv - kv * pv
            P[i, 1, k] = pv * (1.0 - kp)
            P[i, 0, k] = pp * (1.0 - kp)


def initiate(boxes: np.ndarray, noise: NoiseModel) -> tuple[np.ndarray, np.ndarray]:
    """Mean (n, 8) at rest and covariance blocks (n, 3, 4) for new tracks from x1y1x2y2 boxes."""
    return initiate_rows(np.ascontiguousarray(boxes, np.float64), noise.vector())


def predict(mean: np.ndarray, P: np.ndarray, dt: float, noise: NoiseModel) -> None:
    """Advance every row by ``dt`` seconds, in place."""
    predict_rows(mean, P, float(dt), noise.vector())


def update(mean: np.ndarray, P: np.ndarray, rows: np.ndarray, boxes: np.ndarray, noise: NoiseModel) -> None:
    """Correct ``rows`` with their matched x1y1x2y2 detections, in place."""
    update_rows(mean, P, np.asarray(rows, np.int64), np.ascontiguousarray(boxes, np.float64), noise.vector())
