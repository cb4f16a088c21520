"""Local planner: path search, look-ahead in known free space, ruckig tracking, safety filter."""

import heapq
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydrake.common.value import AbstractValue
from pydrake.common.yaml import yaml_load_typed
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantValueSource

from models.go2.params import load_go2_params
from systems.control.grid_search import clearance_margins, make_map_view, plan_path
from systems.control.local_planner import PlannerMemory, local_planner_update
from systems.control.local_planner_system import AddLocalPlanner, LocalPlanner
from systems.control.planner_config import LocalPlannerConfig, NavigationGoal, passage_radius
from systems.control.tracking import motion_is_safe
from systems.types import FREE, NEGATIVE, OCCUPIED, UNKNOWN, OccupancyMap

PARAMS = load_go2_params()
CONFIG = LocalPlannerConfig()
DT = CONFIG.control_period
R = PARAMS.planning_radius
LIM = PARAMS.limits
DV_MAX = np.array([LIM.ax_max, LIM.ay_max, LIM.alpha_max]) * DT  # per-tick command change


def make_map(cells, resolution=0.05, origin=(0.0, 0.0), timestamp=0.0):
    cells = np.asarray(cells, np.uint8)
    return OccupancyMap(origin=origin, resolution=resolution, cells=cells,
                        explored=cells != UNKNOWN, timestamp=timestamp)


def hazard_clearance(occ, pts):
    """Brute force: distance from each point to the nearest OCCUPIED/NEGATIVE cell square."""
    pts = np.atleast_2d(pts)
    hz = np.argwhere((occ.cells == OCCUPIED) | (occ.cells == NEGATIVE))
    if len(hz) == 0:
        return np.full(len(pts), np.inf)
    res = occ.resolution
    x0 = occ.origin[0] + hz[:, 1] * res
    y0 = occ.origin[1] + hz[:, 0] * res
    px, py = pts[:, 0:1], pts[:, 1:2]
    dx = np.maximum(np.maximum(x0 - px, px - x0 - res), 0.0)
    dy = np.maximum(np.maximum(y0 - py, py - y0 - res), 0.0)
    return np.sqrt(dx ** 2 + dy ** 2).min(axis=1)


def rollout(pose, twist, horizon=0.5, steps=400, with_yaw=False):
    """Euler integration of a constant body twist (independent of the planner's exact arcs)."""
    x, y, yaw = pose
    out = [(x, y, yaw)]
    h = horizon / steps
    for _ in range(steps):
        c, s = math.cos(yaw), math.sin(yaw)
        x += h * (c * twist[0] - s * twist[1])
        y += h * (s * twist[0] + c * twist[1])
        yaw += h * twist[2]
        out.append((x, y, yaw))
    out = np.array(out)
    return out if with_yaw else out[:, :2]


def assert_command_invariants(cmd, occ, pose):
    cmd = np.asarray(cmd)
    assert cmd.shape == (3,) and np.all(np.isfinite(cmd))
    assert LIM.vx_min - 1e-9 <= cmd[0] <= min(LIM.vx_max, PARAMS.navigation_speed) + 1e-9
    assert abs(cmd[1]) <= LIM.vy_max + 1e-9
    assert abs(cmd[2]) <= LIM.wz_max + 1e-9
    assert math.hypot(cmd[0], cmd[1]) <= PARAMS.navigation_speed + 1e-9
    if CONFIG.passage_heading_tolerance_deg is None:
        d = hazard_clearance(occ, rollout(pose, cmd))
        if d[0] >= R:
            assert d.min() >= R - 1e-6, "the next 0.5 s would enter an occupied/negative cell"
        else:  # already overlapping: may only back out
            assert d.min() >= d[0] - 1e-3
        return
    d = box_clearance(occ, rollout(pose, cmd, with_yaw=True)[::10])  # the oriented box (turns too)
    if d[0] > 0:
        assert d.min() > 0, "the next 0.5 s would sweep the box into an occupied/negative cell"
    else:  # already overlapping: may only back out
        assert d.min() >= d[0] - 1e-3


def box_clearance(occ, poses, step=0.005):
    """Brute force: distance from the 0.70 x 0.31 m box at each (x, y, yaw) to the nearest
    OCCUPIED/NEGATIVE cell square (outline sampled every ``step``; <= 0 when a cell centre lies
    inside the box)."""
    hl, hw = 0.5 * PARAMS.footprint.length, 0.5 * PARAMS.footprint.width
    u = np.linspace(-1.0, 1.0, int(2 * hl / step) + 1)
    v = np.linspace(-1.0, 1.0, int(2 * hw / step) + 1)
    outline = np.vstack([np.column_stack([hl * u, np.full_like(u, hw)]), np.column_stack([hl * u, np.full_like(u, -hw)]),
                         np.column_stack([np.full_like(v, hl), hw * v]), np.column_stack([np.full_like(v, -hl), hw * v])])
    hz = np.argwhere((occ.cells == OCCUPIED) | (occ.cells == NEGATIVE))
    res = occ.resolution
    cx = occ.origin[0] + (hz[:, 1] + 0.5) * res
    cy = occ.origin[1] + (hz[:, 0] + 0.5) * res
    out = []
    for x, y, yaw in np.atleast_2d(poses):
        c, s = math.cos(yaw), math.sin(yaw)
        if len(hz) and (np.abs(c * (cx - x) + s * (cy - y)) < hl).__and__(np.abs(-s * (cx - x) + c * (cy - y)) < hw).any():
            out.append(-1.0)
            continue
        out.append(float(hazard_clearance(occ, outline @ np.array([[c, s], [-s, c]]) + (x, y)).min()))
    return np.array(out)


def reference_length(occ, start, goal, radius):
    """8-connected shortest path length on the fine grid (independent heapq Dijkstra), cells
    blocked whose centre is within ``radius`` of a hazard square."""
    H, W = occ.cells.shape
    rr, cc = np.mgrid[0:H, 0:W]
    centres = np.stack([occ.origin[0] + (cc.ravel() + 0.5) * occ.resolution,
                        occ.origin[1] + (rr.ravel() + 0.5) * occ.resolution], axis=1)
    blocked = (hazard_clearance(occ, centres) < radius).reshape(H, W)
    s = tuple(occ.world_to_cell(start))
    g = tuple(occ.world_to_cell(goal))
    dist = {s: 0.0}
    heap = [(0.0, s)]
    while heap:
        d, (i, j) = heapq.heappop(heap)
        if (i, j) == g:
            return d * occ.resolution
        if d > dist[(i, j)]:
            continue
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                ni, nj = i + di, j + dj
                if (di or dj) and 0 <= ni < H and 0 <= nj < W and not blocked[ni, nj]:
                    if di and dj and (blocked[i, nj] or blocked[ni, j]):
                        continue
                    nd = d + math.hypot(di, dj)
                    if nd < dist.get((ni, nj), math.inf):
                        dist[(ni, nj)] = nd
                        heapq.heappush(heap, (nd, (ni, nj)))
    return math.inf


class KinematicBase:
    """Go2 stand-in: first-order velocity lag (tau) integrated at 100 Hz."""

    def __init__(self, pose, tau=PARAMS.response_time_constant):
        self.pose = np.array(pose, float)
        self.v = np.zeros(3)
        self.tau = tau

    def step(self, cmd, duration=DT, h=0.01):
        for _ in range(int(round(duration / h))):
            self.v += (np.asarray(cmd) - self.v) * (h / self.tau)
            c, s = math.cos(self.pose[2]), math.sin(self.pose[2])
            self.pose += h * np.array([c * self.v[0] - s * self.v[1],
                                       s * self.v[0] + c * self.v[1], self.v[2]])


def closed_loop(occ, start, goal_xy, ticks, config=CONFIG, stop_when_reached=True, reissue_ticks=0):
    """``reissue_ticks`` > 0: the same goal re-issued with a new timestamp that often, as the
    navigator does at every decision."""
    base = KinematicBase(start)
    memory = PlannerMemory()
    goal = NavigationGoal(xy=np.asarray(goal_xy, float), timestamp=0.0)
    commands, poses, statuses = [], [], []
    for k in range(ticks):
        if reissue_ticks and k and k % reissue_ticks == 0:
            goal = dataclasses.replace(goal, timestamp=k * DT)
        memory = local_planner_update(memory, occupancy=occ, pose=base.pose.copy(),
                                      base_velocity=base.v.copy(), goal=goal, time=k * DT,
                                      config=config, params=PARAMS)
        commands.append(np.array(memory.command))
        poses.append(base.pose.copy())
        statuses.append(memory.status)
        if stop_when_reached and memory.status.status == "reached" and not memory.command.any():
            break
        base.step(memory.command)
    return np.array(commands), np.array(poses), statuses, base


# ---------------------------------------------------------------------------------------------
# Path search
# ---------------------------------------------------------------------------------------------


def test_open_grid_path_is_straight():
    occ = make_map(np.full((60, 100), FREE))
    view, _ = make_map_view(occ)
    plan = plan_path(view, [0.6, 0.8], [4.4, 2.2], CONFIG, PARAMS)
    assert plan.status == "ok"
    length = np.linalg.norm(np.diff(plan.path, axis=0), axis=1).sum()
    assert length == pytest.approx(math.dist([0.6, 0.8], [4.4, 2.2]), rel=1e-3)


@pytest.mark.parametrize("resolution", [0.1, 0.05])
def test_path_avoids_inflated_obstacles_and_is_near_optimal(resolution):
    cells = np.full((80, 120), FREE, np.uint8)
    cells[0:55, 40:44] = OCCUPIED  # wall with a passage at the top
    cells[25:80, 80:84] = NEGATIVE  # pit strip with a passage at the bottom
    cells[40:44, 10:16] = OCCUPIED  # a box on the way to the first passage
    occ = make_map(cells)
    view, _ = make_map_view(occ)
    config = LocalPlannerConfig(planning_resolution=resolution)
    start, goal = np.array([0.8, 0.8]), np.array([5.2, 3.2])
    plan = plan_path(view, start, goal, config, PARAMS)
    assert plan.status == "ok" and plan.detail == ""
    assert np.allclose(plan.path[0], start) and np.allclose(plan.path[-1], goal)
    # Densely sampled, the path keeps the inflation radius (exact distance to hazard squares).
    dense = np.vstack([np.linspace(a, b, 200) for a, b in zip(plan.path[:-1], plan.path[1:])])
    m_plan, m_look = clearance_margins(occ.resolution, config)
    assert hazard_clearance(occ, dense).min() >= R + m_look - 1e-9
    length = np.linalg.norm(np.diff(plan.path, axis=0), axis=1).sum()
    ref = reference_length(occ, start, goal, R + m_plan)
    assert length <= 1.03 * ref  # any-angle, shortened: not longer than the 8-connected optimum
    assert length >= math.dist(start, goal)


def test_goal_inside_obstacle_is_snapped_to_free_space():
    cells = np.full((60, 60), FREE, np.uint8)
    cells[25:35, 25:35] = OCCUPIED
    occ = make_map(cells)
    view, _ = make_map_view(occ)
    plan = plan_path(view, [0.5, 0.5], [1.5, 1.5], CONFIG, PARAMS)
    assert plan.status == "ok" and plan.detail == "goal_snapped"
    assert math.dist(plan.goal_xy, [1.5, 1.5]) <= CONFIG.goal_snap_radius
    assert hazard_clearance(occ, plan.goal_xy) >= R


def test_unknown_cells_allowed_at_extra_cost():
    cells = np.full((60, 120), FREE, np.uint8)
    cells[0:45, 55:65] = UNKNOWN  # unknown block on the straight line, free detour above it
    occ = make_map(cells)
    view, _ = make_map_view(occ)
    start, goal = [0.5, 1.0], [5.5, 1.0]
    cheap = plan_path(view, start, goal, LocalPlannerConfig(unknown_cost=0.1), PARAMS)
    costly = plan_path(view, start, goal, LocalPlannerConfig(unknown_cost=5.0), PARAMS)
    assert cheap.status == costly.status == "ok"
    assert cheap.path[:, 1].max() < 1.2  # straight through the unknown block
    assert costly.path[:, 1].max() > 2.2  # around it through known free space


# ---------------------------------------------------------------------------------------------
# Look-ahead and closed loop
# ---------------------------------------------------------------------------------------------


def test_executed_lookahead_stays_in_known_free_space():
    cells = np.full((60, 140), FREE, np.uint8)
    cells[:, 70:] = UNKNOWN  # goal deep in unknown space; the only way is through it
    occ = make_map(cells)
    view, _ = make_map_view(occ)
    commands, poses, statuses, base = closed_loop(occ, [0.5, 1.5, 0.0], [6.5, 1.5], 200,
                                                  stop_when_reached=False)
    boundary = 70 * 0.05
    seen_truncated = False
    for pose, status in zip(poses, statuses):
        assert status.status in ("tracking", "blocked")
        if status.lookahead is not None:
            la = status.lookahead
            assert view.free[occ.world_to_cell(la)]  # the look-ahead itself is known free
            seg = np.linspace(pose[:2], la, 100)
            rows, cols = occ.world_to_cell(seg)
            far = np.linalg.norm(seg - pose[:2], axis=1) > R + CONFIG.footprint_free_margin
            assert view.free[rows, cols][far].all()  # and so is the segment to it
            seen_truncated |= status.detail == "unknown_ahead"
    assert seen_truncated
    assert base.pose[0] < boundary  # stopped at the boundary, waiting for the map to grow
    assert statuses[-1].status == "blocked" and statuses[-1].detail == "unknown_ahead"
    assert np.abs(commands[-1]).max() < 1e-3


def test_unseen_cells_beside_the_body_are_a_hole_not_a_boundary():
    # Issue 14 (occlusion:5013, frontier): the camera never sees the floor right beside the base,
    # so after the look-around the robot stood in free space with a few unknown cells just ahead
    # (inside the footprint exemption) and free cells beyond them; counting that gap as the edge of
    # known space gave blocked/unknown_ahead forever. A gap wholly under the body is a hole.
    cells = np.full((60, 140), FREE, np.uint8)
    cells[:, 12:16] = UNKNOWN  # 0.1-0.3 m ahead of the base at x = 0.5, across the whole map
    occ = make_map(cells)
    commands, poses, statuses, base = closed_loop(occ, [0.5, 1.5, 0.0], [5.0, 1.5], 200)
    assert statuses[-1].status == "reached", statuses[-1]
    assert not any(s.detail == "unknown_ahead" for s in statuses[:20])
    # The same gap extending beyond the exemption is a boundary: the robot waits at it.
    cells[:, 12:40] = UNKNOWN
    commands, poses, statuses, base = closed_loop(make_map(cells), [0.5, 1.5, 0.0], [5.0, 1.5], 100,
                                                  stop_when_reached=False)
    assert statuses[-1].status == "blocked" and statuses[-1].detail == "unknown_ahead"
    assert base.pose[0] < 0.6


def test_unreachable_goal_reports_unreachable_and_commands_zero():
    cells = np.full((80, 80), FREE, np.uint8)
    cells[40:44, 40:80] = OCCUPIED  # the goal's room is closed
    cells[40:80, 40:44] = OCCUPIED
    occ = make_map(cells)
    dut = PlannerMemory()
    goal = NavigationGoal(xy=np.array([3.0, 3.0]), timestamp=0.0)
    for k in range(3):
        dut = local_planner_update(dut, occupancy=occ, pose=np.array([0.5, 0.5, 0.0]),
                                   base_velocity=np.zeros(3), goal=goal, time=k * DT,
                                   config=CONFIG, params=PARAMS)
        assert dut.status.status == "unreachable"
        assert not np.any(dut.command)


def test_closed_loop_smooth_and_reaches_goal():
    occ = make_map(np.full((120, 160), FREE))
    commands, poses, statuses, base = closed_loop(occ, [1.0, 1.0, math.pi / 2], [6.5, 4.5], 600)
    assert statuses[-1].status == "reached"
    assert math.dist(base.pose[:2], [6.5, 4.5]) <= 0.3
    dv = np.abs(np.diff(np.vstack([np.zeros(3), commands]), axis=0))
    assert np.all(dv <= DV_MAX + 1e-6), dv.max(axis=0)
    jerk = np.abs(np.diff(np.vstack([np.zeros((2, 3)), commands]), n=2, axis=0))
    assert np.all(jerk <= LIM.jerk_max * DT * DT * 1.5 + 1e-6), jerk.max(axis=0)
    assert statuses[-1].safety_stops == 0 and not statuses[-1].faults
    assert np.abs(commands).max(axis=0)[0] == pytest.approx(PARAMS.navigation_speed, abs=0.01)


def test_closed_loop_around_obstacles_never_stops_for_safety():
    cells = np.full((100, 160), FREE, np.uint8)
    cells[30:70, 50:56] = OCCUPIED
    cells[0:40, 100:106] = NEGATIVE
    occ = make_map(cells)
    commands, poses, statuses, base = closed_loop(occ, [0.8, 2.5, 0.0], [7.2, 2.5], 800)
    assert statuses[-1].status == "reached"
    assert statuses[-1].safety_stops == 0
    assert hazard_clearance(occ, poses[:, :2]).min() >= R
    dv = np.abs(np.diff(np.vstack([np.zeros(3), commands]), axis=0))
    assert np.all(dv <= DV_MAX + 1e-6), dv.max(axis=0)


def test_stop_decelerates_to_zero():
    occ = make_map(np.full((60, 60), FREE))
    dut = PlannerMemory(ref_velocity=np.array([0.5, 0.1, 0.5]))
    prev = np.array(dut.ref_velocity)
    for k in range(40):
        dut = local_planner_update(dut, occupancy=occ, pose=np.array([1.5, 1.5, 0.0]),
                                   base_velocity=prev, goal=NavigationGoal(stop=True),
                                   time=k * DT, config=CONFIG, params=PARAMS)
        assert dut.status.status == "idle"
        assert np.all(np.abs(dut.command - prev) <= DV_MAX + 1e-6)
        assert np.all(np.abs(dut.command) <= np.abs(prev) + 1e-9)
        prev = np.array(dut.command)
    assert not np.any(dut.command)


# ---------------------------------------------------------------------------------------------
# Safety filter and faults
# ---------------------------------------------------------------------------------------------


def test_motion_is_safe_footprint_rollout():
    cells = np.full((60, 60), FREE, np.uint8)
    cells[:, 40:] = OCCUPIED  # wall at x = 2.0
    view, _ = make_map_view(make_map(cells))
    pose = np.array([1.5, 1.5, 0.0])  # footprint edge 0.15 m from the wall
    assert not motion_is_safe(view, pose, np.array([0.5, 0.0, 0.0]), 0.5, R)  # 0.25 m ahead
    assert motion_is_safe(view, pose, np.array([0.2, 0.0, 0.0]), 0.5, R)  # 0.10 m ahead
    assert motion_is_safe(view, pose, np.array([-0.5, 0.0, 0.0]), 0.5, R)  # backing off
    assert motion_is_safe(view, pose, np.array([0.0, 0.0, 1.0]), 0.5, R)  # turning in place
    inside = np.array([1.8, 1.5, 0.0])  # footprint already overlaps the wall
    assert motion_is_safe(view, inside, np.array([-0.3, 0.0, 0.0]), 0.5, R)
    assert not motion_is_safe(view, inside, np.array([0.1, 0.0, 0.0]), 0.5, R)


def test_planner_does_not_drive_into_a_wall_ahead():
    cells = np.full((60, 80), FREE, np.uint8)
    cells[:, 50:] = OCCUPIED
    occ = make_map(cells)
    # Moving fast towards a wall with the goal behind it: slows down, never unsafe.
    dut = PlannerMemory(ref_velocity=np.array([0.5, 0.0, 0.0]))
    pose = np.array([1.6, 1.5, 0.0])
    dut = local_planner_update(dut, occupancy=occ, pose=pose, base_velocity=np.array([0.5, 0, 0]),
                               goal=NavigationGoal(xy=np.array([3.5, 1.5]), timestamp=0.0),
                               time=0.0, config=CONFIG, params=PARAMS)
    assert_command_invariants(dut.command, occ, pose)


@pytest.mark.parametrize("case", ["pose", "goal", "velocity", "empty_map", "bad_resolution"])
def test_nonfinite_inputs_zero_command_and_count_fault(case):
    occ = make_map(np.full((40, 40), FREE))
    inputs = dict(occupancy=occ, pose=np.array([1.0, 1.0, 0.0]), base_velocity=np.zeros(3),
                  goal=NavigationGoal(xy=np.array([1.5, 1.5]), timestamp=0.0))
    if case == "pose":
        inputs["pose"] = np.array([np.nan, 1.0, 0.0])
    elif case == "goal":
        inputs["goal"] = NavigationGoal(xy=np.array([np.nan, 1.0]), timestamp=1.0)
    elif case == "velocity":
        inputs["base_velocity"] = np.array([0.1, np.inf, 0.0])
    elif case == "empty_map":  # a published (timestamped) map without cells
        inputs["occupancy"] = OccupancyMap(timestamp=1.0)
    else:
        inputs["occupancy"] = OccupancyMap(resolution=float("nan"), cells=occ.cells)
    dut = PlannerMemory(ref_velocity=np.array([0.3, 0.0, 0.2]))
    for k in range(2):
        dut = local_planner_update(dut, **inputs, time=k * DT, config=CONFIG, params=PARAMS)
        assert dut.status.status == "fault"
        assert not np.any(dut.command)
        assert sum(dut.status.faults.values()) == k + 1
    kind = {"pose": "nonfinite_pose", "goal": "nonfinite_goal", "velocity": "nonfinite_velocity",
            "empty_map": "empty_map", "bad_resolution": "bad_map"}[case]
    assert dut.status.faults == {kind: 2}
    # Good inputs again: the planner recovers.
    good = dict(occupancy=occ, pose=np.array([1.0, 1.0, 0.0]), base_velocity=np.zeros(3),
                goal=NavigationGoal(xy=np.array([1.5, 1.5]), timestamp=2.0))
    dut = local_planner_update(dut, **good, time=1.0, config=CONFIG, params=PARAMS)
    assert dut.status.status == "tracking"


@st.composite
def scenes(draw):
    seed = draw(st.integers(0, 2 ** 32 - 1))
    rng = np.random.default_rng(seed)
    res = draw(st.sampled_from([0.05, 0.1]))
    H, W = draw(st.integers(12, 50)), draw(st.integers(12, 50))
    cells = np.full((H, W), FREE, np.uint8)
    for _ in range(draw(st.integers(0, 6))):
        r0, c0 = rng.integers(0, H), rng.integers(0, W)
        h, w = rng.integers(1, max(H // 2, 2)), rng.integers(1, max(W // 2, 2))
        cells[r0:r0 + h, c0:c0 + w] = rng.choice([OCCUPIED, NEGATIVE, UNKNOWN])
    size = np.array([W, H]) * res
    pose = np.array([*rng.uniform(0, 1, 2) * size, rng.uniform(-math.pi, math.pi)])
    goal = rng.uniform(-0.1, 1.1, 2) * size
    ref = np.array([rng.uniform(-0.2, 0.5), rng.uniform(-0.3, 0.3), rng.uniform(-1, 1)])
    return make_map(cells, resolution=res), pose, goal, ref


@settings(max_examples=50, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scenes())
def test_property_commands_within_limits_and_never_into_hazards(scene):
    occ, pose, goal_xy, ref = scene
    dut = PlannerMemory(ref_velocity=ref)
    goal = NavigationGoal(xy=goal_xy, timestamp=0.0)
    prev = ref
    for k in range(3):
        dut = local_planner_update(dut, occupancy=occ, pose=pose, base_velocity=prev, goal=goal,
                                   time=k * DT, config=CONFIG, params=PARAMS)
        assert dut.status.status in ("tracking", "reached", "unreachable", "blocked")
        assert_command_invariants(dut.command, occ, pose)
        if dut.status.lookahead is not None:  # executed part: known free
            assert occ.cells[occ.world_to_cell(dut.status.lookahead)] == FREE
        prev = np.array(dut.command)
        c, s = math.cos(pose[2]), math.sin(pose[2])
        pose = pose + DT * np.array([c * prev[0] - s * prev[1], s * prev[0] + c * prev[1], prev[2]])


# ---------------------------------------------------------------------------------------------
# LeafSystem in a Diagram
# ---------------------------------------------------------------------------------------------


class _KinematicBaseSystem(LeafSystem):
    """Test stand-in for the simulated Go2: first-order velocity lag, 100 Hz discrete update."""

    def __init__(self, pose, tau=PARAMS.response_time_constant, h=0.01):
        super().__init__()
        self._h, self._tau = h, tau
        self._cmd = self.DeclareVectorInputPort("velocity_command", 3)
        self.DeclareDiscreteState(np.concatenate([pose, np.zeros(3)]))
        self.DeclarePeriodicDiscreteUpdateEvent(h, 0.0, self._update)
        self.DeclareAbstractOutputPort("X_WB", lambda: AbstractValue.Make(RigidTransform()),
                                       self._calc_X_WB, prerequisites_of_calc={self.xd_ticket()})
        self.DeclareVectorOutputPort("base_velocity", 3, self._calc_v,
                                     prerequisites_of_calc={self.xd_ticket()})

    def _update(self, context, discrete_state):
        z = context.get_discrete_state_vector().CopyToVector()
        v = z[3:] + (self._cmd.Eval(context) - z[3:]) * self._h / self._tau
        c, s = math.cos(z[2]), math.sin(z[2])
        xyz = z[:3] + self._h * np.array([c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]])
        discrete_state.set_value(np.concatenate([xyz, v]))

    def _calc_X_WB(self, context, output):
        z = context.get_discrete_state_vector().CopyToVector()
        output.set_value(RigidTransform(RollPitchYaw(0, 0, z[2]), [z[0], z[1], 0.0]))

    def _calc_v(self, context, output):
        output.SetFromVector(context.get_discrete_state_vector().CopyToVector()[3:])


def test_leaf_system_in_diagram_reaches_goal():
    cells = np.full((60, 90), FREE, np.uint8)
    cells[20:40, 40:45] = OCCUPIED
    occ = make_map(cells)
    builder = DiagramBuilder()
    occupancy = builder.AddSystem(ConstantValueSource(AbstractValue.Make(occ)))
    goal = builder.AddSystem(ConstantValueSource(AbstractValue.Make(
        NavigationGoal(xy=np.array([3.9, 1.5]), timestamp=0.0))))
    base = builder.AddSystem(_KinematicBaseSystem(np.array([0.5, 1.5, 0.0])))
    dut = AddLocalPlanner(builder, occupancy=occupancy.get_output_port(),
                          X_WB=base.GetOutputPort("X_WB"),
                          base_velocity=base.GetOutputPort("base_velocity"),
                          goal=goal.get_output_port())
    builder.Connect(dut.GetOutputPort("velocity_command"), base.GetInputPort("velocity_command"))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(14.0)
    context = dut.GetMyContextFromRoot(simulator.get_context())
    status = dut.GetOutputPort("planner_status").Eval(context)
    assert status.status == "reached", (status.status, status.detail)
    assert status.distance_to_goal <= 0.3
    assert status.safety_stops == 0 and not status.faults
    assert 10 <= status.replans <= 40  # every replan_period, not every tick
    command = dut.GetOutputPort("velocity_command").Eval(context)
    assert np.all(np.abs(command) < 0.05)
    # All planner state lives in the Context: a fresh one starts idle.
    fresh = dut.GetMyContextFromRoot(diagram.CreateDefaultContext())
    assert dut.GetOutputPort("planner_status").Eval(fresh).replans == 0
    assert dut.GetOutputPort("planner_status").Eval(context).replans == status.replans


def test_config_loads_from_yaml():
    config = yaml_load_typed(schema=LocalPlannerConfig,
                             data="planning_resolution: 0.05\nsearch_detour_factors: [1.5]\n")
    assert config.planning_resolution == 0.05 and config.search_detour_factors == [1.5]
    with pytest.raises(RuntimeError):
        yaml_load_typed(schema=LocalPlannerConfig, data="planing_resolution: 0.05\n")


def test_leaf_system_unconnected_goal_is_a_fault():
    occ = make_map(np.full((20, 20), FREE))
    builder = DiagramBuilder()
    occupancy = builder.AddSystem(ConstantValueSource(AbstractValue.Make(occ)))
    pose = builder.AddSystem(ConstantValueSource(AbstractValue.Make(RigidTransform([0.5, 0.5, 0]))))
    dut = builder.AddSystem(LocalPlanner(CONFIG, PARAMS))
    builder.Connect(occupancy.get_output_port(), dut.GetInputPort("occupancy"))
    builder.Connect(pose.get_output_port(), dut.GetInputPort("X_WB"))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(0.2)
    context = dut.GetMyContextFromRoot(simulator.get_context())
    status = dut.GetOutputPort("planner_status").Eval(context)
    assert status.status == "fault" and status.faults.get("missing_input", 0) >= 1
    assert not np.any(dut.GetOutputPort("velocity_command").Eval(context))


def test_no_map_yet_is_idle_not_a_fault():
    dut = PlannerMemory()
    dut = local_planner_update(dut, occupancy=OccupancyMap(), pose=np.array([1.0, 1.0, 0.0]),
                               base_velocity=np.zeros(3), goal=NavigationGoal(xy=np.array([1.5, 1.5]), timestamp=0.0),
                               time=0.0, config=CONFIG, params=PARAMS)
    assert dut.status.status == "idle" and dut.status.detail == "no_map_yet"
    assert not np.any(dut.command) and not dut.status.faults


def test_goal_behind_a_passage_the_coarse_grid_closes_is_reached_on_the_fine_grid():
    # A 0.95 m gap in a wall: open on the 0.05 m grid (one row of centres >= r + margin = 0.433 m
    # from the wall), closed on the 0.1 m search grid (a coarse cell is blocked if any of its fine
    # cells is). The coarse search snaps the goal behind the wall back to this side; the fine retry
    # must reach it. (0.85 m with the 0.35 m radius before issue 13's footprint.)
    cells = np.full((80, 80), FREE, np.uint8)
    cells[:, 40:42] = OCCUPIED
    cells[30:49, 40:42] = FREE
    occ = make_map(cells)
    view, _ = make_map_view(occ)
    goal = [2.55, 2.0]
    # The turning disc everywhere (narrow passages off): a 0.95 m gap is a passage for the box.
    import dataclasses
    disc = dataclasses.replace(CONFIG, passage_heading_tolerance_deg=None)
    plan = plan_path(view, [1.0, 2.0], goal, disc, PARAMS)
    assert plan.status == "ok" and math.dist(plan.goal_xy, goal) <= CONFIG.goal_tolerance
    assert np.all(hazard_clearance(occ, plan.path) >= R - 1e-9)
    coarse = plan_path(view, [1.0, 2.0], goal, dataclasses.replace(disc, fine_fallback=False), PARAMS)
    assert coarse.detail == "goal_snapped" and math.dist(coarse.goal_xy, goal) > 0.5  # what it fixes


def test_start_in_a_passage_pocket_the_coarse_grid_closes_finds_its_way_out():
    # The mapper's occupancy recorded at the end of evaluation episode occlusion_0135 (v9): the
    # robot started between a cabinet and a turned chair, on cells where only the box moving
    # lengthwise fits; the coarse grid closes every way out of that pocket, and the way out on
    # the fine grid crosses ~0.6 m of passage cells (passage_cost 10 / m), so it costs more than
    # the first fine ellipse allows. Before fine_fallback_detour_factors the robot found no path
    # to anything for 300 steps and never moved (failure class never_moved).
    data = np.load(Path(__file__).parent / "data" / "pocket_start_map.npz")
    occ = OccupancyMap(cells=data["cells"], origin=tuple(float(v) for v in data["origin"]),
                       resolution=float(data["resolution"]))
    view, _ = make_map_view(occ)
    start = [3.074, 5.921]
    for goal in ([2.225, 3.325], [1.375, 4.275], [2.975, 4.625]):
        plan = plan_path(view, start, goal, CONFIG, PARAMS)
        assert plan.status == "ok" and math.dist(plan.goal_xy, goal) <= CONFIG.goal_tolerance, (goal, plan.detail)
        assert np.all(hazard_clearance(occ, plan.path[1:]) >= passage_radius(CONFIG, PARAMS) - 1e-9)
        before = plan_path(view, start, goal, dataclasses.replace(CONFIG, fine_fallback_detour_factors=[]), PARAMS)
        assert before.status == "unreachable"  # what it fixes


def test_bounded_whole_map_try_gives_the_whole_map_path(monkeypatch):
    """plan_path answers its whole-map try by a search inside a larger ellipse where that provably
    gives the same path (grid_search._unbounded_search); on random maps whose only way round a wall
    is a long detour (so the whole-map try is reached) the paths equal a true whole-map search's."""
    import systems.control.grid_search as gs

    rng = np.random.default_rng(7)
    used = []
    orig = gs._unbounded_search

    def counted(*a, **k):
        out = orig(*a, **k)
        used.append(out is not None)
        return out
    for _ in range(16):
        cells = np.full((300, 400), FREE, np.uint8)  # 20 m x 15 m
        cells[:, 199:202] = OCCUPIED  # a wall at x = 10 m between start and goal
        gap = int(rng.integers(180, 225))  # one gap 4.5-6.9 m off the straight line: beyond the finite bounds
        cells[gap:gap + 18, 199:202] = FREE
        for _ in range(int(rng.integers(0, 15))):  # clutter
            r, c = int(rng.integers(0, 235)), int(rng.integers(0, 395))
            cells[r:r + 5, c:c + 5] = OCCUPIED
        occ = make_map(cells)
        start = [9.0 - rng.random(), 4.0 + rng.random()]
        goal = [11.0 + rng.random(), 4.0 + rng.random()]
        with monkeypatch.context() as m:
            m.setattr(gs, "_unbounded_search", counted)
            fast = plan_path(make_map_view(occ)[0], start, goal, CONFIG, PARAMS)
        with monkeypatch.context() as m:
            m.setattr(gs, "_unbounded_search", lambda *a, **k: None)
            full = plan_path(make_map_view(occ)[0], start, goal, CONFIG, PARAMS)
        assert (fast.status, fast.detail) == (full.status, full.detail)
        if full.status == "ok":
            assert np.array_equal(fast.path, full.path)
    assert sum(used) >= 3  # the bounded answer was taken, not only the fallback
