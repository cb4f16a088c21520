"""Narrow passages (issue 14): gaps narrower than the 0.383 m turning disc plus margins but wide
enough for the 0.70 x 0.31 m box moving lengthwise are planned through, driven through with the
oriented-box safety filter, and connect the value map's reachable set; a turn that would sweep the
box into a wall is refused. Geometry is checked against hand-computed values."""

import dataclasses
import math

import numpy as np
import pytest

from models.go2.params import Footprint, load_go2_params
from systems.control.grid_search import box_footprint_ok, make_map_view, plan_path
from systems.control.planner_config import LocalPlannerConfig, passage_radius
from systems.control.tracking import motion_is_safe
from systems.decision.navigator_system import compute_value_map
from systems.decision.value_map import ValueMapParams
from systems.types import FREE, OCCUPIED, OccupancyMap
from tests.test_local_planner import box_clearance, closed_loop

PARAMS = load_go2_params()
CONFIG = LocalPlannerConfig()
DISC = dataclasses.replace(CONFIG, passage_heading_tolerance_deg=None)
RES = 0.05
HL, HW = 0.5 * PARAMS.footprint.length, 0.5 * PARAMS.footprint.width


def make_map(cells):
    return OccupancyMap(origin=(0.0, 0.0), resolution=RES, cells=np.asarray(cells, np.uint8), timestamp=0.0)


def gap_map(gap_m: float):
    """6 m x 4 m of FREE with a 0.1 m wall at x = 3.0 .. 3.1 and a centred gap of ``gap_m``."""
    cells = np.full((80, 120), FREE, np.uint8)
    cells[:, 60:62] = OCCUPIED
    n = int(round(gap_m / RES))
    r0 = 40 - n // 2
    cells[r0:r0 + n, 60:62] = FREE
    return make_map(cells)


def test_half_extent_across_by_hand():
    fp = Footprint()
    assert fp.half_extent_across(0.0) == pytest.approx(0.155)
    assert fp.half_extent_across(math.radians(25)) == pytest.approx(0.5 * (0.70 * math.sin(math.radians(25)) + 0.31 * math.cos(math.radians(25))))
    assert fp.half_extent_across(math.radians(25)) == pytest.approx(0.2883, abs=1e-4)
    assert fp.half_extent_across(math.radians(20)) == pytest.approx(0.2654, abs=1e-4)
    assert fp.half_extent_across(math.pi / 2) == pytest.approx(0.35)
    assert fp.half_extent_across(math.radians(66)) <= fp.circumscribed_radius + 1e-12
    assert CONFIG.passage_heading_tolerance_deg == 20.0
    assert passage_radius(CONFIG, PARAMS) == pytest.approx(0.2654, abs=1e-4)
    assert passage_radius(DISC, PARAMS) == pytest.approx(PARAMS.planning_radius)


def test_box_footprint_by_hand():
    cells = np.full((60, 60), FREE, np.uint8)
    cells[:, 40:] = OCCUPIED  # wall face at x = 2.0
    view, _ = make_map_view(make_map(cells))
    # Cell discs reach res / sqrt(2) = 0.0354 m beyond the cell centres (x = 2.025): the nearest
    # disc's edge is at 1.9896 m.
    edge = 2.025 - RES / math.sqrt(2)
    ok = box_footprint_ok(view, np.array([[1.0, 1.5, 0.0], [edge - HL - 0.011, 1.5, 0.0], [edge - HL - 0.009, 1.5, 0.0]]), HL, HW, 0.01)
    assert ok.tolist() == [True, True, False]
    # Sideways to the wall the box reaches only its half width.
    ok = box_footprint_ok(view, np.array([[1.0, 1.5, 0.0], [edge - HW - 0.011, 1.5, math.pi / 2], [edge - HW - 0.009, 1.5, math.pi / 2]]), HL, HW, 0.01)
    assert ok.tolist() == [True, True, False]


def test_box_safety_filter_refuses_a_turn_into_a_wall_and_allows_it_where_the_disc_fits():
    cells = np.full((60, 60), FREE, np.uint8)
    cells[:, 40:] = OCCUPIED  # wall face at x = 2.0
    view, _ = make_map_view(make_map(cells))
    box = (HL, HW, CONFIG.box_safety_margin)
    side_on = np.array([2.0 - 0.25, 1.5, math.pi / 2])  # parallel to the wall, 0.095 m from it
    assert motion_is_safe(view, side_on, np.array([0.3, 0.0, 0.0]), 0.5, PARAMS.planning_radius, box)  # along the wall
    assert not motion_is_safe(view, side_on, np.array([0.0, 0.0, 1.0]), 0.5, PARAMS.planning_radius, box)  # turn: the nose hits
    assert motion_is_safe(view, side_on, np.array([0.0, 0.0, 1.0]), 0.5, PARAMS.planning_radius, None)  # the disc rule never checked turns
    roomy = np.array([2.0 - 0.45, 1.5, math.pi / 2])
    assert motion_is_safe(view, roomy, np.array([0.0, 0.0, 1.0]), 0.5, PARAMS.planning_radius, box)
    # Backing away from a wall the box already touches is allowed, pushing in is not.
    touching = np.array([2.0 - HL - 0.01, 1.5, 0.0])
    assert motion_is_safe(view, touching, np.array([-0.2, 0.0, 0.0]), 0.5, PARAMS.planning_radius, box)
    assert not motion_is_safe(view, touching, np.array([0.2, 0.0, 0.0]), 0.5, PARAMS.planning_radius, box)


@pytest.mark.parametrize("gap", [0.75, 0.80])
def test_planner_passes_a_gap_the_turning_disc_cannot(gap):
    occ = gap_map(gap)
    view, _ = make_map_view(occ)
    start, goal = [1.2, 2.0], [4.8, 2.0]
    disc = plan_path(view, start, goal, DISC, PARAMS)
    assert disc.status == "unreachable" or math.dist(disc.goal_xy, goal) > 1.0  # what it fixes
    plan = plan_path(view, start, goal, CONFIG, PARAMS)
    assert plan.status == "ok" and math.dist(plan.goal_xy, goal) <= CONFIG.goal_tolerance
    # The path crosses the wall's line inside the gap, at the passage radius from both sides.
    dense = np.vstack([np.linspace(a, b, 200) for a, b in zip(plan.path[:-1], plan.path[1:])])
    at_wall = dense[np.abs(dense[:, 0] - 3.05) < 0.06]
    assert np.all(np.abs(at_wall[:, 1] - 2.0) <= 0.5 * gap - passage_radius(CONFIG, PARAMS) + 1e-6)


def test_closed_loop_drives_through_a_gap_without_touching_it():
    occ = gap_map(0.75)
    commands, poses, statuses, base = closed_loop(occ, [1.2, 2.6, 0.0], [4.8, 1.6], 1200)
    assert statuses[-1].status == "reached"
    assert poses[-1][0] > 4.4
    assert np.all(np.isfinite(commands))
    assert box_clearance(occ, poses[::2]).min() > 0.0  # the box never overlapped the wall


def test_value_map_reaches_a_room_behind_a_passage():
    occ = gap_map(0.75)
    from pydrake.math import RigidTransform
    X_WB = RigidTransform([1.2, 2.0, 0.0])
    full = 0.468
    p = ValueMapParams(robot_radius=full, passage_radius=None)
    base = compute_value_map(occ=occ, X_WB=X_WB, frontiers=[], g_obs=None, history_xy=np.zeros((0, 2)),
                             rel_by_label=np.zeros(1), params=p)
    assert not base.reachable[:, 70:].any()  # the far room is cut off at the turning clearance
    vm = compute_value_map(occ=occ, X_WB=X_WB, frontiers=[], g_obs=None, history_xy=np.zeros((0, 2)),
                           rel_by_label=np.zeros(1), params=dataclasses.replace(p, passage_radius=0.373))
    assert vm.reachable[:, 70:].any()
    # Every reachable cell still has the turning clearance (a goal there lets the robot turn).
    assert not (vm.reachable & ~base.reachable)[:, :58].any()
    occ_c = np.argwhere(occ.cells == OCCUPIED)
    for r, c in np.argwhere(vm.reachable)[::7]:
        assert np.hypot(*(occ_c - (r, c)).T).min() * RES > full - 0.02  # cv2 DIST_L2 mask 5 is approximate


def test_a_target_beside_furniture_is_approached_through_passage_cells():
    """A target goal may stand where the box fits but cannot turn (ValueMapOutput.reachable_passage):
    beside a cabinet, the turning clearance keeps every reachable cell beyond the goal radius."""
    from pydrake.math import RigidTransform

    from systems.decision.waypoint_selector import SelectorParams, SelectorState, select_waypoint
    cells = np.full((80, 120), FREE, np.uint8)
    cells[:, 0:2] = OCCUPIED  # wall at x < 0.1
    cells[20:60, 18:48] = OCCUPIED  # a cabinet x in [0.9, 2.4), y in [1.0, 3.0): a 0.8 m corridor
    occ = make_map(cells)
    tp = np.array([[0.3, 2.0], [0.35, 2.05]])  # a low target in the corridor, 1 m from either end ...
    p = ValueMapParams(robot_radius=0.468, passage_radius=0.373)
    vm = compute_value_map(occ=occ, X_WB=RigidTransform([4.0, 3.5, 0.0]), frontiers=[], g_obs=None,
                           history_xy=np.zeros((0, 2)), rel_by_label=np.zeros(1), params=p)
    assert vm.reachable_passage is not None and not (vm.reachable & ~vm.reachable_passage).any()
    sel = SelectorParams(target_goal_radius=0.6, approach_points=False, target_approach_radius=3.0)
    args = dict(candidates_xy=np.array([[4.0, 1.0]]), m_bar=np.array([0.1]), m_fa=None, robot_xy=np.array([4.0, 3.5]),
                target_points_xy=tp, reachable=vm.reachable, occ=occ, params=sel)
    _, turn_only = select_waypoint(SelectorState(), **args)
    _, passage = select_waypoint(SelectorState(), **args, target_reachable=vm.reachable_passage)
    d = lambda g: np.linalg.norm(tp - g, axis=1).min()  # noqa: E731
    assert turn_only.goal_kind == "closest" and d(turn_only.goal_xy) > 0.6  # ... too tight to turn beside
    assert passage.goal_kind == "target" and d(passage.goal_xy) <= 0.6 + 1e-9
    r, c = occ.world_to_cell(passage.goal_xy)
    assert not vm.reachable[r, c]  # a passage cell: the robot stands there lengthwise


def test_turns_in_place_only_where_the_box_can_turn():
    """The planner reports whether the box can turn at its pose; the navigator's look-around (which
    bypasses the planner's safety filter) only turns there."""
    from systems.control.local_planner import PlannerMemory, PlannerStatus, local_planner_update
    from systems.control.planner_config import NavigationGoal
    from systems.decision.navigator_system import NavigatorParams, NavigatorState, navigator_step
    from tests.test_progress import _navigator_inputs

    occ = gap_map(0.75)
    status = {}
    for name, xy in (("open", [1.5, 2.0]), ("in_gap", [3.05, 2.0])):
        mem = local_planner_update(PlannerMemory(), occupancy=occ, pose=np.array([*xy, 0.0]), base_velocity=np.zeros(3),
                                   goal=NavigationGoal(xy=np.array([4.8, 2.0]), timestamp=0.0), time=0.0,
                                   config=CONFIG, params=PARAMS)
        status[name] = mem.status
    assert status["open"].turn_clear and not status["in_gap"].turn_clear
    vm = _navigator_inputs()
    params = NavigatorParams(initial_spin_decisions=3)
    for clear, expect in ((True, True), (False, False)):
        st, _, spin = navigator_step(NavigatorState(), vm=vm, favm=None, detections=[], params=params, time=0.0,
                                     planner=PlannerStatus(status="idle", turn_clear=clear))
        assert spin is expect


def test_a_box_within_its_margin_of_a_wall_may_slide_along_it_and_back_out_not_push_in():
    cells = np.full((60, 80), FREE, np.uint8)
    cells[:, 40:] = OCCUPIED  # wall face at x = 2.0
    view, _ = make_map_view(make_map(cells))
    m = CONFIG.box_safety_margin
    edge = 2.025 - RES / math.sqrt(2)
    pose = np.array([edge - HW - 0.5 * m, 1.5, math.pi / 2])  # side-on, half the margin from the wall
    box = (HL, HW, m)
    r = PARAMS.planning_radius
    assert motion_is_safe(view, pose, np.array([0.2, 0.0, 0.0]), 0.5, r, box)  # along the wall (body x = world y)
    assert motion_is_safe(view, pose, np.array([0.0, 0.1, 0.0]), 0.5, r, box)  # away (body +y = world -x)
    assert not motion_is_safe(view, pose, np.array([0.0, -0.05, 0.0]), 0.5, r, box)  # into the wall
    assert not motion_is_safe(view, pose, np.array([0.0, 0.0, 0.5]), 0.5, r, box)  # turning sweeps the nose in
