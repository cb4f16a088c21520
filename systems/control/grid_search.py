"""Local planner map view, clearance helpers and grid search (``plan_path``), pure numpy.

``MapView`` holds the boolean layers of one OccupancyMap; ``hazard_distance`` / ``footprint_ok`` /
``box_footprint_ok`` / ``inflated_mask`` measure clearance to its hazard cells (OCCUPIED, NEGATIVE, outside the map);
``clearance_margins`` / ``reachable_clearance`` give the margins the planner, the look-ahead and
the safety filter share; ``plan_path`` is the ellipse-bounded 8-connected Dijkstra, string pulling
and corner pushing of step 2 of ``systems.control.local_planner``'s tick.
"""


import dataclasses
import math

import cv2
import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from models.go2.params import Go2Params
from systems.control.planner_config import LocalPlannerConfig, passage_radius
from systems.nputil import column_max, column_min
from systems.types import FREE, NEGATIVE, OCCUPIED, OccupancyMap

_SQRT2 = math.sqrt(2.0)
# The clip ufunc np.clip ends in (its Python wrappers cost more than small clips themselves).
_clip = getattr(getattr(np, "_core", None), "umath", np).clip


# ----------------------------------------------------------------------------------------------
# Map view (immutable per-map arrays)
# ----------------------------------------------------------------------------------------------


def map_key(occupancy: OccupancyMap) -> tuple:
    """Identity of a map for change detection: timestamp, shape, origin and resolution (a mapper
    must give each new map content a new timestamp; copies of one map compare equal)."""
    cells = getattr(occupancy, "cells", None)
    shape = tuple(cells.shape) if isinstance(cells, np.ndarray) else ()
    try:
        origin = (float(occupancy.origin[0]), float(occupancy.origin[1]))
    except Exception:  # noqa: BLE001 - malformed map: its key just never matches
        origin = (math.nan, math.nan)
    return (float(occupancy.timestamp), shape, origin, float(occupancy.resolution))


class MapView:
    """Boolean layers of one OccupancyMap, copied once; immutable and shared between copies."""

    __slots__ = ("key", "origin", "resolution", "shape", "hazard", "free", "unknown", "_cache")

    def __init__(self, occupancy: OccupancyMap):
        cells = np.asarray(occupancy.cells)
        self.key = map_key(occupancy)
        self.origin = np.array([float(occupancy.origin[0]), float(occupancy.origin[1])])
        self.resolution = float(occupancy.resolution)
        self.shape = tuple(cells.shape)
        self.hazard = (cells == OCCUPIED) | (cells == NEGATIVE)
        self.free = cells == FREE
        self.unknown = ~(self.hazard | self.free)  # UNKNOWN and any unexpected code
        for a in (self.hazard, self.free, self.unknown):
            a.flags.writeable = False
        self._cache = {}  # derived, deterministic data of this view (see ``cached``)

    def cached(self, key, make):
        """``make()``, computed once per view and key (the view is immutable, so is the value)."""
        try:
            cache = self._cache
        except AttributeError:  # a view built without __init__ (unpickled)
            cache = self._cache = {}
        if key not in cache:
            cache[key] = make()
        return cache[key]

    def __deepcopy__(self, memo):
        return self  # immutable

    def __copy__(self):
        return self

    def cell_of(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        ij = np.floor((np.asarray(xy, float) - self.origin) / self.resolution).astype(np.int64)
        return ij[..., 1], ij[..., 0]  # row (y), col (x)

    def in_bounds(self, row, col):
        return (row >= 0) & (row < self.shape[0]) & (col >= 0) & (col < self.shape[1])


def make_map_view(occupancy: OccupancyMap | None) -> tuple[MapView | None, str]:
    """MapView of ``occupancy``, or (None, fault kind) when it cannot be planned on."""
    if occupancy is None or not isinstance(getattr(occupancy, "cells", None), np.ndarray):
        return None, "bad_map"
    cells = occupancy.cells
    if cells.ndim != 2 or cells.size == 0:
        return None, "empty_map"
    try:
        res = float(occupancy.resolution)
        ox, oy = float(occupancy.origin[0]), float(occupancy.origin[1])
    except Exception:  # noqa: BLE001
        return None, "bad_map"
    if not (math.isfinite(res) and res > 0 and math.isfinite(ox) and math.isfinite(oy)):
        return None, "bad_map"
    return MapView(occupancy), ""


def hazard_squares(view: MapView, points: np.ndarray,
                    reach: float) -> tuple[np.ndarray, np.ndarray]:
    """Lower-left corners (x0, y0) of the hazard cells (OCCUPIED, NEGATIVE, outside the map) in
    the points' bounding box grown by ``reach``."""
    res = view.resolution
    H, W = view.shape
    # Scalar float arithmetic: the same IEEE operations as the (2,)-array expressions
    # floor((column_min(points) - reach - origin) / res), at a fraction of the overhead.
    if points.dtype == np.float64 and view.origin.dtype == np.float64:
        ox, oy = float(view.origin[0]), float(view.origin[1])
        xs, ys = points[:, 0], points[:, 1]
        c0 = math.floor((float(xs.min()) - reach - ox) / res)
        r0 = math.floor((float(ys.min()) - reach - oy) / res)
        c1 = math.floor((float(xs.max()) + reach - ox) / res) + 1
        r1 = math.floor((float(ys.max()) + reach - oy) / res) + 1
    else:
        lo = np.floor((column_min(points) - reach - view.origin) / res).astype(int)
        hi = np.floor((column_max(points) + reach - view.origin) / res).astype(int) + 1
        c0, r0, c1, r1 = int(lo[0]), int(lo[1]), int(hi[0]), int(hi[1])
    if r0 >= 0 and c0 >= 0 and r1 <= H and c1 <= W:
        rr, cc = np.nonzero(view.hazard[r0:r1, c0:c1])
    else:  # the box sticks out of the map: the outside is hazardous
        sub = np.ones((r1 - r0, c1 - c0), bool)
        a0, a1, b0, b1 = max(r0, 0), min(r1, H), max(c0, 0), min(c1, W)
        if a1 > a0 and b1 > b0:
            sub[a0 - r0:a1 - r0, b0 - c0:b1 - c0] = view.hazard[a0:a1, b0:b1]
        rr, cc = np.nonzero(sub)
    return view.origin[0] + (cc + c0) * res, view.origin[1] + (rr + r0) * res


def _square_distances(pts: np.ndarray, x0: np.ndarray, y0: np.ndarray, res: float) -> np.ndarray:
    """(K, N) exact distances from points to the squares [x0, x0 + res] x [y0, y0 + res]."""
    dx = np.maximum(np.maximum(x0 - pts[:, 0:1], pts[:, 0:1] - x0 - res), 0.0)
    dy = np.maximum(np.maximum(y0 - pts[:, 1:2], pts[:, 1:2] - y0 - res), 0.0)
    return np.sqrt(dx * dx + dy * dy)


def _square_min_distances(pts: np.ndarray, x0: np.ndarray, y0: np.ndarray, res: float) -> np.ndarray:
    """``_square_distances(pts, x0, y0, res).min(axis=1)``, bit for bit, with fewer (K, N)
    temporaries: x0 - p is the exact negative of p - x0 (rounding is symmetric), and the square
    root is taken after the minimum (a correctly rounded sqrt is monotone)."""
    u = np.subtract(x0[None, :], pts[:, 0:1])  # x0 - px
    v = np.negative(u)
    v -= res  # (px - x0) - res
    np.maximum(u, v, out=u)
    np.maximum(u, 0.0, out=u)
    u *= u
    w = np.subtract(y0[None, :], pts[:, 1:2])
    np.negative(w, out=v)
    v -= res
    np.maximum(w, v, out=w)
    np.maximum(w, 0.0, out=w)
    w *= w
    u += w
    return np.sqrt(u.min(axis=1))


def hazard_distance(view: MapView, points: np.ndarray, reach: float,
                    squares: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """Exact distance (m) from each point to the nearest hazard cell square, capped at ``reach``.

    Hazards are OCCUPIED and NEGATIVE cells and every cell outside the map. ``squares`` may
    pass ``hazard_squares`` of a region covering the points grown by ``reach``.
    """
    pts = np.asarray(points, float).reshape(-1, 2)
    if len(pts) == 0:
        return np.zeros(0)
    x0, y0 = hazard_squares(view, pts, reach) if squares is None else squares
    if len(x0) == 0:
        return np.full(len(pts), float(reach))
    step = max(1, 200_000 // len(x0))
    if step >= len(pts):
        return np.minimum(float(reach), _square_min_distances(pts, x0, y0, view.resolution))
    best = np.full(len(pts), float(reach))
    for k in range(0, len(pts), step):
        d = _square_min_distances(pts[k:k + step], x0, y0, view.resolution)
        best[k:k + step] = np.minimum(best[k:k + step], d)
    return best


def segment_clear(view: MapView, a: np.ndarray, b: np.ndarray, spacing: float, need: float,
                  squares: tuple[np.ndarray, np.ndarray]) -> bool:
    """``(hazard_distance(view, segment_samples(a, b, spacing), reach, squares)[1:] >= need).all()``
    for any ``reach`` > ``need``, exactly, checking only the squares that can come within
    ``need`` of the segment: a square whose centre lies >= need + res / sqrt(2) + 1 um from the
    segment a -> b is farther than ``need`` from every sample on it."""
    x0, y0 = squares
    if len(x0) == 0:
        return True  # (segment_samples gives >= 2 samples)
    res = view.resolution
    half = 0.5 * res
    d0, d1 = float(b[0] - a[0]), float(b[1] - a[1])
    cx = x0 + (half - float(a[0]))
    cy = y0 + (half - float(a[1]))
    L2 = d0 * d0 + d1 * d1
    if L2 > 0:
        t = (cx * d0 + cy * d1) / L2
        _clip(t, 0.0, 1.0, out=t)
        cx -= t * d0
        cy -= t * d1
    r = need + res / _SQRT2 + 1e-6
    near = (cx * cx + cy * cy) < r * r
    if not near.any():
        return True
    seg = segment_samples(a, b, spacing)
    return bool((_square_min_distances(seg[1:], x0[near], y0[near], res) >= need).all())


def footprint_ok(view: MapView, pts: np.ndarray, radius: float, margin: float) -> np.ndarray:
    """Per sample of a motion starting at ``pts[0]``: True while the footprint disk of ``radius``
    enters no hazard cell. A cell counts as entered when the disk grown by ``margin`` (the
    clearance dip possible between samples) overlaps it; a cell the start already overlaps may
    stay overlapped but not deeper (the robot may back out, never push in)."""
    pts = np.asarray(pts, float).reshape(-1, 2)
    x0, y0 = hazard_squares(view, pts, radius + margin)
    ok = np.ones(len(pts), bool)
    if len(x0) == 0:
        return ok
    d = _square_distances(pts, x0, y0, view.resolution)
    near = d < radius + margin
    touched = near[0]
    bad = near & ~(touched & (d >= d[0] - 1e-9))
    ok[1:] = ~bad[1:].any(axis=1)
    return ok


def box_footprint_ok(view: MapView, poses: np.ndarray, half_length: float, half_width: float,
                     margin: float) -> np.ndarray:
    """Per pose (x, y, yaw) of a motion starting at ``poses[0]``: True while the oriented box
    (half extents along the base's x and y) keeps ``margin`` from every hazard cell, each taken as
    its circumscribed disc (res / sqrt(2) about its centre; conservative). A start pose already
    closer than ``margin`` may move on while its clearance (to the nearest cell) never drops below
    the start's and no cell gets overlapped that was not, or deeper than it was: it may back out or
    slide along a wall, never push in. (A per-cell rule, as in
    ``footprint_ok``, refused every slide along a wall the box had come within its margin of:
    each step brings new cells of the wall within the margin, so a robot hemmed in on two sides
    could neither turn nor move, calibration occlusion:5000.)"""
    poses = np.asarray(poses, float).reshape(-1, 3)
    ok = np.ones(len(poses), bool)
    res = view.resolution
    x0, y0 = hazard_squares(view, poses[:, :2], math.hypot(half_length, half_width) + margin + res)
    if len(x0) == 0:
        return ok
    dx = (x0 + 0.5 * res)[None, :] - poses[:, 0:1]
    dy = (y0 + 0.5 * res)[None, :] - poses[:, 1:2]
    c, s = np.cos(poses[:, 2:3]), np.sin(poses[:, 2:3])
    # In place, the same IEEE operations as
    #   ex = max(|c dx + s dy| - hl, 0), ey = max(|-s dx + c dy| - hw, 0),
    #   d = sqrt(ex ex + ey ey) - res / sqrt(2)
    # ((-s) dx is exactly -(s dx), and a + b = b + a).
    ex = c * dx
    ex += s * dy
    np.abs(ex, out=ex)
    ex -= half_length
    np.maximum(ex, 0.0, out=ex)
    ey = c * dy
    ey -= s * dx
    np.abs(ey, out=ey)
    ey -= half_width
    np.maximum(ey, 0.0, out=ey)
    ex *= ex
    ey *= ey
    ex += ey
    d = np.sqrt(ex, out=ex)
    d -= res / _SQRT2
    clear = d.min(axis=1)
    floor = min(margin, float(clear[0])) - 1e-9
    # ... and no cell is overlapped that was not at the start, none deeper than at the start.
    no_deeper = (d[1:] >= np.minimum(d[0], 0.0)[None, :] - 1e-9).all(axis=1)
    ok[1:] = (clear[1:] >= floor) & no_deeper
    return ok


def _inflation_kernel(res: float, radius: float) -> np.ndarray:
    """Offsets of the cells whose square lies closer than ``radius`` to the centre cell's centre."""
    n = int(math.ceil(radius / res)) + 1
    a = np.maximum(np.abs(np.arange(-n, n + 1)) - 0.5, 0.0) * res
    return ((a[:, None] ** 2 + a[None, :] ** 2) < radius ** 2).astype(np.uint8)


def inflated_mask(view: MapView, r0: int, r1: int, c0: int, c1: int, radius: float) -> np.ndarray:
    """Fine cells of rows [r0, r1) x cols [c0, c1) (may stick out of the map) whose centre lies
    closer than ``radius`` to a hazard cell; cells outside the map are hazards."""
    k = _inflation_kernel(view.resolution, radius)
    p = k.shape[0] // 2
    H, W = view.shape
    src = np.ones((r1 - r0 + 2 * p, c1 - c0 + 2 * p), np.uint8)
    a0, a1 = max(r0 - p, 0), min(r1 + p, H)
    b0, b1 = max(c0 - p, 0), min(c1 + p, W)
    if a1 > a0 and b1 > b0:
        src[a0 - (r0 - p):a1 - (r0 - p), b0 - (c0 - p):b1 - (c0 - p)] = view.hazard[a0:a1, b0:b1]
    out = cv2.dilate(src, k, borderType=cv2.BORDER_CONSTANT, borderValue=1)
    return out[p:-p, p:-p].astype(bool)


def clearance_margins(resolution: float, config: LocalPlannerConfig) -> tuple[float, float]:
    """(planner margin, look-ahead margin) added to the planning radius.

    The planner blocks fine cells whose centre is closer than r + m_plan to a hazard; any point
    of a planned path then lies in an unblocked cell and has exact clearance
    >= r + m_plan - res/sqrt(2) - res/16 (string-pulling samples every res/8). The look-ahead
    accepts points with exact clearance >= r + m_look, m_look = that bound, so an unchanged map
    never truncates a planned path; its segment samples (res/8) keep >= r + m_look - res/16,
    above the safety filter's sampled test (res/4 spacing) at radius r.
    """
    m_plan = max(config.inflation_margin, resolution * (1 / _SQRT2 + 1 / 8) + 0.005)
    m_look = m_plan - resolution * (1 / _SQRT2 + 1 / 16) - 1e-6
    return m_plan, m_look


def reachable_clearance(planning_radius: float, resolution: float, config: LocalPlannerConfig) -> float:
    """Clearance (m, from a cell centre to the nearest obstacle cell *centre*) that a cell needs
    so that the planner can stand on it: the planner blocks centres closer than
    planning_radius + m_plan to an obstacle *square*, which is at most res / sqrt(2) nearer than
    its centre. The value map uses it for P_t, so every candidate and target goal it hands the
    planner is one the planner can reach (with the bare planning radius, target goals inside
    the planner's margin were snapped back and the base could stop just beyond stop distance).
    """
    return float(planning_radius + clearance_margins(resolution, config)[0] + resolution / _SQRT2)


# ----------------------------------------------------------------------------------------------
# Path planning
# ----------------------------------------------------------------------------------------------


@dataclasses.dataclass(kw_only=True)
class PathPlan:
    """Result of ``plan_path``."""

    status: str = "unreachable"  # "ok" | "unreachable"
    detail: str = ""  # why unreachable, or "" / "goal_snapped" / "start_snapped"
    path: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 2)))  # (K, 2) world
    cost: float = math.inf  # search cost (FREE metre = 1)
    goal_xy: np.ndarray | None = None  # the goal actually planned to (snapped if needed)
    cost_bound: float = math.inf  # the search's cost bound (inf: whole map)
    nodes: int = 0  # search graph size (coarse cells), summed over the tries


_OFFSETS = ((-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1))


def grid_graph(passable: np.ndarray, cost: np.ndarray, cell_size: float):
    """8-connected directed graph over the passable cells (no corner cutting).

    Returns (CSR matrix with 8 slots per node, node row, node col, id grid (H, W) with -1 for
    non-nodes). Edge weight = length * mean per-metre cost of its two cells; missing edges are
    +inf self loops.
    """
    H, W = passable.shape
    rr, cc = np.nonzero(passable)
    M = len(rr)
    ids = np.full((H + 2, W + 2), -1, np.int32)
    ids[rr + 1, cc + 1] = np.arange(M, dtype=np.int32)
    flat_ids = ids.ravel()
    here = (rr + 1) * (W + 2) + (cc + 1)
    uniform = bool((cost == cost.flat[0]).all()) if cost.size else True
    if not uniform:
        pc = np.pad(cost, 1, constant_values=1.0).ravel()
        c_here = pc[here]
    self_ids = np.arange(M, dtype=np.int32)
    nbs, oks = {}, {}
    for dr, dc in _OFFSETS:
        nbs[dr, dc] = nb = flat_ids.take(here + (dr * (W + 2) + dc))
        oks[dr, dc] = nb >= 0
    cols_i, cols_d = [], []
    for dr, dc in _OFFSETS:
        ok = oks[dr, dc]
        if dr and dc:
            ok = ok & oks[dr, 0] & oks[0, dc]
        length = cell_size * (_SQRT2 if dr and dc else 1.0)
        if uniform:
            w = np.full(M, length * float(cost.flat[0]) if cost.size else length)
        else:
            w = (0.5 * length) * (c_here + pc.take(here + (dr * (W + 2) + dc)))
        w[~ok] = np.inf
        nb = nbs[dr, dc].copy()
        nb[~ok] = self_ids[~ok]
        cols_i.append(nb)
        cols_d.append(w)
    indices = np.stack(cols_i, axis=1).ravel()
    data = np.stack(cols_d, axis=1).ravel()
    graph = csr_matrix((data, indices, np.arange(0, 8 * M + 1, 8)), shape=(M, M))
    return graph, rr, cc, ids[1:-1, 1:-1]


def segment_samples(a: np.ndarray, b: np.ndarray, spacing: float) -> np.ndarray:
    d = b - a
    n = max(int(math.ceil(math.hypot(d[0], d[1]) / spacing)), 1)
    return a + (np.arange(n + 1) / n)[:, None] * d


def _pool_any(a: np.ndarray, f: int) -> np.ndarray:
    out = a[0::f, 0::f].copy()
    for i in range(f):
        for j in range(f):
            if i or j:
                out |= a[i::f, j::f]
    return out


class _Window:
    """Fine rows [r0, r1) x cols [c0, c1) (aligned to the coarse factor f) of the search."""

    def __init__(self, view: MapView, r0, r1, c0, c1, f, radius, unknown_cost,
                 turn_radius: float | None = None, passage_cost: float = 0.0):
        self.view, self.r0, self.r1, self.c0, self.c1, self.f = view, r0, r1, c0, c1, f
        infl = inflated_mask(view, r0, r1, c0, c1, radius)
        H, W = view.shape
        unk = np.zeros((r1 - r0, c1 - c0), bool)
        a0, a1, b0, b1 = max(r0, 0), min(r1, H), max(c0, 0), min(c1, W)
        unk[a0 - r0:a1 - r0, b0 - c0:b1 - c0] = view.unknown[a0:a1, b0:b1]
        # Fine codes for line-of-sight tests: bit 0 = inflated, bit 1 = unknown, bit 2 = passage.
        self.code = infl.astype(np.uint8) | (unk.astype(np.uint8) << 1)
        self.blocked = infl if f == 1 else _pool_any(infl, f)
        self.cost = np.where(unk if f == 1 else _pool_any(unk, f), 1.0 + unknown_cost, 1.0)
        if turn_radius is not None and turn_radius > radius:
            # Passage cells (bit 2): the box passes lengthwise but cannot turn in place there.
            narrow = inflated_mask(view, r0, r1, c0, c1, turn_radius) & ~infl
            self.code |= narrow.astype(np.uint8) << 2
            if passage_cost > 0:
                self.cost = self.cost + passage_cost * (narrow if f == 1 else _pool_any(narrow, f))
        self.cell = view.resolution * f
        # Coarse passage cells (the box cannot turn there): a snapped goal avoids them.
        self.narrow = ((self.code & 4) > 0) if f == 1 else _pool_any((self.code & 4) > 0, f)

    def coarse_of(self, xy):
        rr, cc = self.view.cell_of(xy)
        return (rr - self.r0) // self.f, (cc - self.c0) // self.f

    def coarse_centre(self, i, j):
        res, f = self.view.resolution, self.f
        x = self.view.origin[0] + (self.c0 + (np.asarray(j) + 0.5) * f) * res
        y = self.view.origin[1] + (self.r0 + (np.asarray(i) + 0.5) * f) * res
        return np.stack([x, y], axis=-1)

    def _fine_cells(self, pts):
        """(fine map cells (N, 2) as (col, row), window rows, window cols, inside-the-window mask)."""
        ij = np.floor((pts - self.view.origin) / self.view.resolution).astype(np.int64)
        rr, cc = ij[:, 1] - self.r0, ij[:, 0] - self.c0
        h, w = self.code.shape
        return ij, rr, cc, (rr >= 0) & (rr < h) & (cc >= 0) & (cc < w)

    def _codes(self, rr, cc, ok):
        h, w = self.code.shape
        return np.where(ok, self.code[np.clip(rr, 0, h - 1), np.clip(cc, 0, w - 1)], 1)

    def fine_code(self, pts):
        """Codes of the fine cells under ``pts``; outside the window counts as inflated."""
        _, rr, cc, ok = self._fine_cells(pts)
        if ok.all():
            return self.code[rr, cc]
        return self._codes(rr, cc, ok)


@dataclasses.dataclass
class _Found:
    path: np.ndarray | None  # raw (unshortened) path, or None
    cost: float
    goal_used: np.ndarray | None
    detail: str
    nodes: int = 0


def _search(win: _Window, start: np.ndarray, goal: np.ndarray, cfg: LocalPlannerConfig,
            bound: float, tight: bool = False) -> _Found:
    """Dijkstra from ``start`` over the window's cells inside the ellipse of paths of cost
    <= ``bound`` (foci start and goal; every such path lies inside it). ``tight``: a snapped goal
    is the nearest reached cell, turnable or not (a final approach)."""
    blocked = win.blocked
    Hc, Wc = blocked.shape
    si, sj = win.coarse_of(start)
    if not (0 <= si < Hc and 0 <= sj < Wc):
        return _Found(None, math.inf, None, "start_outside_map")
    detail = ""
    if blocked[si, sj]:
        # Start inside the inflation: use the nearest clear coarse cell within start_snap_radius
        # (start_escape_radius when there is none: the map grew around a robot standing close to
        # an obstacle; the way out is short and the safety filter lets it back out).
        snap = max(cfg.start_snap_radius, cfg.start_escape_radius)
        n = int(math.ceil(snap / win.cell))
        i0, i1, j0, j1 = max(si - n, 0), min(si + n + 1, Hc), max(sj - n, 0), min(sj + n + 1, Wc)
        ii, jj = np.nonzero(~blocked[i0:i1, j0:j1])
        if len(ii) == 0:
            return _Found(None, math.inf, None, "start_blocked")
        d = np.linalg.norm(win.coarse_centre(ii + i0, jj + j0) - start, axis=1)
        k = int(np.argmin(d))
        if d[k] > snap:
            return _Found(None, math.inf, None, "start_blocked")
        si, sj = int(ii[k] + i0), int(jj[k] + j0)
        detail = "start_snapped"
    passable = ~blocked
    if math.isfinite(bound):
        ci = win.coarse_centre(np.arange(Hc), np.zeros(Hc, int))[:, 1]
        cj = win.coarse_centre(np.zeros(Wc, int), np.arange(Wc))[:, 0]
        ell = (np.hypot(cj[None, :] - start[0], ci[:, None] - start[1])
               + np.hypot(cj[None, :] - goal[0], ci[:, None] - goal[1])) <= bound + 2 * win.cell
        passable &= ell
    passable[si, sj] = True
    graph, rr, cc, ids = grid_graph(passable, win.cost, win.cell)
    s = int(ids[si, sj])
    dist, pred = dijkstra(graph, directed=True, indices=s, return_predecessors=True, limit=bound)
    gi, gj = win.coarse_of(goal)
    goal_used = np.asarray(goal, float)
    g = int(ids[gi, gj]) if (0 <= gi < Hc and 0 <= gj < Wc) else -1
    if g >= 0 and not np.isfinite(dist[g]) and math.isfinite(bound):
        return _Found(None, math.inf, None, "goal_beyond_bound", len(rr))  # try a wider bound
    if g < 0 or not np.isfinite(dist[g]):
        # Blocked (or, in the unbounded search, unreachable) goal: the nearest reached cell
        # within goal_snap_radius.
        reached = np.nonzero(np.isfinite(dist))[0]
        d = np.linalg.norm(win.coarse_centre(rr[reached], cc[reached]) - goal_used, axis=1)
        near = d <= cfg.goal_snap_radius
        if not near.any():
            return _Found(None, math.inf, None, "goal_unreachable", len(rr))
        turnable = near & ~win.narrow[rr[reached], cc[reached]]
        if turnable.any() and not tight:
            near = turnable  # a snapped goal where the box can turn, if there is one
        score = np.where(near, d + 1e-3 * dist[reached], np.inf)
        g = int(reached[int(np.argmin(score))])
        goal_used = win.coarse_centre(rr[g], cc[g])
        detail = "goal_snapped"
    nodes = [g]
    while nodes[-1] != s:
        p = int(pred[nodes[-1]])
        if p < 0:
            return _Found(None, math.inf, None, "goal_unreachable", len(rr))
        nodes.append(p)
    nodes = np.array(nodes[::-1])
    pts = win.coarse_centre(rr[nodes], cc[nodes])
    path = np.vstack([start[None], pts, goal_used[None]])
    return _Found(path, float(dist[g]), goal_used, detail, len(rr))


def _shorten(path: np.ndarray, win: _Window) -> np.ndarray:
    """Line-of-sight string pulling on the fine grid: a shortcut may not touch an inflated cell
    (samples every res/8), and may cross unknown cells, or passage cells (too narrow to turn in),
    only where the path it replaces did (no corner of open space is cut at the passage radius)."""
    if len(path) <= 2:
        return path
    d = np.diff(path, axis=0)
    keep = np.ones(len(path), bool)
    cross = d[:-1, 0] * d[1:, 1] - d[:-1, 1] * d[1:, 0]
    keep[1:-1] = (np.abs(cross) > 1e-12) | ((d[:-1] * d[1:]).sum(axis=1) <= 0)
    pts = path[keep]  # corners only
    spacing = win.view.resolution / 8
    vcode = win.fine_code(pts)
    unk_prefix = np.concatenate([[0], np.cumsum((vcode & 2) > 0)])
    nar_prefix = np.concatenate([[0], np.cumsum((vcode & 4) > 0)])

    def visible(i, j):
        code = win.fine_code(segment_samples(pts[i], pts[j], spacing))
        if (code[1:-1] & 1).any():
            return False
        if (code & 4).any() and nar_prefix[j + 1] - nar_prefix[i] == 0:
            return False
        return not (code & 2).any() or unk_prefix[j + 1] - unk_prefix[i] > 0

    out = [pts[0]]
    i, n = 0, len(pts)
    while i < n - 1:
        lo, step = i + 1, 1  # exponential, then binary search for a far visible corner
        while lo + step < n and visible(i, lo + step):
            lo += step
            step *= 2
        hi = min(lo + step, n)
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if visible(i, mid):
                lo = mid
            else:
                hi = mid
        out.append(pts[lo])
        i = lo
    return np.array(out)


def _push_vertices(path: np.ndarray, win: _Window, preferred: float) -> np.ndarray:
    """Moves interior corners of a string-pulled path away from the nearest hazard, up to an
    exact clearance of ``preferred``, while both adjacent segments stay valid (no inflated cell;
    unknown cells only if the segment crossed some before). Taut paths touch the inflation at
    their corners; this leaves room for tracking errors where space allows."""
    if len(path) <= 2:
        return path
    view = win.view
    eps = 0.5 * view.resolution
    spacing = view.resolution / 8
    path = path.copy()
    reach = preferred + eps + view.resolution

    def seg_ok(a, b, allow_unknown):
        code = win.fine_code(segment_samples(a, b, spacing))
        return not (code & 1).any() and (allow_unknown or not (code & 2).any())

    for k in range(1, len(path) - 1):
        v = path[k]
        probe = np.array([v, v + (eps, 0), v - (eps, 0), v + (0, eps), v - (0, eps)])
        d = hazard_distance(view, probe, reach)
        if d[0] >= preferred:
            continue
        g = np.array([d[1] - d[2], d[3] - d[4]])
        if np.hypot(*g) < 1e-6:
            continue
        g /= np.hypot(*g)
        unk = [bool((win.fine_code(segment_samples(a, b, spacing)) & 2).any())
               for a, b in ((path[k - 1], v), (v, path[k + 1]))]
        for frac in (1.0, 0.5, 0.25):
            w = v + g * frac * (preferred - d[0])
            if seg_ok(path[k - 1], w, unk[0]) and seg_ok(w, path[k + 1], unk[1]):
                path[k] = w
                break
    return path


def _ellipse_window(view: MapView, start: np.ndarray, goal: np.ndarray, D: float, L: float,
                    f: int) -> tuple[int, int, int, int]:
    """Fine rows / cols (aligned to f) of the bounding box of the ellipse |p - start| +
    |p - goal| <= L (grown by two coarse cells), clipped to the map."""
    H, W = view.shape
    res = view.resolution
    centre, a = 0.5 * (start + goal), 0.5 * L + 2 * res * f
    b = math.sqrt(max(a * a - 0.25 * D * D, 0.0))
    u = (goal - start) / D if D > 1e-9 else np.array([1.0, 0.0])
    half = np.sqrt((a * u) ** 2 + (b * u[::-1]) ** 2)
    (r0, c0), (r1, c1) = view.cell_of(centre - half), view.cell_of(centre + half)
    r0, c0 = max(int(r0), 0) // f * f, max(int(c0), 0) // f * f
    r1, c1 = -(-min(int(r1) + 1, H) // f) * f, -(-min(int(c1) + 1, W) // f) * f
    return (r0, r1, c0, c1)


class _OutsideWindow(Exception):
    """A line-of-sight test of a ``_SubWindow`` left it: its answer would differ from the
    whole-map window's."""


class _SubWindow(_Window):
    """A window that stands in for the whole-map window (rows [0, Hf) x cols [0, Wf)): its codes
    are the whole-map window's where it has them (the inflation is exact per cell), and a query
    of a cell outside it but inside the whole-map window raises ``_OutsideWindow`` instead of
    answering "inflated"."""

    def __init__(self, view, r0, r1, c0, c1, f, radius, unknown_cost, turn_radius, passage_cost, full_shape):
        super().__init__(view, r0, r1, c0, c1, f, radius, unknown_cost, turn_radius, passage_cost)
        self.full_shape = full_shape

    def fine_code(self, pts):
        ij, rr, cc, ok = self._fine_cells(pts)
        if ok.all():
            return self.code[rr, cc]
        Hf, Wf = self.full_shape
        inside_full = (ij[:, 1] >= 0) & (ij[:, 1] < Hf) & (ij[:, 0] >= 0) & (ij[:, 0] < Wf)
        if (inside_full & ~ok).any():
            raise _OutsideWindow
        return self._codes(rr, cc, ok)


def _whole_map_nodes(view: MapView, f: int, radius: float) -> int:
    """Coarse cells of the whole-map window that are not blocked (its search graph's size)."""
    H, W = view.shape

    def count():
        infl = inflated_mask(view, 0, -(-H // f) * f, 0, -(-W // f) * f, radius)
        blocked = infl if f == 1 else _pool_any(infl, f)
        return int(blocked.size - np.count_nonzero(blocked))

    return view.cached(("whole_map_nodes", f, float(radius)), count)


# Ellipse bounds (factors of the largest finite bound) tried before the whole-map search.
_UNBOUNDED_FACTORS = (1.6, 2.5, 5.0)


def _unbounded_search(view: MapView, start: np.ndarray, goal: np.ndarray, cfg: LocalPlannerConfig,
                      D: float, f: int, radius: float, turn_radius: float, tight: bool,
                      finite_bounds: list, preferred: float):
    """The whole-map try of ``plan_path`` (cost bound inf), answered by the search inside a
    larger ellipse (bound L) when that gives provably the same (found, path); None otherwise
    (the caller then searches the whole map).

    Why it is the same. scipy's Dijkstra (a binary heap of (-distance, node), lazy deletion;
    ``limit`` gates each relaxation by ``next <= limit``; weights > 0) scans the nodes in the
    order (distance, -node index) and a node's predecessor is the first scanned neighbour that
    reaches its final distance; so the distances <= L and predecessors of those nodes are pure
    functions of the graph, the same with any ``limit`` >= L and under any order-preserving
    renumbering of the nodes (the ellipse window numbers its cells row-major like the whole
    map). Every path of real cost C from the start cell s to the goal cell g (cost per metre
    >= 1) keeps |c - start| + |c - goal| <= C + |c_s - start| + |c_g - goal| for its cell
    centres c; so if the goal is reached inside the ellipse at cost d with d + |c_s - start| +
    |c_g - goal| < L + 2 cells (the ellipse test's margin), every optimal path to g, and every
    neighbour that could have been a predecessor on one (it lies on a path of the same cost),
    lies inside the ellipse: same distance, same chain of predecessors. A snapped start also
    needs its whole snap box inside the window; a goal that is not reached (snapping on the
    whole map) is not handled here. The string pulling and corner pushing run on the ellipse
    window's cells (identical to the whole map's) and give up (``_OutsideWindow``) where they
    would look outside it. ``nodes`` is the whole-map graph's size, as the whole-map try reports.
    """
    if not finite_bounds or cfg.unknown_cost < 0 or cfg.passage_cost < 0:
        return None
    H, W = view.shape
    full_shape = (-(-H // f) * f, -(-W // f) * f)
    res, cell = view.resolution, view.resolution * f
    base = max(finite_bounds)
    for factor in _UNBOUNDED_FACTORS:
        L = factor * base
        window = _ellipse_window(view, start, goal, D, L, f)
        if window == (0, full_shape[0], 0, full_shape[1]):
            return None  # the ellipse covers the whole map: nothing to gain
        if window[1] <= window[0] or window[3] <= window[2]:
            return None
        win = _SubWindow(view, *window, f, radius, cfg.unknown_cost, turn_radius, cfg.passage_cost, full_shape)
        Hc, Wc = win.blocked.shape
        si, sj = (int(v) for v in win.coarse_of(start))
        if not (0 <= si < Hc and 0 <= sj < Wc):
            return None
        if win.blocked[si, sj]:
            # The start snap box [si - n, si + n] must be the whole map's: inside the window,
            # or cut where the whole-map window is cut.
            n = int(math.ceil(max(cfg.start_snap_radius, cfg.start_escape_radius) / win.cell))
            if ((si - n < 0 and win.r0 != 0) or (sj - n < 0 and win.c0 != 0)
                    or (si + n + 1 > Hc and win.r1 != full_shape[0])
                    or (sj + n + 1 > Wc and win.c1 != full_shape[1])):
                return None
        found = _search(win, start, goal, cfg, L, tight)
        if found.path is None:
            if found.detail == "goal_beyond_bound":
                continue  # not reached inside this ellipse: a larger one
            return None  # start / goal trouble: the whole map decides
        if found.detail not in ("", "start_snapped"):
            return None
        e_s = float(np.hypot(*(found.path[1] - start)))
        e_g = float(np.hypot(*(found.path[-2] - goal)))
        if not found.cost * (1.0 + 1e-9) + e_s + e_g + 1e-6 < L + 2 * cell:
            continue
        try:
            path = _push_vertices(_shorten(found.path, win), win, preferred)
        except _OutsideWindow:
            return None
        found.nodes = _whole_map_nodes(view, f, radius)
        return found, path
    return None


def _fine_cell_blocked(view: MapView, xy: np.ndarray, radius: float) -> bool:
    """Whether the fine cell of ``xy`` lies in the inflation (or outside the map)."""
    r, c = (int(v) for v in view.cell_of(xy))
    return bool(inflated_mask(view, r, r + 1, c, c + 1, radius)[0, 0])


def plan_path(view: MapView, start_xy, goal_xy, config: LocalPlannerConfig,
              params: Go2Params, tight: bool = False) -> PathPlan:
    """Shortest path from ``start_xy`` to ``goal_xy`` on the inflated grid (see module doc).
    ``tight``: a final-approach goal (``NavigationGoal.tight``): snapped to the nearest reachable
    cell, turnable or not, and retried on the fine grid when the coarse one ends more than
    ``final_goal_tolerance`` short.

    The search first runs inside ellipses of growing cost bound L (factors of the straight
    distance, ``search_detour_factors``); a path found with cost <= L is optimal on the grid
    (every cheaper path lies inside the ellipse). Then the whole map.
    """
    start = np.asarray(start_xy, float).reshape(2)
    goal = np.asarray(goal_xy, float).reshape(2)
    if not (np.all(np.isfinite(start)) and np.all(np.isfinite(goal))):
        return PathPlan(detail="nonfinite_input")
    res = view.resolution
    f = max(int(round(config.planning_resolution / res)), 1)
    m_plan = clearance_margins(res, config)[0]
    radius = passage_radius(config, params) + m_plan
    turn_radius = params.planning_radius + m_plan
    H, W = view.shape
    D = float(np.hypot(*(goal - start)))
    slack = 2.0 * max(config.goal_snap_radius, config.start_snap_radius) + 1.0
    bounds = [k * D + slack for k in config.search_detour_factors] + [math.inf]
    detail, nodes = "goal_unreachable", 0
    tries = [(f, L) for L in bounds]
    if f > 1 and config.fine_fallback:
        tries.append((1, bounds[0]))
        tries += [(1, k * D + slack) for k in config.fine_fallback_detour_factors if k * D + slack > bounds[0]]
    snapped = None  # a coarse path that ends short of the goal (goal snapped)
    preferred = params.planning_radius + config.path_clearance_margin
    for f, L in tries:
        if snapped is not None and f > 1:
            continue  # the coarse grid already answered "not there": only the fine try is left
        full = (0, -(-H // f) * f, 0, -(-W // f) * f)
        window = _ellipse_window(view, start, goal, D, L, f) if math.isfinite(L) else full
        if window[1] <= window[0] or window[3] <= window[2]:
            continue
        fast = None
        if not math.isfinite(L):
            # The whole-map search, answered exactly by a search inside a larger ellipse when
            # that provably gives the same path (``_unbounded_search``); else the whole map.
            fast = _unbounded_search(view, start, goal, config, D, f, radius, turn_radius, tight,
                                     [b for b in bounds if math.isfinite(b)], preferred)
        if fast is not None:
            found, path = fast
        else:
            win = _Window(view, *window, f, radius, config.unknown_cost, turn_radius, config.passage_cost)
            found = _search(win, start, goal, config, L, tight)
            path = None
            if found.path is not None:
                path = _push_vertices(_shorten(found.path, win), win, preferred)
        nodes += found.nodes
        if found.path is not None:
            plan = PathPlan(status="ok", detail=found.detail, path=path,
                            cost=found.cost, goal_xy=found.goal_used, cost_bound=L, nodes=nodes)
            short = float(np.hypot(*(np.asarray(found.goal_used) - goal)))
            tol = config.final_goal_tolerance if tight else config.goal_tolerance
            if (f > 1 and config.fine_fallback and short > tol
                    and not _fine_cell_blocked(view, goal, radius)):
                # The coarse grid (a cell is blocked if any fine cell is) can close a passage the
                # fine grid leaves open: the goal is clear on the fine grid, so try the fine grid
                # before settling for the snapped goal. (A goal inside the fine inflation would be
                # snapped there too: no retry.)
                snapped = (plan, short)
                continue
            if snapped is not None and short >= snapped[1]:
                break  # the fine grid gets no closer
            plan.nodes = nodes
            return plan
        if found.detail != "goal_beyond_bound":
            detail = found.detail
        if detail in ("start_outside_map", "start_blocked"):
            break
    if snapped is not None:
        snapped[0].nodes = nodes
        return snapped[0]
    return PathPlan(status="unreachable", detail=detail, nodes=nodes)
