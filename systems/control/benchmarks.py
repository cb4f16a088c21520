"""Local planner benchmark (called by scripts/bench.py): a synthetic partly explored indoor map and
single-thread timings of the map layers, path searches, the control tick, ruckig and the safety filter.
"""


import dataclasses
import math
import time

import cv2
import numpy as np

from models.go2.params import load_go2_params
from systems.control.grid_search import make_map_view, plan_path
from systems.control.local_planner import PlannerMemory, frozen, local_planner_update
from systems.control.lookahead import path_arclength, select_lookahead
from systems.control.maneuvers import choose_maneuver
from systems.control.planner_config import LocalPlannerConfig, NavigationGoal
from systems.control.tracking import motion_is_safe, track_command
from systems.types import FREE, NEGATIVE, OCCUPIED, UNKNOWN, OccupancyMap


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
            length = float(path_arclength(plan.path)[-1]) if plan.status == "ok" else math.nan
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
        state = dataclasses.replace(mem, ref_velocity=frozen([0.45, 0.0, 0.1]))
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
            "0.5 s footprint rollout check (disc)")
        box = (0.5 * params.footprint.length, 0.5 * params.footprint.width, config.box_safety_margin)
        row("local_planner.safety_filter_box", _timed(
            lambda: motion_is_safe(view, pose, np.array([0.5, 0.0, 0.2]), 0.5, 0.35, box), 500),
            "0.5 s oriented-box rollout check (the default filter: passages)")
        # A fallback maneuver chosen beside a wall (systems.control.maneuvers): only on ticks whose
        # command was refused or stalled; the escape tries 16 directions.
        hemmed = np.array([pose[0], pose[1], pose[2]])
        row("local_planner.choose_maneuver", _timed(
            lambda: choose_maneuver(view, hemmed, None, 0.0, None, config, params, box), 50),
            "escape search (16 body directions, box free arc + clearance gain), no look-ahead")
    finally:
        cv2.setNumThreads(threads)
    return rows
