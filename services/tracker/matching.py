"""Box geometry and assignment for the tracker: compiled (numba) kernels, no state.

The tracker's update step runs as one compiled call (byte_update.py), so the overlaps and
the optimal assignment it uses are compiled too. ``iou_matrix`` takes any boxes (and makes a
missing pad zeros) for the tests that check these kernels against plain references.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["assign", "iou_and_ioa", "iou_matrix", "linear_assignment", "xywh_to_xyxy", "xyxy_to_xywh"]


@njit(cache=True, nogil=True)
def padded_iou(a: np.ndarray, b: np.ndarray, pad: np.ndarray) -> np.ndarray:
    """Pairwise IoU of x1y1x2y2 boxes, (len(a), len(b)), buffered by ``pad`` (len(a), 2).

    Row i's box and every ``b`` box it is compared with are both grown by pad[i] (x, y) on
    each side; a zero pad is the plain IoU. Equal boxes still score 1, and an uncertain
    prediction (a new track, a long gap) still overlaps its object.
    """
    out = np.zeros((len(a), len(b)))
    for i in range(len(a)):
        px, py = 2.0 * pad[i, 0], 2.0 * pad[i, 1]
        area_a = (a[i, 2] - a[i, 0] + px) * (a[i, 3] - a[i, 1] + py)
        for j in range(len(b)):
            iw = min(a[i, 2], b[j, 2]) - max(a[i, 0], b[j, 0]) + px
            ih = min(a[i, 3], b[j, 3]) - max(a[i, 1], b[j, 1]) + py
            if iw > 0.0 and ih > 0.0:
                inter = iw * ih
                out[i, j] = inter / (area_a + (b[j, 2] - b[j, 0] + px) * (b[j, 3] - b[j, 1] + py) - inter)
    return out


@njit(cache=True, nogil=True)
def iou_and_ioa(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pairwise IoU and intersection over the area of the ``a`` box (how much of ``a`` is
    covered by ``b``), both (len(a), len(b)), in one pass."""
    iou, ioa = np.zeros((len(a), len(b))), np.zeros((len(a), len(b)))
    for i in range(len(a)):
        area_a = (a[i, 2] - a[i, 0]) * (a[i, 3] - a[i, 1])
        for j in range(len(b)):
            iw = min(a[i, 2], b[j, 2]) - max(a[i, 0], b[j, 0])
            ih = min(a[i, 3], b[j, 3]) - max(a[i, 1], b[j, 1])
            if iw > 0.0 and ih > 0.0:
                inter = iw * ih
                iou[i, j] = inter / (area_a + (b[j, 2] - b[j, 0]) * (b[j, 3] - b[j, 1]) - inter)
                ioa[i, j] = inter / area_a
    return iou, ioa


def iou_matrix(a: np.ndarray, b: np.ndarray, of_a: bool = False, pad: np.ndarray | None = None) -> np.ndarray:
    """Pairwise IoU of x1y1x2y2 boxes, (len(a), len(b)); with ``of_a``, intersection over
    the area of the ``a`` box; with ``pad`` (len(a), 2), the buffered IoU of ``padded_iou``."""
    a, b = np.ascontiguousarray(a, np.float64).reshape(-1, 4), np.ascontiguousarray(b, np.float64).reshape(-1, 4)
    if of_a:
        return iou_and_ioa(a, b)[1]
    return padded_iou(a, b, np.zeros((len(a), 2)) if pad is None else np.ascontiguousarray(pad, np.float64))


@njit(cache=True, nogil=True)
def linear_assignment(cost: np.ndarray) -> np.ndarray:
    """Minimum-cost assignment of a rectangular matrix with rows <= columns: the column of
    each row (every row gets one, no column twice).

    The shortest augmenting path method (Jonker-Volgenant as in Crouse 2016, the method
    behind scipy's ``linear_sum_assignment``), one row at a time with dual prices ``u``, ``v``;
    O(rows^2 columns). tests/tracker/test_kernels.py checks it against scipy.
    """
    nr, nc = cost.shape
    u, v = np.zeros(nr), np.zeros(nc)
    col4row, row4col = np.full(nr, -1, np.int64), np.full(nc, -1, np.int64)
    path = np.full(nc, -1, np.int64)
    for cur in range(nr):
        shortest = np.full(nc, np.inf)
        in_rows, in_cols = np.zeros(nr, np.bool_), np.zeros(nc, np.bool_)
        remaining = np.arange(nc)[::-1].copy()  # reversed: a constant matrix gives the identity
        left, low, i, sink = nc, 0.0, cur, -1
        while sink < 0:
            in_rows[i] = True
            best, lowest = -1, np.inf
            for it in range(left):
                j = remaining[it]
                reduced = low + cost[i, j] - u[i] - v[j]
                if reduced < shortest[j]:
                    path[j], shortest[j] = i, reduced
                if shortest[j] < lowest or (shortest[j] == lowest and row4col[j] < 0):
                    lowest, best = shortest[j], it
            if best < 0:  # only NaN left: no assignment is defined (scipy raises too)
                raise ValueError("linear_assignment: the cost matrix has no finite entry left")
            low = lowest
            j = remaining[best]
            if row4col[j] < 0:
                sink = j
            else:
                i = row4col[j]
            in_cols[j] = True
            left -= 1
            remaining[best] = remaining[left]
        u[cur] += low
        for r in range(nr):
            if in_rows[r] and r != cur:
                u[r] += low - shortest[col4row[r]]
        for c in range(nc):
            if in_cols[c]:
                v[c] -= low - shortest[c]
        j = sink
        while True:
            r = path[j]
            row4col[j] = r
            col4row[r], j = j, col4row[r]
            if r == cur:
                break
    return col4row


@njit(cache=True, nogil=True)
def assign(cost: np.ndarray, thresh: float) -> tuple[np.ndarray, np.ndarray]:
    """Optimal matching that may leave rows/columns unmatched at cost ``thresh``.

    Promise: the pairs (rows ascending) minimise the total cost where each row and column
    left unmatched costs ``thresh / 2`` (lapjv's ``cost_limit``, ByteTrack's assignment), and
    every returned pair costs less than ``thresh``. Rows and columns with no admissible pair
    are cut first; when no row or column has two admissible pairs left, those pairs are the
    optimum and no assignment is solved (the common case on sparse scenes).
    """
    ok = cost < thresh
    rows_ok, cols_ok = np.nonzero(ok.sum(axis=1))[0], np.nonzero(ok.sum(axis=0))[0]
    n_ok = ok.sum()
    if n_ok == 0:
        return np.empty(0, np.int64), np.empty(0, np.int64)
    if len(rows_ok) == len(cols_ok) == n_ok:  # a permutation: one pair per row and column
        r, c = np.nonzero(ok)
        return r.astype(np.int64), c.astype(np.int64)
    sub = np.empty((len(rows_ok), len(cols_ok)))
    for a in range(len(rows_ok)):
        for b in range(len(cols_ok)):
            sub[a, b] = min(cost[rows_ok[a], cols_ok[b]], thresh)
    if len(rows_ok) <= len(cols_ok):
        r, c = np.arange(len(rows_ok)), linear_assignment(sub)
    else:  # columns as rows, then back in row order
        c, r = np.arange(len(cols_ok)), linear_assignment(sub.T.copy())
        order = np.argsort(r)
        r, c = r[order], c[order]
    keep = np.zeros(len(r), np.bool_)
    for k in range(len(r)):
        keep[k] = sub[r[k], c[k]] < thresh
    return rows_ok[r[keep]].astype(np.int64), cols_ok[c[keep]].astype(np.int64)


@njit(cache=True, nogil=True)
def xyxy_to_xywh(b: np.ndarray) -> np.ndarray:
    """x1 y1 x2 y2 -> centre x, centre y, width, height."""
    out = np.empty((len(b), 4))
    for i in range(len(b)):
        w, h = b[i, 2] - b[i, 0], b[i, 3] - b[i, 1]
        out[i, 0], out[i, 1], out[i, 2], out[i, 3] = b[i, 0] + w / 2, b[i, 1] + h / 2, w, h
    return out


@njit(cache=True, nogil=True)
def xywh_to_xyxy(m: np.ndarray) -> np.ndarray:
    """centre x, centre y, width, height (first 4 columns) -> x1 y1 x2 y2."""
    out = np.empty((len(m), 4))
    for i in range(len(m)):
        hw, hh = m[i, 2] / 2, m[i, 3] / 2
        out[i, 0], out[i, 1], out[i, 2], out[i, 3] = m[i, 0] - hw, m[i, 1] - hh, m[i, 0] + hw, m[i, 1] + hh
    return out
