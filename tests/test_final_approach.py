"""Final approach to a seen target (issue 14 v7): tight planner goals, a settled reached test in the
progress monitor, and STOP votes confirmed within the relaxed distance while the robot brakes."""

import math

import numpy as np

from systems.control.grid_search import make_map_view, plan_path
from systems.control.local_planner import PlannerMemory, local_planner_update
from systems.control.planner_config import LocalPlannerConfig, NavigationGoal, passage_radius
from systems.decision.progress import ProgressParams, ProgressState, update_progress
from systems.decision.waypoint_selector import SelectorParams, SelectorState, select_waypoint
from systems.types import FREE, OccupancyMap
from tests.test_passage import CONFIG, PARAMS, gap_map


def test_a_tight_goal_beside_a_passage_snaps_into_it_not_to_the_nearest_turnable_cell():
    occ = gap_map(0.8)  # wall at x = 3.0 .. 3.1, 0.8 m gap centred on y = 2.0
    view, _ = make_map_view(occ)
    band = 0.4 - passage_radius(CONFIG, PARAMS)  # the passable half-width of the gap
    goal = np.array([3.05, 2.0 + band + 0.1])  # in the gap's inflation, beside its passable band
    loose = plan_path(view, [1.2, 2.0], goal, CONFIG, PARAMS)
    tight = plan_path(view, [1.2, 2.0], goal, CONFIG, PARAMS, tight=True)
    assert loose.status == tight.status == "ok"
    assert tight.detail == "goal_snapped"
    # The box cannot turn in the gap: the default snaps out of it, a final approach does not.
    assert math.dist(loose.goal_xy, goal) > 0.4
    assert math.dist(tight.goal_xy, goal) <= 0.25  # a coarse (0.1 m) cell of the gap's band
    assert abs(tight.goal_xy[0] - 3.05) <= 0.1 + 1e-9 and abs(tight.goal_xy[1] - 2.0) <= band + 0.05


def test_a_tight_goal_is_reached_only_within_the_final_tolerance():
    occ = OccupancyMap(origin=(0.0, 0.0), resolution=0.05, cells=np.full((60, 100), FREE, np.uint8), timestamp=0.0)
    pose = np.array([2.0, 1.5, 0.0])
    goal_xy = pose[:2] + [0.12, 0.0]  # inside goal_tolerance 0.2, outside final_goal_tolerance 0.05
    status = {}
    for tight in (False, True):
        m = local_planner_update(PlannerMemory(), occupancy=occ, pose=pose, base_velocity=np.zeros(3),
                                 goal=NavigationGoal(xy=goal_xy, timestamp=0.0, tight=tight), time=0.0,
                                 config=LocalPlannerConfig(), params=PARAMS)
        status[tight] = m.status.status
    assert status == {False: "reached", True: "tracking"}


def test_a_target_goal_is_blacklisted_only_once_the_robot_has_settled_there():
    p = ProgressParams()
    goal = np.array([0.5, 0.0])

    def run(steps, status):
        st = ProgressState()
        for x in steps:
            st, _ = update_progress(st, robot_xy=np.array([x, 0.0]), goal_xy=goal, goal_kind="closest",
                                    planner_status=status, params=p)
        return st

    # Driving (0.1 m per decision), then creeping (1 cm) into a tight spot, within reached_radius,
    # the planner still tracking: no verdict (the no-progress rule has the last word there).
    assert run([0.0, 0.1, 0.2, 0.3, 0.31, 0.32], "tracking").blacklisted == 0
    # Settled (moved < settle_m) with the planner no longer tracking, or the planner's "reached"
    # (a final-approach goal: within final_goal_tolerance): blacklisted as reached without STOP.
    for status, xs in (("blocked", [0.2, 0.3, 0.3 + 0.5 * p.settle_m]), ("reached", [0.44, 0.46])):
        st = run(xs, status)
        assert st.blacklisted == 1 and st.blacklist[-1].reason == "reached_no_stop", status
    assert run([0.2, 0.3, 0.3 + 2 * p.settle_m], "blocked").blacklisted == 0  # still moving


def _decide(robot_x, stop_pending, params=SelectorParams()):
    occ = OccupancyMap(origin=(0.0, 0.0), resolution=0.05, cells=np.full((40, 40), FREE, np.uint8), timestamp=0.0)
    target = np.array([[0.0, 1.0], [0.0, 1.1]])  # observed target points
    st, d = select_waypoint(SelectorState(), candidates_xy=np.zeros((0, 2)), m_bar=np.zeros(0), m_fa=None,
                            robot_xy=np.array([robot_x, 1.0]), target_points_xy=target,
                            reachable=np.zeros((40, 40), bool), occ=occ, params=params, stop_pending=stop_pending)
    return d


def test_a_stop_vote_is_confirmed_within_the_relaxed_distance_and_not_beyond():
    p = SelectorParams()
    assert p.stop_distance < 0.97 < p.stop_confirm_distance < 0.99
    assert not _decide(0.97, stop_pending=False).stop  # a first vote needs stop_distance
    assert _decide(p.stop_distance - 0.01, stop_pending=False).stop
    assert _decide(0.97, stop_pending=True).stop  # drifted while braking: still confirmed
    assert not _decide(0.99, stop_pending=True).stop  # beyond 0.98: never outside the success region
