"""Plane geometry for zones and lines: anchors, polygons, circles, segments, homographies.

Pure Python on tuples: a frame has tens of tracks and a handful of zones, where numpy's per-call
cost would exceed the arithmetic (bench/zones.py measures it).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

XY = tuple[float, float]


def anchor_point(box: Sequence[float], anchor: str) -> XY:
    """The point of box ``x1, y1, x2, y2`` that ``anchor`` names (image y grows downwards)."""
    x1, y1, x2, y2 = box
    cx = (x1 + x2) / 2
    if anchor == "center":
        return cx, (y1 + y2) / 2
    if anchor == "top_center":
        return cx, y1
    if anchor == "bottom_left":
        return x1, y2
    if anchor == "bottom_right":
        return x2, y2
    return cx, y2


def inside_polygon(p: XY, polygon: Sequence[Sequence[float]]) -> bool:
    """Even-odd rule; a point on an edge counts as inside on two of the four sides only, which
    is what makes adjacent zones share no point twice."""
    x, y = p
    inside = False
    n = len(polygon)
    for i in range(n):
        ax, ay = polygon[i]
        bx, by = polygon[(i + 1) % n]
        if (ay > y) != (by > y):
            cross_x = ax + (y - ay) * (bx - ax) / (by - ay)
            if x < cross_x:
                inside = not inside
    return inside


def inside_circle(p: XY, circle: Sequence[float]) -> bool:
    cx, cy, r = circle
    return (p[0] - cx) ** 2 + (p[1] - cy) ** 2 <= r * r


def signed_distance(p: XY, a: XY, b: XY) -> float:
    """Distance of ``p`` from the infinite line a→b: positive on its right-hand side as drawn
    on screen (image y down), negative on its left."""
    dx, dy = b[0] - a[0], b[1] - a[1]
    return (dx * (p[1] - a[1]) - dy * (p[0] - a[0])) / math.hypot(dx, dy)


def crosses_segment(p: XY, q: XY, a: XY, b: XY) -> bool:
    """Whether the path p→q meets the segment a→b itself, not its extension."""
    d1, d2 = signed_distance(p, a, b), signed_distance(q, a, b)
    if d1 == d2:
        return False
    t = d1 / (d1 - d2)  # where along p→q the infinite line is met
    hit = (p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1]))
    dx, dy = b[0] - a[0], b[1] - a[1]
    along = ((hit[0] - a[0]) * dx + (hit[1] - a[1]) * dy) / (dx * dx + dy * dy)
    return 0.0 <= along <= 1.0


def apply_homography(h: Sequence[float], p: XY) -> XY | None:
    """``h`` (3x3 row-major) applied to ``p``; None where the point maps to infinity (above the
    horizon of a ground plane)."""
    x, y = p
    w = h[6] * x + h[7] * y + h[8]
    if not abs(w) > 1e-12:
        return None
    return (h[0] * x + h[1] * y + h[2]) / w, (h[3] * x + h[4] * y + h[5]) / w
