"""Local planner core: grid shortest path + ruckig tracking + a final safety filter (pure numpy).

One control tick (``local_planner_update``, 20 Hz) goes:

1. **Inputs** are checked: a non-finite pose, velocity or goal, or an empty / malformed map, gives
   an exact zero command and a counted fault (``PlannerStatus.faults``).
2. **Planning** (only when the goal or the map changes, or every ``replan_period``): 8-connected
   Dijkstra (``scipy.sparse.csgraph``, C speed; no corner cutting) on the occupancy grid with
   OCCUPIED and NEGATIVE cells (and the outside of the map) inflated by ``planning_radius`` plus
   a discretisation margin (exact disk kernel, ``cv2.dilate``), downsampled to
   ``planning_resolution`` (a coarse cell is blocked if any of its fine cells is). UNKNOWN cells
   are allowed at ``1 + unknown_cost`` per metre. The search is restricted to the ellipse of
   paths of cost <= L (foci start and goal) for growing L, so a path found is optimal on the grid
   while a short route searches a small graph; then the whole map. A blocked goal is snapped to
   the nearest reachable cell within ``goal_snap_radius``. The path is shortened by line-of-sight
   string pulling on the fine grid and its corners are pushed away from hazards where there is
   room (``path_clearance_margin``).
3. **Look-ahead**: the point ``lookahead_distance`` ahead of the robot's projection on the path,
   cut back before the first sample that is not known FREE or too close to a hazard (the executed
   part of a path never enters unknown space: the robot stops ``boundary_stop_margin`` before the
   boundary and waits for the map to grow), and cut back further until the straight segment
   robot -> point is known free and clear (and does not cut a corner closer to a hazard than the
   path itself goes).
4. **Tracking**: ruckig (jerk-limited, time-optimal) from the last commanded body velocity and
   acceleration to the look-ahead point, planned in the body frame frozen at this tick
   (DOFs x_B, y_B, yaw; x/y time-synchronised, yaw independent). The target heading faces the
   look-ahead point; translation shrinks while the heading error is large (turn first, then walk
   forward). The command is the planned velocity ``control_period`` ahead. Re-planned every tick
   from the measured pose, so commands are continuous with bounded acceleration and jerk (the
   ruckig state is the previous reference; it is re-synchronised to the measured velocity only
   if they diverge). A speed governor lowers the speed limit so that the safety horizon ahead
   (straight line to the target, arc of the current twist) stays free.
5. **Safety filter** (always last): clamp to the Go2 limits and ``navigation_speed``; then
   forward-simulate the command for ``safety_horizon`` (0.5 s) as a constant body twist (exact
   arcs) and command zero if the 0.35 m footprint disk would enter an OCCUPIED or NEGATIVE cell
   (or a cell outside the map). UNKNOWN cells are *not* hazards here (the robot's surroundings,
   including the ground under it, are often unseen; the look-ahead rule keeps the executed path
   in known free space instead). A footprint that already overlaps a hazard cell may back out
   but never push deeper into it, nor touch another one.

Everything the LeafSystem (``systems.control.local_planner_system``) keeps between ticks is one immutable
``PlannerMemory`` value.
"""


import dataclasses
import math
import time

import cv2
import numpy as np
import ruckig
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from models.go2.params import Go2Params, load_go2_params
from systems.nputil import column_max, column_min
from systems.types import FREE, NEGATIVE, OCCUPIED, UNKNOWN, OccupancyMap

STATUSES = ("tracking", "reached", "unreachable", "blocked", "fault", "idle")
_SQRT2 = math.sqrt(2.0)


# ----------------------------------------------------------------------------------------------
# Port / config dataclasses
# ----------------------------------------------------------------------------------------------


@dataclasses.dataclass(kw_only=True)
class NavigationGoal:
    """The waypoint selector's decision, carried on the planner's ``goal`` port."""

    # World xy (m) of the goal waypoint p*; None means "no goal" (decelerate to zero, idle).
    xy: np.ndarray | None = None
    # True when the navigator issued STOP: decelerate to zero and hold (xy is ignored).
    stop: bool = False
    # Time (s) the goal was issued; a new timestamp or xy triggers an immediate re-plan.
    timestamp: float = -1.0


@dataclasses.dataclass(kw_only=True)
class LocalPlannerConfig:
    """Local planner parameters (Go2 kinematic limits come from go2.yaml, not from here)."""

    # s, period of the command update (20 Hz) and of the planner's tick.
    control_period: float = 0.05
    # s, periodic re-plan of the path with an unchanged goal and map.
    replan_period: float = 0.5
    # s, minimum time between re-plans triggered by a map change or an invalidated path
    # (a goal change re-plans at once).
    min_replan_interval: float = 0.2
    # s, while the goal is unreachable, re-plans (periodic or on a map change) wait this long:
    # a failed search explores the whole map.
    unreachable_replan_period: float = 2.0
    # m, resolution of the search grid (fine cells are grouped; <= map resolution means no
    # downsampling). A coarse cell is blocked if any of its fine cells is, so passages narrower
    # than about 2 * (radius + margin) + 1.5 fine cells can be missed at 0.1 m.
    planning_resolution: float = 0.1
    # If the downsampled search finds no path, search again at the map resolution (inside the
    # first, smallest ellipse only).
    fine_fallback: bool = True
    # m, added to Go2Params.planning_radius for the planner's inflation; it covers the grid
    # discretisation so that the look-ahead test and the hard safety filter (exact 0.35 m disk)
    # accept every planned path (raised to 0.83 * resolution + 5 mm if smaller; see
    # clearance_margins).
    inflation_margin: float = 0.05
    # m, clearance beyond planning_radius that the path's corners and the look-ahead chord keep
    # where space allows (room for tracking errors before the safety filter would fire).
    path_clearance_margin: float = 0.15
    # Extra cost per metre through UNKNOWN cells (a FREE metre costs 1).
    unknown_cost: float = 2.0
    # Cost bounds L = factor * straight distance + slack of the successive ellipse-bounded
    # searches before the whole map is searched (a path found within its bound is optimal).
    search_detour_factors: list[float] = dataclasses.field(default_factory=lambda: [1.25, 2.0])
    # m, a blocked or unreachable goal is moved to the nearest reachable cell within this radius.
    goal_snap_radius: float = 1.0
    # m, a start inside the inflation is connected to the nearest clear cell within this radius.
    start_snap_radius: float = 0.6
    # m, distance along the path of the look-ahead point handed to the tracker.
    lookahead_distance: float = 1.0
    # m, the goal counts as reached within this distance of the base centre.
    goal_tolerance: float = 0.2
    # m, UNKNOWN cells this close to the base centre count as free for the look-ahead test: the
    # robot's body stands there. OCCUPIED/NEGATIVE cells are never exempt.
    footprint_free_radius: float = 0.35
    # m, a look-ahead cut short by unknown space stops this far (along the path) before it.
    boundary_stop_margin: float = 0.05
    # m, below this distance to the look-ahead point the heading target is not re-aimed.
    heading_min_distance: float = 0.3
    # deg, heading error beyond which the robot turns in place before translating.
    turn_in_place_angle_deg: float = 60.0
    # m/s, largest backwards speed the tracker may use (overshoot corrections only).
    max_reverse_speed: float = 0.2
    # m/s, smallest per-axis velocity limit handed to ruckig (keeps every target reachable).
    velocity_limit_floor: float = 0.03
    # s, look-ahead of the safety filter and of the speed governor.
    safety_horizon: float = 0.5
    # Speed governor: translational speed <= gain * (free distance ahead) / safety_horizon.
    speed_governor_gain: float = 0.8
    # m/s, |measured - reference| translational velocity that re-synchronises the tracker.
    resync_velocity_threshold: float = 0.3
    # rad/s, |measured - reference| yaw rate that re-synchronises the tracker.
    resync_yaw_rate_threshold: float = 0.6
    # m, a robot farther than this from its path triggers a re-plan.
    max_path_deviation: float = 0.75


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

    __slots__ = ("key", "origin", "resolution", "shape", "hazard", "free", "unknown")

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


def _hazard_squares(view: MapView, points: np.ndarray,
                    reach: float) -> tuple[np.ndarray, np.ndarray]:
    """Lower-left corners (x0, y0) of the hazard cells (OCCUPIED, NEGATIVE, outside the map) in
    the points' bounding box grown by ``reach``."""
    res = view.resolution
    H, W = view.shape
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


def hazard_distance(view: MapView, points: np.ndarray, reach: float,
                    squares: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """Exact distance (m) from each point to the nearest hazard cell square, capped at ``reach``.

    Hazards are OCCUPIED and NEGATIVE cells and every cell outside the map. ``squares`` may
    pass ``_hazard_squares`` of a region covering the points grown by ``reach``.
    """
    pts = np.asarray(points, float).reshape(-1, 2)
    if len(pts) == 0:
        return np.zeros(0)
    x0, y0 = _hazard_squares(view, pts, reach) if squares is None else squares
    best = np.full(len(pts), float(reach))
    if len(x0) == 0:
        return best
    step = max(1, 200_000 // len(x0))
    for k in range(0, len(pts), step):
        d = _square_distances(pts[k:k + step], x0, y0, view.resolution).min(axis=1)
        best[k:k + step] = np.minimum(best[k:k + step], d)
    return best


def footprint_ok(view: MapView, pts: np.ndarray, radius: float, margin: float) -> np.ndarray:
    """Per sample of a motion starting at ``pts[0]``: True while the footprint disk of ``radius``
    enters no hazard cell. A cell counts as entered when the disk grown by ``margin`` (the
    clearance dip possible between samples) overlaps it; a cell the start already overlaps may
    stay overlapped but not deeper (the robot may back out, never push in)."""
    pts = np.asarray(pts, float).reshape(-1, 2)
    x0, y0 = _hazard_squares(view, pts, radius + margin)
    ok = np.ones(len(pts), bool)
    if len(x0) == 0:
        return ok
    d = _square_distances(pts, x0, y0, view.resolution)
    near = d < radius + margin
    touched = near[0]
    bad = near & ~(touched & (d >= d[0] - 1e-9))
    ok[1:] = ~bad[1:].any(axis=1)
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


def _segment_samples(a: np.ndarray, b: np.ndarray, spacing: float) -> np.ndarray:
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

    def __init__(self, view: MapView, r0, r1, c0, c1, f, radius, unknown_cost):
        self.view, self.r0, self.r1, self.c0, self.c1, self.f = view, r0, r1, c0, c1, f
        infl = inflated_mask(view, r0, r1, c0, c1, radius)
        H, W = view.shape
        unk = np.zeros((r1 - r0, c1 - c0), bool)
        a0, a1, b0, b1 = max(r0, 0), min(r1, H), max(c0, 0), min(c1, W)
        unk[a0 - r0:a1 - r0, b0 - c0:b1 - c0] = view.unknown[a0:a1, b0:b1]
        # Fine codes for line-of-sight tests: bit 0 = inflated, bit 1 = unknown.
        self.code = infl.astype(np.uint8) | (unk.astype(np.uint8) << 1)
        self.blocked = infl if f == 1 else _pool_any(infl, f)
        self.cost = np.where(unk if f == 1 else _pool_any(unk, f), 1.0 + unknown_cost, 1.0)
        self.cell = view.resolution * f

    def coarse_of(self, xy):
        rr, cc = self.view.cell_of(xy)
        return (rr - self.r0) // self.f, (cc - self.c0) // self.f

    def coarse_centre(self, i, j):
        res, f = self.view.resolution, self.f
        x = self.view.origin[0] + (self.c0 + (np.asarray(j) + 0.5) * f) * res
        y = self.view.origin[1] + (self.r0 + (np.asarray(i) + 0.5) * f) * res
        return np.stack([x, y], axis=-1)

    def fine_code(self, pts):
        """Codes of the fine cells under ``pts``; outside the window counts as inflated."""
        ij = np.floor((pts - self.view.origin) / self.view.resolution).astype(np.int64)
        rr, cc = ij[:, 1] - self.r0, ij[:, 0] - self.c0
        h, w = self.code.shape
        ok = (rr >= 0) & (rr < h) & (cc >= 0) & (cc < w)
        if ok.all():
            return self.code[rr, cc]
        return np.where(ok, self.code[np.clip(rr, 0, h - 1), np.clip(cc, 0, w - 1)], 1)


@dataclasses.dataclass
class _Found:
    path: np.ndarray | None  # raw (unshortened) path, or None
    cost: float
    goal_used: np.ndarray | None
    detail: str
    nodes: int = 0


def _search(win: _Window, start: np.ndarray, goal: np.ndarray, cfg: LocalPlannerConfig,
            bound: float) -> _Found:
    """Dijkstra from ``start`` over the window's cells inside the ellipse of paths of cost
    <= ``bound`` (foci start and goal; every such path lies inside it)."""
    blocked = win.blocked
    Hc, Wc = blocked.shape
    si, sj = win.coarse_of(start)
    if not (0 <= si < Hc and 0 <= sj < Wc):
        return _Found(None, math.inf, None, "start_outside_map")
    detail = ""
    if blocked[si, sj]:
        # Start inside the inflation: use the nearest clear coarse cell within start_snap_radius.
        n = int(math.ceil(cfg.start_snap_radius / win.cell))
        i0, i1, j0, j1 = max(si - n, 0), min(si + n + 1, Hc), max(sj - n, 0), min(sj + n + 1, Wc)
        ii, jj = np.nonzero(~blocked[i0:i1, j0:j1])
        if len(ii) == 0:
            return _Found(None, math.inf, None, "start_blocked")
        d = np.linalg.norm(win.coarse_centre(ii + i0, jj + j0) - start, axis=1)
        k = int(np.argmin(d))
        if d[k] > cfg.start_snap_radius:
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
    (samples every res/8), and may cross unknown cells only where the path it replaces did."""
    if len(path) <= 2:
        return path
    d = np.diff(path, axis=0)
    keep = np.ones(len(path), bool)
    cross = d[:-1, 0] * d[1:, 1] - d[:-1, 1] * d[1:, 0]
    keep[1:-1] = (np.abs(cross) > 1e-12) | ((d[:-1] * d[1:]).sum(axis=1) <= 0)
    pts = path[keep]  # corners only
    spacing = win.view.resolution / 8
    unk_v = (win.fine_code(pts) & 2) > 0
    unk_prefix = np.concatenate([[0], np.cumsum(unk_v)])

    def visible(i, j):
        code = win.fine_code(_segment_samples(pts[i], pts[j], spacing))
        if (code[1:-1] & 1).any():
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
        code = win.fine_code(_segment_samples(a, b, spacing))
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
        unk = [bool((win.fine_code(_segment_samples(a, b, spacing)) & 2).any())
               for a, b in ((path[k - 1], v), (v, path[k + 1]))]
        for frac in (1.0, 0.5, 0.25):
            w = v + g * frac * (preferred - d[0])
            if seg_ok(path[k - 1], w, unk[0]) and seg_ok(w, path[k + 1], unk[1]):
                path[k] = w
                break
    return path


def _fine_cell_blocked(view: MapView, xy: np.ndarray, radius: float) -> bool:
    """Whether the fine cell of ``xy`` lies in the inflation (or outside the map)."""
    r, c = (int(v) for v in view.cell_of(xy))
    return bool(inflated_mask(view, r, r + 1, c, c + 1, radius)[0, 0])


def plan_path(view: MapView, start_xy, goal_xy, config: LocalPlannerConfig,
              params: Go2Params) -> PathPlan:
    """Shortest path from ``start_xy`` to ``goal_xy`` on the inflated grid (see module doc).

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
    radius = params.planning_radius + clearance_margins(res, config)[0]
    H, W = view.shape
    D = float(np.hypot(*(goal - start)))
    slack = 2.0 * max(config.goal_snap_radius, config.start_snap_radius) + 1.0
    bounds = [k * D + slack for k in config.search_detour_factors] + [math.inf]
    detail, nodes = "goal_unreachable", 0
    tries = [(f, L) for L in bounds]
    if f > 1 and config.fine_fallback:
        tries.append((1, bounds[0]))
    snapped = None  # a coarse path that ends short of the goal (goal snapped)
    for f, L in tries:
        if snapped is not None and f > 1:
            continue  # the coarse grid already answered "not there": only the fine try is left
        full = (0, -(-H // f) * f, 0, -(-W // f) * f)
        if math.isfinite(L):
            # Bounding box of the ellipse |p - start| + |p - goal| <= L, on the coarse grid.
            centre, a = 0.5 * (start + goal), 0.5 * L + 2 * res * f
            b = math.sqrt(max(a * a - 0.25 * D * D, 0.0))
            u = (goal - start) / D if D > 1e-9 else np.array([1.0, 0.0])
            half = np.sqrt((a * u) ** 2 + (b * u[::-1]) ** 2)
            (r0, c0), (r1, c1) = view.cell_of(centre - half), view.cell_of(centre + half)
            r0, c0 = max(int(r0), 0) // f * f, max(int(c0), 0) // f * f
            r1, c1 = -(-min(int(r1) + 1, H) // f) * f, -(-min(int(c1) + 1, W) // f) * f
            window = (r0, r1, c0, c1)
        else:
            window = full
        if window[1] <= window[0] or window[3] <= window[2]:
            continue
        win = _Window(view, *window, f, radius, config.unknown_cost)
        found = _search(win, start, goal, config, L)
        nodes += found.nodes
        if found.path is not None:
            path = _shorten(found.path, win)
            path = _push_vertices(path, win, params.planning_radius + config.path_clearance_margin)
            plan = PathPlan(status="ok", detail=found.detail, path=path,
                            cost=found.cost, goal_xy=found.goal_used, cost_bound=L, nodes=nodes)
            short = float(np.hypot(*(np.asarray(found.goal_used) - goal)))
            if (f > 1 and config.fine_fallback and short > config.goal_tolerance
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


# ----------------------------------------------------------------------------------------------
# Look-ahead selection
# ----------------------------------------------------------------------------------------------


@dataclasses.dataclass(kw_only=True)
class LookAhead:
    """Result of ``select_lookahead``."""

    point: np.ndarray | None = None  # world xy handed to the tracker; None: no admissible point
    final: bool = False  # the point is the end of the path (the planned goal)
    truncated: str = ""  # "" | "unknown" | "obstacle": why the point stops short
    heading: float | None = None  # desired world yaw; None: hold the current heading
    deviation: float = 0.0  # m, distance from the robot to the path


def _known(view: MapView, pts: np.ndarray, robot_xy: np.ndarray, free_radius: float) -> np.ndarray:
    """Known-free samples: a FREE cell, or within ``free_radius`` of the robot (the body stands
    there; OCCUPIED/NEGATIVE cells are excluded by the clearance test anyway)."""
    return _free(view, pts) | (np.linalg.norm(pts - robot_xy, axis=1) <= free_radius)


def _free(view: MapView, pts: np.ndarray) -> np.ndarray:
    rr, cc = view.cell_of(pts)
    inb = view.in_bounds(rr, cc)
    return view.free[np.clip(rr, 0, view.shape[0] - 1), np.clip(cc, 0, view.shape[1] - 1)] & inb


def _path_arclength(path: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])


def _point_at(path: np.ndarray, s_cum: np.ndarray, s: np.ndarray) -> np.ndarray:
    s = np.clip(s, 0.0, s_cum[-1])
    k = np.clip(np.searchsorted(s_cum, s, side="right") - 1, 0, len(path) - 2)
    seg = np.maximum(s_cum[k + 1] - s_cum[k], 1e-12)
    t = ((s - s_cum[k]) / seg)[:, None]
    return path[k] + t * (path[k + 1] - path[k])


def _tangent_at(path: np.ndarray, s_cum: np.ndarray, s: float) -> float | None:
    k = int(np.clip(np.searchsorted(s_cum, s, side="right") - 1, 0, len(path) - 2))
    for kk in list(range(k, len(path) - 1)) + list(range(k - 1, -1, -1)):
        d = path[kk + 1] - path[kk]
        if np.hypot(*d) > 1e-9:
            return math.atan2(d[1], d[0])
    return None


def select_lookahead(view: MapView, path: np.ndarray, robot_xy, config: LocalPlannerConfig,
                     params: Go2Params) -> LookAhead:
    """Look-ahead point on ``path`` reachable by a known-free, inflation-clear straight segment.

    Path samples from the robot's projection on: each must be known free (cells within
    ``footprint_free_radius`` of the robot count as free; the point itself must be FREE) and
    have exact clearance >= r + m_look (or, for a robot already closer than that, no less than
    the robot's own clearance); the first failing sample ends the candidates. The chord
    robot -> candidate must pass the same test and, beyond that, keep at least
    min(r + path_clearance_margin, the path's own clearance up to the candidate, the robot's
    clearance) - 1 cm: it may cut a corner only where the path is roomy. The farthest such
    candidate wins.
    """
    p = np.asarray(robot_xy, float).reshape(2)
    path = np.asarray(path, float).reshape(-1, 2)
    if len(path) == 0:
        return LookAhead()
    if len(path) == 1:
        path = np.vstack([path, path])
    clear_min = params.planning_radius + clearance_margins(view.resolution, config)[1]
    preferred = max(params.planning_radius + config.path_clearance_margin, clear_min)
    spacing = view.resolution / 2  # path samples (the planner guarantees the path in between)
    chord_spacing = view.resolution / 8  # see clearance_margins
    a, b = path[:-1], path[1:]
    ab = b - a
    L2 = np.maximum((ab ** 2).sum(axis=1), 1e-18)
    t = np.clip(((p - a) * ab).sum(axis=1) / L2, 0.0, 1.0)
    q = a + t[:, None] * ab
    dq = np.linalg.norm(q - p, axis=1)
    k = int(np.argmin(dq))
    s_cum = _path_arclength(path)
    s0 = s_cum[k] + t[k] * math.sqrt(L2[k])
    total = s_cum[-1]
    s_end = min(s0 + config.lookahead_distance, total)
    n = max(int(math.ceil((s_end - s0) / spacing)), 1)
    s_samples = np.linspace(s0, s_end, n + 1)
    samples = _point_at(path, s_cum, s_samples)
    squares = _hazard_squares(view, np.vstack([samples, p]), preferred)  # covers the chords too
    clear0 = float(hazard_distance(view, p[None], preferred, squares)[0])
    floor = min(clear_min, clear0) - 1e-9  # hard floor (not deeper than now inside the inflation)
    fr = config.footprint_free_radius
    d_path = hazard_distance(view, samples, preferred, squares)
    clear = d_path >= floor
    ok = clear & _known(view, samples, p, fr)
    truncated = ""
    n_ok = len(ok) if ok.all() else int(np.argmin(ok))
    if n_ok < len(ok):
        truncated = "obstacle" if not clear[n_ok] else "unknown"
    # The point itself must lie in a FREE cell (the footprint exemption only covers the way
    # there), short of where the path leaves known free space, so the robot never creeps out.
    strict = _free(view, samples)
    last = n_ok
    leaving = np.nonzero(~strict & (np.cumsum(strict) > 0))[0]  # free -> not free along the path
    if len(leaving) and leaving[0] <= n_ok:
        last = int(np.searchsorted(s_samples, s_samples[leaving[0]] - config.boundary_stop_margin))
        truncated = truncated or "unknown"
    out = LookAhead(final=not truncated and s_end >= total - 1e-9, truncated=truncated,
                    deviation=float(dq[k]))
    heading_far = _tangent_at(path, s_cum, s_end)
    need = np.minimum(np.minimum.accumulate(d_path), min(preferred, clear0)) - 0.01
    need = np.maximum(need, floor)
    free_pt = np.nonzero(strict[:last])[0]
    step = max(1, len(free_pt) // 8)
    cand = list(free_pt[::-1][::step])
    if cand and cand[-1] != free_pt[0]:
        cand.append(free_pt[0])
    for i in cand:
        seg = _segment_samples(p, samples[i], chord_spacing)
        if ((hazard_distance(view, seg, preferred, squares)[1:] >= need[i]).all()
                and _known(view, seg, p, fr).all()):
            out.point = samples[i].copy()
            out.final = out.final and i == len(ok) - 1
            break
    if out.point is None:
        out.final = False
        out.heading = heading_far
        return out
    d = out.point - p
    if math.hypot(*d) > config.heading_min_distance:
        out.heading = math.atan2(d[1], d[0])
    elif not out.final:
        out.heading = heading_far
    return out


# ----------------------------------------------------------------------------------------------
# Tracking (ruckig) and the safety filter
# ----------------------------------------------------------------------------------------------


def wrap_angle(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _ruckig_sample(inp: ruckig.InputParameter, dt: float) -> tuple[np.ndarray, np.ndarray] | None:
    otg = ruckig.Ruckig(3)
    traj = ruckig.Trajectory(3)
    try:
        result = otg.calculate(inp, traj)
    except (RuntimeError, ruckig.RuckigError):  # invalid input or no solution
        return None
    if result not in (ruckig.Result.Working, ruckig.Result.Finished):
        return None
    _, vel, acc = traj.at_time(dt)[:3]
    vel, acc = np.array(vel, float), np.array(acc, float)
    if not (np.all(np.isfinite(vel)) and np.all(np.isfinite(acc))):
        return None
    return vel, acc


def _set_limits(inp, params: Go2Params, vmax, vmin):
    lim = params.limits
    inp.max_velocity = list(vmax)
    inp.min_velocity = list(vmin)
    inp.max_acceleration = [lim.ax_max, lim.ay_max, lim.alpha_max]
    inp.max_jerk = [lim.jerk_max] * 3


def _clip_acc(a: np.ndarray, params: Go2Params) -> np.ndarray:
    lim = params.limits
    amax = np.array([lim.ax_max, lim.ay_max, lim.alpha_max])
    return np.clip(np.where(np.isfinite(a), a, 0.0), -amax, amax)


def brake_command(ref_v: np.ndarray, ref_a: np.ndarray, config: LocalPlannerConfig,
                  params: Go2Params) -> tuple[np.ndarray, np.ndarray]:
    """Jerk-limited deceleration to zero body velocity: (velocity, acceleration) one tick ahead."""
    lim = params.limits
    inp = ruckig.InputParameter(3)
    inp.control_interface = ruckig.ControlInterface.Velocity
    inp.current_position = [0.0, 0.0, 0.0]
    inp.current_velocity = list(ref_v)
    inp.current_acceleration = list(_clip_acc(ref_a, params))
    inp.target_velocity = [0.0, 0.0, 0.0]
    inp.target_acceleration = [0.0, 0.0, 0.0]
    _set_limits(inp, params, [lim.vx_max, lim.vy_max, lim.wz_max],
                [lim.vx_min, -lim.vy_max, -lim.wz_max])
    out = _ruckig_sample(inp, config.control_period)
    if out is None:
        return np.zeros(3), np.zeros(3)
    v, a = out
    if np.abs(v).max() < 1e-6:
        v, a = np.zeros(3), np.zeros(3)
    return v, a


def track_command(target_B: np.ndarray, yaw_error: float, speed_cap: float, ref_v: np.ndarray,
                  ref_a: np.ndarray, config: LocalPlannerConfig,
                  params: Go2Params) -> tuple[np.ndarray, np.ndarray] | None:
    """One ruckig step towards a point in the body frame frozen at this tick.

    DOFs (x_B, y_B, yaw) start at 0 with the reference velocity/acceleration; targets are
    ``target_B`` (shrunk while the heading error is large) and ``yaw_error``, at rest. x and y are
    time-synchronised (straight line from rest), yaw is independent. Per-axis velocity limits
    split ``min(navigation_speed, speed_cap)`` along the target direction so that the planar
    speed stays within it. Returns (velocity, acceleration) one control period ahead, or None.
    """
    lim = params.limits
    e_max = math.radians(config.turn_in_place_angle_deg)
    c = (math.cos(yaw_error) - math.cos(e_max)) / (1.0 - math.cos(e_max))
    shrink = float(np.clip(c, 0.0, 1.0))
    target = np.asarray(target_B, float) * shrink
    dist = float(np.hypot(*target))
    u = target / dist if dist > 1e-9 else np.array([1.0, 0.0])
    floor = config.velocity_limit_floor
    v = max(min(params.navigation_speed, lim.vx_max, speed_cap), 0.0)
    vy_lim = float(np.clip(v * abs(u[1]), floor, lim.vy_max))
    # While a larger current |vy| brakes down to vy_lim, vx leaves room for it under the cap.
    vy_room = max(vy_lim, min(abs(float(ref_v[1])), lim.vy_max))
    vx_lim = math.sqrt(max(v * v - vy_room * vy_room, floor * floor))
    vx_back = max(min(config.max_reverse_speed, -lim.vx_min), floor)
    inp = ruckig.InputParameter(3)
    inp.current_position = [0.0, 0.0, 0.0]
    inp.current_velocity = list(ref_v)
    inp.current_acceleration = list(_clip_acc(ref_a, params))
    inp.target_position = [float(target[0]), float(target[1]), float(yaw_error)]
    inp.target_velocity = [0.0, 0.0, 0.0]
    inp.target_acceleration = [0.0, 0.0, 0.0]
    _set_limits(inp, params, [vx_lim, vy_lim, lim.wz_max], [-vx_back, -vy_lim, -lim.wz_max])
    inp.per_dof_synchronization = [ruckig.Synchronization.Time, ruckig.Synchronization.Time,
                                   ruckig.Synchronization.No]
    return _ruckig_sample(inp, config.control_period)


def rollout_body_twist(pose_xy_yaw, twist: np.ndarray, times: np.ndarray) -> np.ndarray:
    """World xy of the base after holding the body twist (vx, vy, wz) for each time (exact arcs)."""
    x, y, yaw = (float(v) for v in pose_xy_yaw)
    vx, vy, wz = (float(v) for v in twist)
    t = np.asarray(times, float)
    if abs(wz) < 1e-9:
        S, C = np.cos(yaw) * t, np.sin(yaw) * t
    else:
        S = (np.sin(yaw + wz * t) - math.sin(yaw)) / wz  # integral of cos(yaw + wz s)
        C = -(np.cos(yaw + wz * t) - math.cos(yaw)) / wz  # integral of sin(yaw + wz s)
    return np.stack([x + vx * S - vy * C, y + vx * C + vy * S], axis=-1)


def clamp_command(v: np.ndarray, params: Go2Params) -> np.ndarray:
    """Go2 limits, the navigation speed cap (|v_xy| and vx) and finite entries."""
    v = params.limits.clamp(np.asarray(v, float))
    cap = params.navigation_speed
    v[0] = min(v[0], cap)
    speed = math.hypot(v[0], v[1])
    if speed > cap:
        v[:2] *= cap / speed
    return v


def motion_is_safe(view: MapView, pose_xy_yaw, twist: np.ndarray, horizon: float,
                   radius: float) -> bool:
    """True unless holding ``twist`` for ``horizon`` s makes the footprint disk of ``radius``
    enter a hazard cell (OCCUPIED, NEGATIVE, outside the map), see ``footprint_ok``. The motion
    is integrated exactly (arcs) and sampled every resolution / 4 of arc length."""
    twist = np.asarray(twist, float)
    dist = math.hypot(twist[0], twist[1]) * horizon
    if dist < 1e-9:
        return True  # rotating in place: a disk footprint sweeps nothing new
    n = min(max(int(math.ceil(dist / (0.25 * view.resolution))), 2), 400)
    pts = rollout_body_twist(pose_xy_yaw, twist, np.linspace(0.0, horizon, n + 1))
    return bool(footprint_ok(view, pts, radius, 0.5 * dist / n).all())


def free_arc_length(view: MapView, pose_xy_yaw, twist: np.ndarray, max_len: float,
                    radius: float) -> float:
    """Arc length the footprint can travel along the curve of a constant body ``twist`` before
    ``motion_is_safe``'s rule (radius ``radius``) fails; ``max_len`` if it never does."""
    twist = np.asarray(twist, float)
    speed = math.hypot(twist[0], twist[1])
    if speed < 1e-9 or max_len <= 0:
        return max_len
    spacing = 0.5 * view.resolution
    n = max(int(math.ceil(max_len / spacing)), 1)
    s = np.linspace(0.0, max_len, n + 1)
    ok = footprint_ok(view, rollout_body_twist(pose_xy_yaw, twist / speed, s), radius,
                      0.5 * max_len / n)
    if ok.all():
        return max_len
    return float(max(s[int(np.argmin(ok))] - spacing, 0.0))


# ----------------------------------------------------------------------------------------------
# Status, memory and the tick
# ----------------------------------------------------------------------------------------------


def _frozen(a: np.ndarray | None) -> np.ndarray | None:
    if a is None:
        return None
    a = np.array(a, float)
    a.flags.writeable = False
    return a


@dataclasses.dataclass(kw_only=True)
class PlannerStatus:
    """What the planner did on its latest tick (the ``planner_status`` port)."""

    # "tracking" | "reached" | "unreachable" | "blocked" | "fault" | "idle" (see STATUSES).
    status: str = "idle"
    # Why: e.g. "unknown_ahead", "obstacle_ahead", "safety_stop", "goal_snapped",
    # "goal_unreachable", "start_blocked", or the fault kind ("nonfinite_pose", ...).
    detail: str = ""
    # (K, 2) current path in W (starts at the robot's position at planning time; empty if none).
    path: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 2)))
    # (2,) look-ahead point in W handed to the tracker, or None.
    lookahead: np.ndarray | None = None
    # (2,) goal the path leads to (the requested one, or snapped into free space), or None.
    goal_xy: np.ndarray | None = None
    # m, base centre to goal_xy (nan without a goal).
    distance_to_goal: float = math.nan
    # (3,) body-frame command (vx, vy, wz) issued on this tick.
    command: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))
    # Fault counts by kind (one count per tick with that fault): nonfinite_pose,
    # nonfinite_velocity, nonfinite_goal, bad_goal, empty_map, bad_map, missing_input,
    # ruckig_error, planner_exception.
    faults: dict = dataclasses.field(default_factory=dict)
    # Ticks on which the safety filter replaced the command by zero.
    safety_stops: int = 0
    # Ticks on which the tracker was re-synchronised to the measured velocity.
    resyncs: int = 0
    # Number of path searches so far.
    replans: int = 0
    # s, time of the latest path search (-1 before the first).
    last_replan_time: float = -1.0
    # s, time of this tick.
    time: float = -1.0


@dataclasses.dataclass(kw_only=True, frozen=True)
class PlannerMemory:
    """Everything the planner keeps between ticks (the LeafSystem's abstract state).

    Immutable value: every tick builds a new one, so copies (Context clones, the Simulator's
    scratch state) may share it and ``deepcopy`` returns it as is.
    """

    view: MapView | None = None  # the map's layers (rebuilt when map_key changes)
    goal_key: tuple | None = None  # (timestamp, x, y) of the goal the plan is for
    plan: PathPlan | None = None  # latest search result for goal_key
    plan_time: float = -math.inf  # s, time of that search
    replan_requested: bool = False  # the path was found invalid on the latest tick
    ref_velocity: np.ndarray = dataclasses.field(default_factory=lambda: _frozen(np.zeros(3)))
    ref_acceleration: np.ndarray = dataclasses.field(default_factory=lambda: _frozen(np.zeros(3)))
    status: PlannerStatus = dataclasses.field(default_factory=PlannerStatus)

    def __deepcopy__(self, memo):
        return self

    @property
    def command(self) -> np.ndarray:
        return self.status.command


def _pose_ok(pose) -> bool:
    p = np.asarray(pose, float)
    return p.shape == (3,) and bool(np.all(np.isfinite(p)))


def local_planner_update(memory: PlannerMemory, *, occupancy: OccupancyMap | None, pose,
                         base_velocity, goal: NavigationGoal | None, time: float,
                         config: LocalPlannerConfig, params: Go2Params,
                         missing_input: str = "") -> PlannerMemory:
    """One control tick. ``pose`` = (x, y, yaw) of B in W; ``base_velocity`` = measured body
    (vx, vy, wz) or None (then the previous command stands in for it)."""
    st = memory.status
    faults = dict(st.faults)
    safety_stops, resyncs, replans = st.safety_stops, st.resyncs, st.replans
    plan, plan_time, goal_key = memory.plan, memory.plan_time, memory.goal_key
    last_replan = st.last_replan_time

    def done(view, command, ref_a, status, detail, *, lookahead=None, replan_requested=False,
             fault=""):
        if fault:
            faults[fault] = faults.get(fault, 0) + 1
        cmd = _frozen(command)
        has_plan = plan is not None and plan.status == "ok"
        goal_xy = plan.goal_xy if plan is not None and plan.goal_xy is not None else None
        dist = math.nan
        if goal_xy is not None and _pose_ok(pose):
            dist = float(np.hypot(*(np.asarray(pose, float)[:2] - goal_xy)))
        status_out = PlannerStatus(
            status=status, detail=detail,
            path=_frozen(plan.path) if has_plan else _frozen(np.zeros((0, 2))),
            lookahead=_frozen(lookahead), goal_xy=_frozen(goal_xy), distance_to_goal=dist,
            command=cmd, faults=faults, safety_stops=safety_stops, resyncs=resyncs,
            replans=replans, last_replan_time=last_replan, time=float(time))
        return PlannerMemory(view=view, goal_key=goal_key, plan=plan, plan_time=plan_time,
                             replan_requested=replan_requested, ref_velocity=cmd,
                             ref_acceleration=_frozen(ref_a), status=status_out)

    zero = np.zeros(3)
    # -- inputs ---------------------------------------------------------------------------
    if missing_input:
        return done(memory.view, zero, zero, "fault", missing_input, fault="missing_input")
    view, map_changed, map_fault = memory.view, False, ""
    try:
        key = map_key(occupancy) if occupancy is not None else None
    except Exception:  # noqa: BLE001 - e.g. a non-numeric timestamp
        key = None
    if key is None or view is None or view.key != key:
        view, map_fault = make_map_view(occupancy) if key is not None else (None, "bad_map")
        map_changed = True
    if map_fault == "empty_map" and float(getattr(occupancy, "timestamp", 0.0)) < 0:
        # No map published yet (the mapper has not integrated its first frame): wait, not a fault.
        return done(None, zero, zero, "idle", "no_map_yet")
    if map_fault:
        return done(None, zero, zero, "fault", map_fault, fault=map_fault)
    if not _pose_ok(pose):
        return done(view, zero, zero, "fault", "nonfinite_pose", fault="nonfinite_pose")
    pose = np.asarray(pose, float)
    v_meas = None
    if base_velocity is not None:
        v_meas = np.asarray(base_velocity, float).reshape(-1)
        if v_meas.shape != (3,) or not np.all(np.isfinite(v_meas)):
            return done(view, zero, zero, "fault", "nonfinite_velocity", fault="nonfinite_velocity")
    goal_xy = None
    if goal is not None and not goal.stop and goal.xy is not None:
        try:
            goal_xy = np.asarray(goal.xy, float).reshape(2)
            goal_t = float(goal.timestamp)
        except (TypeError, ValueError):
            return done(view, zero, zero, "fault", "bad_goal", fault="bad_goal")
        if not np.all(np.isfinite(goal_xy)):
            return done(view, zero, zero, "fault", "nonfinite_goal", fault="nonfinite_goal")

    ref_v = np.array(memory.ref_velocity, float)
    ref_a = np.array(memory.ref_acceleration, float)
    if v_meas is not None and (
            np.hypot(*(v_meas[:2] - ref_v[:2])) > config.resync_velocity_threshold
            or abs(v_meas[2] - ref_v[2]) > config.resync_yaw_rate_threshold):
        ref_v, ref_a = v_meas.copy(), np.zeros(3)
        resyncs += 1
    T = config.safety_horizon
    r = params.planning_radius

    def filtered(v, a):
        """Clamp + forward-simulated footprint check; returns (command, acceleration, stopped)."""
        cmd = clamp_command(v, params)
        if np.max(np.abs(cmd - v)) > 1e-6:  # a real cut: the reference restarts from rest
            a = np.zeros(3)
        if not motion_is_safe(view, pose, cmd, T, r):
            return np.zeros(3), np.zeros(3), True
        return cmd, a, False

    # -- no goal / STOP: decelerate to zero ------------------------------------------------
    if goal_xy is None:
        plan, goal_key = None, None
        v, a = brake_command(ref_v, ref_a, config, params)
        cmd, a, stopped = filtered(v, a)
        safety_stops += int(stopped)
        return done(view, cmd, a, "idle", "stop" if goal is not None and goal.stop else "no_goal")

    # -- (re)plan --------------------------------------------------------------------------
    new_key = (goal_t, float(goal_xy[0]), float(goal_xy[1]))
    if new_key != goal_key:
        plan, goal_key = None, new_key
    since = time - plan_time
    failed = plan is not None and plan.status != "ok"
    period = config.unreachable_replan_period if failed else config.replan_period
    min_interval = config.unreachable_replan_period if failed else config.min_replan_interval
    if (plan is None or since >= period - 1e-9
            or ((map_changed or memory.replan_requested) and since >= min_interval - 1e-9)):
        try:
            plan = plan_path(view, pose[:2], goal_xy, config, params)
        except Exception:  # noqa: BLE001 - never crash the control loop
            plan = PathPlan(detail="planner_exception")
            faults["planner_exception"] = faults.get("planner_exception", 0) + 1
        if plan.path is not None:
            plan.path.flags.writeable = False
        plan_time, last_replan = float(time), float(time)
        replans += 1
    if plan.status != "ok":
        v, a = brake_command(ref_v, ref_a, config, params)
        cmd, a, stopped = filtered(v, a)
        safety_stops += int(stopped)
        return done(view, cmd, a, "unreachable", plan.detail)

    # -- look-ahead and tracking -------------------------------------------------------------
    p, yaw = pose[:2], float(pose[2])
    la = select_lookahead(view, plan.path, p, config, params)
    replan_requested = (la.point is None or la.truncated == "obstacle"
                        or la.deviation > config.max_path_deviation)
    c, s = math.cos(yaw), math.sin(yaw)
    if la.point is None:
        target_B = np.zeros(2)
    else:
        d = la.point - p
        target_B = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])
    yaw_err = 0.0 if la.heading is None else wrap_angle(la.heading - yaw)
    # Speed governor: keep the safety horizon free along the straight line to the target and
    # along the arc of the current reference twist, allowing for the jerk-limited braking lag.
    gain = max(config.speed_governor_gain, 1e-3)
    v_ref = float(np.hypot(*ref_v[:2]))
    lag = 0.5 * v_ref * params.limits.ax_max / params.limits.jerk_max
    reach = params.navigation_speed * T / gain + lag + 0.05
    twists = [np.array([target_B[0], target_B[1], 0.0])]
    if v_ref > 0.05:
        twists.append(ref_v)
    free = min(free_arc_length(view, pose, tw, reach, r) for tw in twists)
    speed_cap = gain * max(free - lag, 0.0) / T
    out = track_command(target_B, yaw_err, speed_cap, ref_v, ref_a, config, params)
    fault = ""
    if out is None:
        fault = "ruckig_error"
        out = brake_command(ref_v, ref_a, config, params)
    v, a = out
    goal_dist = float(np.hypot(*(p - plan.goal_xy)))
    lim = params.limits
    step = np.array([lim.ax_max, lim.ay_max, lim.alpha_max]) * config.control_period
    if (la.final and goal_dist < 0.03 and np.abs(v).max() < 0.01 and abs(yaw_err) < 0.02
            and np.all(np.abs(ref_v) <= step)):
        v, a = np.zeros(3), np.zeros(3)  # settled: exact zero instead of a creeping residual
    cmd, a, stopped = filtered(v, a)
    if stopped:
        safety_stops += 1
        return done(view, cmd, a, "blocked", "safety_stop", lookahead=la.point,
                    replan_requested=True, fault=fault)
    if goal_dist <= config.goal_tolerance:
        status, detail = "reached", plan.detail
    elif la.point is None:
        status, detail = "blocked", f"{la.truncated}_ahead" if la.truncated else "no_free_lookahead"
    elif la.truncated and np.hypot(*(la.point - p)) <= config.goal_tolerance:
        status, detail = "blocked", f"{la.truncated}_ahead"
    else:
        status, detail = "tracking", f"{la.truncated}_ahead" if la.truncated else plan.detail
    return done(view, cmd, a, status, detail, lookahead=la.point,
                replan_requested=replan_requested, fault=fault)


# ----------------------------------------------------------------------------------------------
# Benchmark (called by scripts/bench.py)
# ----------------------------------------------------------------------------------------------


def make_bench_map(size_m: float = 40.0, resolution: float = 0.05, seed: int = 0) -> OccupancyMap:
    """Synthetic indoor map: 5 m rooms with 1 m doors, furniture, two pits; only the part seen
    along a 25 m exploration route is known (the rest is UNKNOWN), as a mapper would leave it."""
    rng = np.random.default_rng(seed)
    n = int(round(size_m / resolution))
    occ = np.zeros((n, n), bool)
    neg = np.zeros((n, n), bool)
    room = int(round(5.0 / resolution))
    wall = max(int(round(0.1 / resolution)), 1)
    door = int(round(1.0 / resolution))
    for k in range(0, n + 1, room):
        k = min(k, n - wall)
        occ[k:k + wall, :] = True
        occ[:, k:k + wall] = True
    for i in range(0, n - room + 1, room):
        for j in range(0, n - room + 1, room):
            d = int(rng.integers(2 * wall, room - door - 2 * wall))
            occ[i:i + wall, j + d:j + d + door] = False
            d = int(rng.integers(2 * wall, room - door - 2 * wall))
            occ[i + d:i + d + door, j:j + wall] = False
    for _ in range(int(150 * (size_m / 40.0) ** 2)):
        r, c = rng.integers(0, n - 20, 2)
        h, w = rng.integers(6, 20, 2)
        occ[r:r + h, c:c + w] = True
    for r, c in ((int(0.3 * n), int(0.55 * n)), (int(0.62 * n), int(0.3 * n))):
        neg[r:r + 12, c:c + 16] = True
    # Seen: within 5 m of an exploration route (a stand-in for the camera's coverage).
    route = np.array([[2.5, 2.5], [12.5, 2.5], [12.5, 12.5], [22.5, 12.5], [22.5, 22.5]])
    route *= size_m / 40.0
    yy, xx = (np.mgrid[0:n, 0:n] + 0.5) * resolution
    seen = np.zeros((n, n), bool)
    for a, b in zip(route[:-1], route[1:]):
        ab = b - a
        t = np.clip(((xx - a[0]) * ab[0] + (yy - a[1]) * ab[1]) / (ab @ ab), 0, 1)
        seen |= np.hypot(xx - a[0] - t * ab[0], yy - a[1] - t * ab[1]) < 5.0
    cells = np.full((n, n), UNKNOWN, np.uint8)
    cells[seen] = FREE
    cells[seen & occ] = OCCUPIED
    cells[seen & neg] = NEGATIVE
    return OccupancyMap(origin=(0.0, 0.0), resolution=resolution, cells=cells, explored=seen,
                        timestamp=0.0)


def _timed(fn, repeats: int) -> tuple[np.ndarray, np.ndarray]:
    """(thread CPU times, wall times) of ``repeats`` calls."""
    cpu, wall = [], []
    for _ in range(repeats):
        c0, w0 = time.thread_time(), time.perf_counter()
        fn()
        cpu.append(time.thread_time() - c0)
        wall.append(time.perf_counter() - w0)
    return np.array(cpu), np.array(wall)


def bench_local_planner() -> list[dict]:
    """Single-thread timings: map layers, path searches on a 40 m x 40 m, 0.05 m (800 x 800),
    partly explored map, and the 20 Hz control tick without a search.

    median_s / p90_s are wall-clock (scripts/bench.py's convention: run on an idle machine); the
    calling thread's CPU-time median is in the notes (steadier on a shared machine).
    """
    params, config = load_go2_params(), LocalPlannerConfig()
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    rows = []
    try:
        occ = make_bench_map()
        view, _ = make_map_view(occ)
        H, W = view.shape

        def row(name, times, notes, target_s=None):
            cpu, wall = times
            r = dict(name=name, median_s=float(np.median(wall)),
                     p90_s=float(np.percentile(wall, 90)),
                     notes=f"{notes}; CPU median {np.median(cpu) * 1e3:.2f} ms")
            if target_s is not None:
                r["target_s"] = target_s
            rows.append(r)

        row("local_planner.map_layers", _timed(lambda: make_map_view(occ), 20),
            f"{H}x{W} cells: hazard/free/unknown layers, once per map change")
        cases = [("route_20m", [2.5, 2.5], [16.0, 15.0]), ("route_5m", [12.5, 5.0], [12.0, 10.0]),
                 ("route_30m_unknown", [2.5, 2.5], [30.0, 20.0])]
        for name, s, g in cases:
            plan = plan_path(view, s, g, config, params)
            times = _timed(lambda: plan_path(view, s, g, config, params), 7)
            length = float(_path_arclength(plan.path)[-1]) if plan.status == "ok" else math.nan
            row(f"local_planner.plan_{name}", times,
                f"{plan.status}, path {length:.1f} m ({len(plan.path)} vertices), straight "
                f"{math.dist(s, g):.1f} m, {plan.nodes} search nodes at "
                f"{config.planning_resolution} m, cost bound {plan.cost_bound:.1f}")
        # Control tick (no search): the robot on the 20 m route, moving.
        goal = NavigationGoal(xy=np.array([16.0, 15.0]), timestamp=0.0)
        pose = np.array([2.5, 2.5, 0.0])
        mem = local_planner_update(PlannerMemory(), occupancy=occ, pose=pose,
                                   base_velocity=np.zeros(3), goal=goal, time=0.0,
                                   config=config, params=params)
        la = select_lookahead(view, mem.plan.path, pose[:2], config, params)
        d = la.point - pose[:2]
        pose = np.array([2.5, 2.5, math.atan2(d[1], d[0])])
        state = dataclasses.replace(mem, ref_velocity=_frozen([0.45, 0.0, 0.1]))
        tick = lambda: local_planner_update(state, occupancy=occ, pose=pose,  # noqa: E731
                                            base_velocity=np.array([0.45, 0.0, 0.1]), goal=goal,
                                            time=0.05, config=config, params=params)
        assert tick().plan is mem.plan  # no search on this tick
        row("local_planner.control_step", _timed(tick, 200),
            "20 Hz tick without a search: look-ahead + speed governor + ruckig + safety filter",
            target_s=0.002)
        row("local_planner.ruckig_step", _timed(
            lambda: track_command(np.array([1.0, 0.1]), 0.1, 0.5, np.array([0.45, 0.0, 0.1]),
                                  np.zeros(3), config, params), 500),
            "one ruckig calculate + sample")
        row("local_planner.safety_filter", _timed(
            lambda: motion_is_safe(view, pose, np.array([0.5, 0.0, 0.2]), 0.5, 0.35), 500),
            "0.5 s footprint rollout check")
    finally:
        cv2.setNumThreads(threads)
    return rows
