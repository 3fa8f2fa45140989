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

The ``*_rows`` functions work in place on the tracker's arrays, batched over rows (numpy,
no loop per track) and take the noise as ``NoiseModel.vector()``; the tracker's update
step calls them directly. ``initiate``, ``predict`` and ``update`` take a ``NoiseModel``
instead, for the tests that check them against the 8x8 filter.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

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


def initiate_rows(boxes: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean (n, 8) at rest and covariance blocks (n, 3, 4) for new tracks from x1y1x2y2 boxes."""
    n = len(boxes)
    mean, P = np.zeros((n, 8)), np.zeros((n, 3, 4))
    wh = boxes[:, 2:4] - boxes[:, 0:2]
    mean[:, 0:2] = boxes[:, 0:2] + wh / 2
    mean[:, 2:4] = wh
    size = wh[:, [0, 1, 0, 1]]  # x and width scale with the width, y and height with the height
    P[:, 0] = np.square(q[INIT_POS] * size)
    P[:, 2] = np.square(q[INIT_VEL] * size)
    return mean, P


def predict_rows(mean: np.ndarray, P: np.ndarray, dt: float, q: np.ndarray) -> None:
    """Advance every row by ``dt`` seconds, in place (nothing moves for dt <= 0)."""
    if dt <= 0 or not len(mean):
        return
    a2 = q[ACCEL] ** 2
    add_pp = a2 * dt**3 / 3 + q[WALK] ** 2 * dt
    add_pv, add_vv = a2 * dt**2 / 2, a2 * dt
    size2 = np.square(mean[:, [2, 3, 2, 3]])  # the noise scales with the size before the move
    mean[:, 0:4] += dt * mean[:, 4:8]
    pp, pv, vv = P[:, 0], P[:, 1], P[:, 2]
    dt_vv = dt * vv
    pp += dt * (2.0 * pv + dt_vv)
    pp += add_pp * size2
    pv += dt_vv
    pv += add_pv * size2
    vv += add_vv * size2
    np.maximum(mean[:, 2:4], 1.0, out=mean[:, 2:4])  # a shrinking lost box stays a box


def update_rows(mean: np.ndarray, P: np.ndarray, rows: np.ndarray | None, boxes: np.ndarray, q: np.ndarray) -> None:
    """Correct track ``rows[i]`` with the x1y1x2y2 detection ``boxes[i]``, in place (each row
    at most once); ``rows=None``: row i with ``boxes[i]``, every row."""
    m, Pm = (mean, P) if rows is None else (mean[rows], P[rows])
    pp, pv, vv = Pm[:, 0], Pm[:, 1], Pm[:, 2]
    wh = boxes[:, 2:4] - boxes[:, 0:2]
    innov = np.concatenate((boxes[:, 0:2] + wh / 2, wh), axis=1)
    s = pp + q[MEAS] ** 2 * np.square(m[:, [2, 3, 2, 3]])  # measurement noise scales with the prior size
    kp, kv = pp / s, pv / s
    innov -= m[:, 0:4]
    m[:, 0:4] += kp * innov
    m[:, 4:8] += kv * innov
    vv -= kv * pv
    keep = 1.0 - kp
    pv *= keep
    pp *= keep
    if rows is not None:
        mean[rows], P[rows] = m, Pm


# -- the packed layout: a row's first 20 columns are its mean (8) and its P blocks (pp, pv,
# vv: 4 each), as the tracker keeps them (byte_update.py); one array, fewer numpy calls.
def initiate_packed(out: np.ndarray, boxes: np.ndarray, q: np.ndarray) -> None:
    """``initiate_rows`` into rows ``out`` (zeros) of the packed layout."""
    wh = boxes[:, 2:4] - boxes[:, 0:2]
    out[:, 0:2] = boxes[:, 0:2] + wh / 2
    out[:, 2:4] = wh
    size = wh[:, [0, 1, 0, 1]]
    out[:, 8:12] = np.square(q[INIT_POS] * size)
    out[:, 16:20] = np.square(q[INIT_VEL] * size)


def predict_packed(F: np.ndarray, dt: float, q: np.ndarray) -> None:
    """``predict_rows`` on the packed layout, in place."""
    if dt <= 0:
        return
    a2 = q[ACCEL] ** 2
    add_pp = a2 * dt**3 / 3 + q[WALK] ** 2 * dt
    add_pv, add_vv = a2 * dt**2 / 2, a2 * dt
    size2 = np.square(F[:, [2, 3, 2, 3]])  # the noise scales with the size before the move
    F[:, 0:4] += dt * F[:, 4:8]
    pp, pv, vv = F[:, 8:12], F[:, 12:16], F[:, 16:20]
    dt_vv = dt * vv
    pp += dt * (2.0 * pv + dt_vv)
    pp += add_pp * size2
    pv += dt_vv
    pv += add_pv * size2
    vv += add_vv * size2
    np.maximum(F[:, 2:4], 1.0, out=F[:, 2:4])  # a shrinking lost box stays a box


def update_packed(F: np.ndarray, boxes: np.ndarray, q: np.ndarray) -> None:
    """``update_rows`` on the packed layout, row i with ``boxes[i]``, in place."""
    pp, pv, vv = F[:, 8:12], F[:, 12:16], F[:, 16:20]
    wh = boxes[:, 2:4] - boxes[:, 0:2]
    innov = np.concatenate((boxes[:, 0:2] + wh / 2, wh), axis=1)
    innov -= F[:, 0:4]
    s = np.square(F[:, [2, 3, 2, 3]])  # measurement noise scales with the prior size
    s *= q[MEAS] ** 2
    s += pp
    kp, kv = pp / s, pv / s
    F[:, 0:4] += kp * innov
    F[:, 4:8] += kv * innov
    vv -= kv * pv
    keep = 1.0 - kp
    pv *= keep
    pp *= keep


def initiate(boxes: np.ndarray, noise: NoiseModel) -> tuple[np.ndarray, np.ndarray]:
    """Mean (n, 8) at rest and covariance blocks (n, 3, 4) for new tracks from x1y1x2y2 boxes."""
    return initiate_rows(np.asarray(boxes, np.float64).reshape(-1, 4), noise.vector())


def predict(mean: np.ndarray, P: np.ndarray, dt: float, noise: NoiseModel) -> None:
    """Advance every row by ``dt`` seconds, in place."""
    predict_rows(mean, P, float(dt), noise.vector())


def update(mean: np.ndarray, P: np.ndarray, rows: np.ndarray, boxes: np.ndarray, noise: NoiseModel) -> None:
    """Correct ``rows`` with their matched x1y1x2y2 detections, in place."""
    update_rows(mean, P, np.asarray(rows, np.int64), np.asarray(boxes, np.float64).reshape(-1, 4), noise.vector())
