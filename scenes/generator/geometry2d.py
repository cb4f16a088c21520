"""Footprint geometry (pure Python: called tens of thousands of times per scene) and the rounding
helper every placement uses."""

from __future__ import annotations

import math


def q(x: float, step: float = 0.01) -> float:
    """Rounds to a step (cm by default) and normalises -0.0, so files read cleanly."""
    return round(round(float(x) / step) * step, 4) + 0.0


def corners(cx, cy, l, w, yaw_deg):
    a = math.radians(yaw_deg)
    c, s = math.cos(a), math.sin(a)
    hx, hy = l / 2, w / 2
    return [(cx + c * x - s * y, cy + s * x + c * y) for x, y in ((-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy))]


def aabb(pts):
    xs = [p[0] for p in pts]
    ys = [p[1] for p in pts]
    return min(xs), min(ys), max(xs), max(ys)


def rect_pts(x0, y0, x1, y1):
    return [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]


def polys_overlap(A, B, margin=0.0) -> bool:
    """Separating-axis test for two convex quadrilaterals, grown by margin."""
    for P in (A, B):
        for i in range(2):
            ex, ey = P[i + 1][0] - P[i][0], P[i + 1][1] - P[i][1]
            n = math.hypot(ex, ey)
            nx, ny = -ey / n, ex / n
            pa = [x * nx + y * ny for x, y in A]
            pb = [x * nx + y * ny for x, y in B]
            if max(pa) + margin <= min(pb) or max(pb) + margin <= min(pa):
                return False
    return True


def point_rect_distance(p, pts) -> float:
    """Distance from a point to a convex quadrilateral (0 inside)."""
    (x0, y0), (x1, y1), _, (x3, y3) = pts
    ux, uy = x1 - x0, y1 - y0
    vx, vy = x3 - x0, y3 - y0
    lu, lv = math.hypot(ux, uy), math.hypot(vx, vy)
    dx, dy = p[0] - x0, p[1] - y0
    a = (dx * ux + dy * uy) / lu
    b = (dx * vx + dy * vy) / lv
    ea = max(0.0, -a, a - lu)
    eb = max(0.0, -b, b - lv)
    return math.hypot(ea, eb)
