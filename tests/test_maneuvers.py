"""Fallback maneuvers of the local planner (issue 14, the ``stuck`` class; systems.control.maneuvers):
a box hemmed in beside a wall, unable to turn towards its path, slides or steps to clearance and goes
on, without ever pushing into the wall; a fallback, once chosen, is held so that its speed builds up."""

import dataclasses
import math

import numpy as np

from systems.control.grid_search import make_map_view
from systems.control.maneuvers import Maneuver, choose_maneuver, maneuver_command
from systems.control.planner_config import LocalPlannerConfig
from systems.types import FREE, OCCUPIED, UNKNOWN
from tests.test_local_planner import PARAMS, box_clearance, closed_loop, make_map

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
