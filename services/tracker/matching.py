"""Box geometry and assignment for the tracker: numpy, no state, nothing to compile.

The update step (byte_update.py) keeps its candidate matches as pairs (track row, detection,
similarity) rather than as a tracks x detections matrix, so a frame costs in proportion to
the pairs that can match: many classes (each box only meets its own class), or many boxes
far apart, stay cheap. ``assign_pairs`` solves one stage on those pairs; the optimal
assignment itself is scipy's ``linear_sum_assignment``, needed only where a track or a
detection has two admissible partners (rare on real scenes). ``iou_matrix`` and ``assign``
take dense inputs, for callers and tests that have a full matrix.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

__all__ = [
    "assign",
    "assign_pairs",
    "iou_and_ioa",
    "iou_matrix",
    "linear_assignment",
    "padded_iou",
    "xywh_to_xyxy",
    "xyxy_to_xywh",
]

_NONE = np.empty(0, np.int64)
BLOCK_LIMIT = 1 << 14  # an assignment block larger than this is split into its connected parts


def padded_iou(a: np.ndarray, b: np.ndarray, pad: np.ndarray | None) -> np.ndarray:
    """Pairwise IoU of x1y1x2y2 boxes, (len(a), len(b)), buffered by ``pad`` (len(a), 2).

    Row i's box and every ``b`` box it is compared with are both grown by pad[i] (x, y) on
    each side; a zero (or None) pad is the plain IoU. Equal boxes still score 1, and an
    uncertain prediction (a new track, a long gap) still overlaps its object.
    """
    lo_a, hi_a, lo_b, hi_b = a[:, None, :2], a[:, None, 2:], b[None, :, :2], b[None, :, 2:]
    wh = np.minimum(hi_a, hi_b) - np.maximum(lo_a, lo_b)
    size_a, size_b = a[:, 2:] - a[:, :2], b[:, 2:] - b[:, :2]
    if pad is None:
        area_b = size_b[:, 0] * size_b[:, 1]
    else:
        grow = 2.0 * pad
        wh += grow[:, None, :]
        size_a = size_a + grow
        grown_b = size_b[None, :, :] + grow[:, None, :]
        area_b = grown_b[..., 0] * grown_b[..., 1]
    np.maximum(wh, 0.0, out=wh)
    inter = wh[..., 0] * wh[..., 1]
    return inter / ((size_a[:, 0] * size_a[:, 1])[:, None] + area_b - inter)


def pair_iou(a: np.ndarray, b: np.ndarray, pad: np.ndarray | None) -> np.ndarray:
    """``padded_iou`` of the pairs (a[k], b[k]): equal lengths in, one IoU per pair out."""
    wh = np.minimum(a[:, 2:], b[:, 2:]) - np.maximum(a[:, :2], b[:, :2])
    size_a, size_b = a[:, 2:] - a[:, :2], b[:, 2:] - b[:, :2]
    if pad is not None:
        grow = 2.0 * pad
        wh += grow
        size_a, size_b = size_a + grow, size_b + grow
    np.maximum(wh, 0.0, out=wh)
    inter = wh[:, 0] * wh[:, 1]
    return inter / (size_a[:, 0] * size_a[:, 1] + size_b[:, 0] * size_b[:, 1] - inter)


def iou_and_ioa(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pairwise IoU and intersection over the area of the ``a`` box (how much of ``a`` is
    covered by ``b``), both (len(a), len(b)), in one pass."""
    wh = np.minimum(a[:, None, 2:], b[None, :, 2:]) - np.maximum(a[:, None, :2], b[None, :, :2])
    np.maximum(wh, 0.0, out=wh)
    inter = wh[..., 0] * wh[..., 1]
    size_a, size_b = a[:, 2:] - a[:, :2], b[:, 2:] - b[:, :2]
    area_a = (size_a[:, 0] * size_a[:, 1])[:, None]
    return inter / (area_a + size_b[:, 0] * size_b[:, 1] - inter), inter / area_a


def iou_matrix(a: np.ndarray, b: np.ndarray, of_a: bool = False, pad: np.ndarray | None = None) -> np.ndarray:
    """Pairwise IoU of x1y1x2y2 boxes, (len(a), len(b)); with ``of_a``, intersection over
    the area of the ``a`` box; with ``pad`` (len(a), 2), the buffered IoU of ``padded_iou``."""
    a, b = np.asarray(a, np.float64).reshape(-1, 4), np.asarray(b, np.float64).reshape(-1, 4)
    if of_a:
        return iou_and_ioa(a, b)[1]
    return padded_iou(a, b, None if pad is None else np.asarray(pad, np.float64).reshape(-1, 2))


def linear_assignment(cost: np.ndarray) -> np.ndarray:
    """Minimum-cost assignment of a rectangular matrix with rows <= columns: the column of
    each row (every row gets one, no column twice). scipy's shortest augmenting path
    (Jonker-Volgenant as in Crouse 2016); it refuses a matrix with NaN (ValueError)."""
    return linear_sum_assignment(cost)[1].astype(np.int64)


def assign_pairs(rows: np.ndarray, cols: np.ndarray, cost: np.ndarray, thresh: float) -> tuple[np.ndarray, np.ndarray]:
    """Optimal matching over candidate pairs (rows[k], cols[k]) of cost[k]; a pair that is not
    listed costs ``thresh`` (cannot match).

    Promise: the pairs returned (rows ascending) minimise the total cost where each row and
    column left unmatched costs ``thresh / 2`` (lapjv's ``cost_limit``, ByteTrack's
    assignment), and every one costs less than ``thresh``. The pairs must be listed in
    row-major order, each at most once. When no row or column has two admissible pairs,
    those pairs are the optimum and nothing is solved (the common case on real scenes).
    """
    ok = cost < thresh
    r, c, k = rows[ok], cols[ok], cost[ok]
    if not len(r):
        return _NONE, _NONE
    rl, cl = r.tolist(), c.tolist()
    if len(set(rl)) == len(rl) and len(set(cl)) == len(cl):  # a partial permutation
        return r, c
    rows_ok, r_at = np.unique(r, return_inverse=True)
    cols_ok, c_at = np.unique(c, return_inverse=True)
    if len(rows_ok) * len(cols_ok) > BLOCK_LIMIT:  # many boxes: solve each connected part alone
        a, b = _by_component(r_at, c_at, k, len(rows_ok), len(cols_ok), thresh)
    else:
        a, b = _solve(r_at, c_at, k, len(rows_ok), len(cols_ok), thresh)
    return rows_ok[a], cols_ok[b]


def _solve(r: np.ndarray, c: np.ndarray, cost: np.ndarray, n: int, m: int, thresh: float):
    """The thresholded optimum of the (n, m) block holding pairs (r, c): its kept pairs."""
    sub = np.full((n, m), float(thresh))
    sub[r, c] = cost
    a, b = linear_sum_assignment(sub)  # rows ascending, whichever side is longer
    keep = sub[a, b] < thresh
    return a[keep], b[keep]


def _by_component(r: np.ndarray, c: np.ndarray, cost: np.ndarray, n: int, m: int, thresh: float):
    """``_solve`` on each connected part of the pairs' graph: the same optimum (no pair
    joins two parts), without an (n, m) matrix. Rows ascending."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    alone = (np.bincount(r, minlength=n)[r] == 1) & (np.bincount(c, minlength=m)[c] == 1)
    rows, cols = [r[alone]], [c[alone]]  # a pair with no rival is in the optimum (it costs < thresh)
    r, c, cost = r[~alone], c[~alone], cost[~alone]
    graph = coo_matrix((np.ones(len(r)), (r, n + c)), shape=(n + m, n + m))
    _, part = connected_components(graph, directed=False)
    order = np.argsort(part[r], kind="stable")
    bounds = np.flatnonzero(np.diff(part[r][order])) + 1
    for idx in np.split(order, bounds) if len(order) else []:
        ur, ra = np.unique(r[idx], return_inverse=True)
        uc, ca = np.unique(c[idx], return_inverse=True)
        a, b = _solve(ra, ca, cost[idx], len(ur), len(uc), thresh)
        rows.append(ur[a])
        cols.append(uc[b])
    out_r, out_c = np.concatenate(rows), np.concatenate(cols)
    keep = np.argsort(out_r, kind="stable")
    return out_r[keep], out_c[keep]


def assign(cost: np.ndarray, thresh: float) -> tuple[np.ndarray, np.ndarray]:
    """``assign_pairs`` on a dense cost matrix: every entry is a candidate pair."""
    cost = np.asarray(cost, np.float64)
    if not cost.size:
        return _NONE, _NONE
    r, c = np.nonzero(cost < thresh)
    return assign_pairs(r.astype(np.int64), c.astype(np.int64), cost[r, c], thresh)


def xyxy_to_xywh(b: np.ndarray) -> np.ndarray:
    """x1 y1 x2 y2 -> centre x, centre y, width, height."""
    wh = b[:, 2:4] - b[:, 0:2]
    return np.concatenate((b[:, 0:2] + wh / 2, wh), axis=1)


def xywh_to_xyxy(m: np.ndarray) -> np.ndarray:
    """centre x, centre y, width, height (first 4 columns) -> x1 y1 x2 y2."""
    half = m[:, 2:4] / 2
    return np.concatenate((m[:, 0:2] - half, m[:, 0:2] + half), axis=1)
