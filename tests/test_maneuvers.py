"""Fallback maneuvers of the local planner (issue 14, the ``stuck`` class; systems.control.maneuvers):
a box hemmed in beside a wall, unable to turn towards its path, slides or steps to clearance and goes
on, without ever pushing into the wall; a fallback, once chosen, is held so that its speed builds up."""

import dataclasses
import math

import numpy as np

from systems.control.grid_search import make_map_view
from systems.control.maneuvers import Maneuver, choose_maneuver, maneuver_command, same_goal
from systems.control.planner_config import LocalPlannerConfig
from systems.types import FREE, OCCUPIED, UNKNOWN
from systems.control.tracking import motion_is_safe, wrap_angle
from systems.control.local_planner import PlannerMemory, local_planner_update
from systems.control.planner_config import NavigationGoal
from tests.test_local_planner import DT, PARAMS, KinematicBase, box_clearance, closed_loop, make_map

CONFIG = LocalPlannerConfig()
HL, HW = 0.5 * PARAMS.footprint.length, 0.5 * PARAMS.footprint.width
BOX = (HL, HW, CONFIG.box_safety_margin)
WALL_Y = 3.0  # wall face (cells from y = 3.0 up)


def walled_map(unknown_south_east=False):
    cells = np.full((80, 120), FREE, np.uint8)  # 6 m x 4 m
    cells[60:, :] = OCCUPIED
    if unknown_south_east:
        cells[:50, 64:] = UNKNOWN
    return make_map(cells)


def hemmed_pose():
    """Diagonal to the wall (yaw 30 deg), the box 0.02 m inside its margin: it can neither turn
    in place (the turning disc needs 0.383 + 0.06 m) nor walk on towards the wall."""
    occ = walled_map()
    yaw = math.radians(30.0)
    reach = HL * math.sin(yaw) + HW * math.cos(yaw)  # the box's extent towards the wall
    y = WALL_Y - (0.05 / math.sqrt(2) - 0.025) - reach - CONFIG.box_safety_margin + 0.02
    return occ, np.array([3.0, y, yaw])


def test_hemmed_in_box_leaves_beside_the_wall_and_reaches_a_goal_behind_it():
    occ, start = hemmed_pose()
    goal = (1.0, 0.8)
    commands, poses, statuses, base = closed_loop(occ, start, goal, 400)
    assert np.hypot(*(base.pose[:2] - goal)) < 0.25, f"ended at {base.pose}"
    c0 = box_clearance(occ, start[None])[0]
    clear = box_clearance(occ, poses)
    assert clear.min() >= min(c0, CONFIG.box_safety_margin) - 0.02
    kinds = {s.detail for s in statuses}
    assert kinds & {"slide", "escape"}, kinds
    assert sum(statuses[-1].maneuvers.values()) >= 1
    assert np.all(np.isfinite(commands))


def test_without_maneuvers_the_same_robot_does_not_get_there():
    occ, start = hemmed_pose()
    cfg = dataclasses.replace(CONFIG, slide_fallback=False)
    _, _, _, base = closed_loop(occ, start, (1.0, 0.8), 400, config=cfg)
    assert np.hypot(*(base.pose[:2] - (1.0, 0.8))) > 1.0  # the failure this module fixes


def test_escape_gains_clearance_and_prefers_seen_floor():
    occ = walled_map(unknown_south_east=True)
    view, _ = make_map_view(occ)
    pose = np.array([3.2, WALL_Y - 0.22, 0.0])  # along the wall, its side inside the margin
    la = np.array([3.4, WALL_Y + 0.5])  # beyond the wall: no slide towards it
    m = choose_maneuver(view, pose, la, 0.0, None, CONFIG, PARAMS, BOX)
    assert m is not None and m.kind == "escape"
    end = np.array(m.point)
    assert np.hypot(*(end - pose[:2])) <= CONFIG.escape_distance + 1e-9
    assert WALL_Y - end[1] > 0.22 + 0.1  # farther from the wall
    assert end[0] < 3.2 + 0.05  # towards the seen (FREE) side, not into the unknown south-east


def test_no_maneuver_when_nothing_moves():
    cells = np.full((40, 40), OCCUPIED, np.uint8)
    cells[17:23, 14:26] = FREE  # a pocket the box fills
    occ = make_map(cells)
    view, _ = make_map_view(occ)
    assert choose_maneuver(view, np.array([1.0, 1.0, 0.0]), np.array([1.5, 1.0]), 0.0, None, CONFIG, PARAMS, BOX) is None


def test_a_held_slide_builds_up_speed():
    occ = walled_map()
    view, _ = make_map_view(occ)
    pose = np.array([3.0, 1.5, 0.0])
    m = Maneuver(kind="slide", until=10.0, goal_key=None, point=(3.0, 0.5))  # 1 m to the right
    v, a = np.zeros(3), np.zeros(3)
    speeds = []
    for _ in range(20):
        v, a = maneuver_command(m, view, pose, v, a, CONFIG, PARAMS, BOX)
        speeds.append(np.hypot(*v[:2]))
        assert abs(v[2]) < 1e-9 and v[1] < 0  # sideways, no turn
    assert speeds[-1] > 0.1 and np.all(np.diff(speeds) >= -1e-9)
    assert maneuver_command(m, view, np.array([3.0, 0.51, 0.0]), v, a, CONFIG, PARAMS, BOX) is None  # arrived


def corridor_pose():
    """Nose-first (yaw 150 deg) in a corridor as wide as the box at that yaw plus 8 cm (y in
    [0.6, 1.3]); behind the robot (x >= 1.75) the corridor narrows to y in [0.65, 1.25], where the box
    fits only lined up with it. The look-ahead is behind, to the east (calibration occlusion 5080)."""
    cells = np.full((40, 80), OCCUPIED, np.uint8)  # 4 m x 2 m
    cells[12:26, 10:35] = FREE  # y 0.6 .. 1.3, x 0.5 .. 1.75
    cells[13:25, 35:75] = FREE  # y 0.65 .. 1.25, x 1.75 .. 3.75
    return make_map(cells), np.array([1.38, 0.95, math.radians(150.0)]), np.array([3.3, 0.95])


def test_a_box_nose_first_in_a_corridor_turns_away_from_its_look_ahead_to_back_out():
    occ, pose, la = corridor_pose()
    view, _ = make_map_view(occ)
    m = choose_maneuver(view, pose, la, 0.0, None, CONFIG, PARAMS, BOX)
    assert m is not None and m.kind == "reverse_turn"
    assert abs(abs(m.yaw) - math.pi) < 1e-6  # the look-ahead's bearing (0) + 180 deg
    v, _ = maneuver_command(m, view, pose, np.zeros(3), np.zeros(3), CONFIG, PARAMS, BOX)
    assert v[2] > 0 and np.allclose(v[:2], 0.0)  # the short way, anticlockwise, in place
    # Started from the tracker's creep the other way (below stall_yaw_rate): it turns at once, from
    # rest, instead of braking the creep first (which the safety filter refuses, calibration 5024).
    v, _ = maneuver_command(m, view, pose, np.array([0.0, 0.0, -0.04]), np.array([0.0, 0.0, -0.5]), CONFIG, PARAMS, BOX)
    assert v[2] > 0
    off = dataclasses.replace(CONFIG, reverse_turn_enabled=False, retreat_enabled=False)
    assert choose_maneuver(view, pose, la, 0.0, None, off, PARAMS, BOX) is None  # the stuck state it fixes
    # Held: the box turns in place to the reverse heading, then walks backwards to the look-ahead
    # (into the narrow part) without turning again; every tick's command is safe.
    base, ref_v, ref_a, poses = KinematicBase(pose.copy()), np.zeros(3), np.zeros(3), []
    for _ in range(600):
        out = maneuver_command(m, view, base.pose, ref_v, ref_a, CONFIG, PARAMS, BOX)
        if out is None or base.pose[0] > 2.6:  # well inside the narrow part
            break
        ref_v, ref_a = out
        assert motion_is_safe(view, base.pose, ref_v, CONFIG.safety_horizon, PARAMS.planning_radius, BOX)
        base.step(ref_v)
        poses.append(base.pose.copy())
    poses = np.array(poses)
    turned = np.abs([wrap_angle(y - math.pi) for y in poses[:, 2]]) < CONFIG.reverse_turn_tolerance
    first = int(np.argmax(turned))
    assert turned.any() and np.hypot(*(poses[first, :2] - pose[:2])) < 0.02  # the turn, in place
    assert turned[first:].all()  # no turning back
    assert base.pose[0] > 2.5 and np.all(box_clearance(occ, poses) >= -1e-9)


def test_retreat_backs_along_a_corridor_that_gains_no_clearance_towards_seen_floor():
    # Lined up in a corridor where the box's sides lie inside its margin on both sides: no direction
    # gains clearance, so no escape; the retreat walks a full escape_distance along the corridor,
    # towards the seen (FREE) end, not the unseen one.
    cells = np.full((40, 80), OCCUPIED, np.uint8)  # 4 m x 2 m
    cells[16:24, 10:70] = FREE  # y 0.8 .. 1.2: the box's sides 4.5 cm from the walls, x 0.5 .. 3.5
    cells[16:24, 45:70] = UNKNOWN  # the east half unseen
    occ = make_map(cells)
    view, _ = make_map_view(occ)
    pose = np.array([2.0, 1.0, 0.0])
    m = choose_maneuver(view, pose, None, 0.0, None, CONFIG, PARAMS, BOX)
    assert m is not None and m.kind == "retreat"
    end = np.array(m.point)
    assert abs(np.hypot(*(end - pose[:2])) - CONFIG.escape_distance) < 1e-6 and end[0] < pose[0]
    off = dataclasses.replace(CONFIG, retreat_enabled=False)
    assert choose_maneuver(view, pose, None, 0.0, None, off, PARAMS, BOX) is None


def test_a_goal_reissued_at_each_decision_does_not_end_a_held_maneuver():
    """The navigator re-issues its goal every decision (0.5 s) with a new timestamp; a held maneuver
    must end only when the goal point moves (calibration 5108: a reverse turn ended half-way at each
    re-issue, the plain tracker turned the box back, and it stood frozen for 180 steps)."""
    assert same_goal((1.0, 3.3, 0.95), (7.5, 3.3, 0.95)) and not same_goal((1.0, 3.3, 0.95), (1.0, 3.3, 1.0))
    assert not same_goal(None, (1.0, 3.3, 0.95))
    occ, start = hemmed_pose()
    base, memory = KinematicBase(start), PlannerMemory()
    goal = NavigationGoal(xy=np.array([1.0, 0.8]), timestamp=0.0)

    def tick(k, g):
        return local_planner_update(memory, occupancy=occ, pose=base.pose.copy(), base_velocity=base.v.copy(),
                                    goal=g, time=k * DT, config=CONFIG, params=PARAMS)
    for k in range(200):
        memory = tick(k, goal)
        if memory.maneuver is not None:
            break
        base.step(memory.command)
    assert memory.maneuver is not None
    held, k = memory.maneuver, k + 1
    base.step(memory.command)
    again = tick(k, dataclasses.replace(goal, timestamp=k * DT))  # the same point, re-issued
    assert again.maneuver == held and again.status.detail == held.kind
    moved = tick(k, NavigationGoal(xy=np.array([1.0, 1.0]), timestamp=k * DT))  # a new point ends it
    assert moved.maneuver is None or moved.maneuver.goal_key[1:] == (1.0, 1.0)
