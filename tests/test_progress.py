"""Progress monitor (issue 14): blacklists, dwelling, recovery; approach points on every side."""

import dataclasses

import numpy as np
import pytest

from systems.decision.progress import ProgressParams, ProgressState, blacklist_mask, update_progress
from systems.decision.waypoint_selector import SelectorParams, SelectorState, approach_cells, select_waypoint
from systems.types import FREE, OCCUPIED, UNKNOWN, OccupancyMap

P = ProgressParams()


def _run(n, *, robot=lambda k: (0.0, 0.0), goal=(3.0, 0.0), kind="explore", planner="tracking", state=None,
         params=P):
    st = state or ProgressState()
    verdicts = []
    for k in range(n):
        st, v = update_progress(st, robot_xy=np.array(robot(k)), goal_xy=None if goal is None else np.array(goal),
                                goal_kind=kind, planner_status=planner, params=params)
        verdicts.append(v)
    return st, verdicts


def test_a_goal_that_is_approached_is_never_blacklisted():
    st, vs = _run(60, robot=lambda k: (0.05 * k, 0.0), goal=(10.0, 0.0))
    assert st.blacklisted == 0 and st.recoveries == 0
    assert not any(v.spin or v.backoff_xy is not None for v in vs)


def test_no_progress_blacklists_the_goal_after_stall_decisions():
    st, _ = _run(P.stall_decisions - 1)
    assert st.blacklisted == 0
    st, _ = _run(1, state=st)
    assert st.blacklisted == 1 and st.blacklist[-1].reason == "no_progress" and st.blacklist[-1].kind == "explore"
    m = blacklist_mask(st, np.array([[3.0, 0.0], [3.0 + P.blacklist_radius - 0.01, 0.0], [4.0, 0.0]]), "explore",
                       P.blacklist_radius)
    assert m.tolist() == [True, True, False]
    assert not blacklist_mask(st, np.array([[3.0, 0.0]]), "target", P.blacklist_radius).any()


def test_unreachable_and_blocked_blacklist_sooner():
    st, _ = _run(P.unreachable_decisions, planner="unreachable")
    assert st.blacklisted == 1 and st.blacklist[-1].reason == "unreachable"
    st, _ = _run(P.blocked_decisions, planner="blocked", robot=lambda k: (0.0, 0.0))
    assert st.blacklist[-1].reason in ("blocked", "no_progress")


def test_a_reached_target_goal_without_stop_is_blacklisted_as_a_target_goal():
    st, _ = _run(2, goal=(0.1, 0.0), kind="target", planner="reached")
    assert st.blacklisted == 1 and st.blacklist[-1].kind == "target" and st.blacklist[-1].reason == "reached_no_stop"
    st, _ = _run(2, goal=(0.1, 0.0), kind="explore", planner="reached")
    assert st.blacklisted == 0  # exploration goals reached are the navigator's reached_goals


def test_second_stall_in_place_starts_a_recovery_turn_then_back_off():
    # The robot walked from (-2, 0) to (0, 0) (its trail), then stalls twice there.
    st, _ = _run(11, robot=lambda k: (-2.0 + 0.2 * k, 0.0), goal=(0.0, 0.0), kind="none")
    st, _ = _run(P.unreachable_decisions, planner="unreachable", state=st)
    assert st.recoveries == 0
    st, _ = _run(P.unreachable_decisions, goal=(0.0, 3.0), planner="unreachable", state=st)
    assert st.recoveries == 1
    st, vs = _run(P.recovery_spin_decisions + 2, goal=None, kind="none", state=st)
    assert all(v.spin for v in vs[:P.recovery_spin_decisions])
    back = vs[P.recovery_spin_decisions].backoff_xy
    assert back is not None and np.hypot(*back) >= P.backoff_distance_m and back[1] == 0.0


def test_recovery_without_turning_when_the_start_is_blocked():
    st, _ = _run(11, robot=lambda k: (-2.0 + 0.2 * k, 0.0), goal=None, kind="none")
    st = ProgressState(trail=st.trail)
    for g in ((0.0, 3.0), (3.0, 0.0)):
        for _ in range(P.unreachable_decisions):
            st, v = update_progress(st, robot_xy=np.zeros(2), goal_xy=np.array(g), goal_kind="explore",
                                    planner_status="unreachable", can_turn=False, params=P)
    assert st.recoveries == 1 and st.recovery_spin == 0
    st, v = update_progress(st, robot_xy=np.zeros(2), goal_xy=None, goal_kind="recovery", params=P)
    assert not v.spin and v.backoff_xy is not None


def test_dwelling_between_two_goals_blacklists_both_and_recovers():
    # Ping-pong: the goal alternates every 5 decisions (no single goal is held long enough to
    # stall), the robot shuffles within 0.3 m.
    params = ProgressParams(stall_decisions=1000)
    st = ProgressState()
    spun = False
    for k in range(P.dwell_decisions):
        g = (1.5, 0.0) if (k // 5) % 2 == 0 else (-1.5, 0.0)
        st, v = update_progress(st, robot_xy=np.array([0.3 * ((k // 5) % 2), 0.0]), goal_xy=np.array(g),
                                goal_kind="explore", planner_status="tracking", params=params)
        spun |= v.spin
    assert spun and st.dwells == 1 and st.recoveries == 1
    assert {e.xy for e in st.blacklist} == {(1.5, 0.0), (-1.5, 0.0)}


def test_disabled_or_stopped_monitor_does_nothing():
    st, _ = _run(100, params=ProgressParams(enabled=False))
    assert st == ProgressState()
    s2, v = update_progress(ProgressState(), robot_xy=np.zeros(2), goal_xy=np.ones(2), goal_kind="explore",
                            stopped=True, params=P)
    assert s2 == ProgressState() and not v.spin
    s3, v = update_progress(ProgressState(), robot_xy=np.array([np.nan, 0.0]), goal_xy=np.ones(2),
                            goal_kind="explore", params=P)
    assert s3 == ProgressState()


def _wall_scene():
    """x in [0, 5), y in [0, 5); observed free x < 2.5; a wall at x = 2.5 with the target just
    behind it at x = 2.8; unknown beyond."""
    n = 100
    occ = OccupancyMap(origin=(0.0, 0.0), resolution=0.05, cells=np.full((n, n), UNKNOWN, np.uint8),
                       explored=np.zeros((n, n), bool))
    occ.cells[:, :50] = FREE
    occ.cells[20:80, 50:52] = OCCUPIED  # wall y in [1, 4)
    tp = np.array([[2.8, 2.5], [2.9, 2.5], [2.85, 2.6]])
    return occ, tp


def test_approach_points_lie_around_the_target_clear_of_obstacles_and_outside_the_hull():
    occ, tp = _wall_scene()
    pts = approach_cells(occ, tp, radius=0.6, clearance=0.35, robot_xy=np.array([1.0, 2.5]))
    assert len(pts) > 0
    d_tp = np.sqrt(((pts[:, None] - tp[None]) ** 2).sum(-1)).min(1)
    assert np.all(d_tp <= 0.6 + 1e-9)
    # Clear of the wall by the clearance: none on the near side (x < 2.5 is within 0.35 of it) ...
    assert np.all(pts[:, 0] > 2.55 + 0.35 - 0.05)
    # ... all of them in unknown space behind the wall, nearest to the robot first.
    r, c = occ.world_to_cell(pts)
    assert np.all(occ.cells[r, c] == UNKNOWN)
    dr = np.linalg.norm(pts - [1.0, 2.5], axis=1)
    assert np.all(np.diff(dr) >= -1e-9)
    # Excluded points are not offered again.
    pts2 = approach_cells(occ, tp, 0.6, 0.35, np.array([1.0, 2.5]), excluded_xy=pts[:1], excluded_radius=0.4)
    assert len(pts2) < len(pts) and np.all(np.linalg.norm(pts2 - pts[0], axis=1) > 0.4 - 1e-9)


def test_seen_but_unreachable_target_gets_an_approach_point_on_its_far_side_not_the_near_wall():
    occ, tp = _wall_scene()
    reach = occ.cells == FREE
    reach[:, 40:] = False  # reachable observed free space keeps 0.5 m from the wall
    robot = np.array([1.5, 2.5])
    cand = np.array([[1.5, 1.0], [1.5, 4.0]])
    sel, dec = select_waypoint(SelectorState(), candidates_xy=cand, m_bar=np.array([0.2, 0.1]), m_fa=None,
                               robot_xy=robot, target_points_xy=tp, reachable=reach, occ=occ,
                               params=SelectorParams(target_goal_radius=0.6, approach_clearance=0.35))
    assert not dec.stop and dec.goal_kind == "approach" and dec.goal_xy[0] > 2.8
    # Every approach point blacklisted: the nearest reachable point (the old hold), then, with that
    # blacklisted too, exploration towards the target.
    every = approach_cells(occ, tp, 0.6, 0.35, robot)
    sel, dec = select_waypoint(SelectorState(), candidates_xy=cand, m_bar=np.array([0.2, 0.1]), m_fa=None,
                               robot_xy=robot, target_points_xy=tp, reachable=reach, occ=occ,
                               params=SelectorParams(target_goal_radius=0.6, approach_clearance=0.35,
                                                     target_approach_radius=3.0),
                               target_excluded_xy=every)
    assert dec.goal_kind == "closest" and dec.goal_xy[0] < 2.0
    # That reached without STOP too (closest_exhausted): explore towards the target, preferring
    # the frontier candidate nearest to it over nearer lattice points.
    cand = np.array([[1.5, 2.4], [1.5, 0.5], [1.9, 4.0]])
    sel, dec = select_waypoint(SelectorState(), candidates_xy=cand, m_bar=np.array([0.9, 0.1, 0.0]), m_fa=None,
                               robot_xy=robot, target_points_xy=tp, reachable=reach, occ=occ,
                               params=SelectorParams(target_goal_radius=0.6, approach_clearance=0.35),
                               target_excluded_xy=every, closest_exhausted=True,
                               is_frontier=np.array([False, True, True]))
    assert dec.goal_kind == "explore" and "towards" in dec.reason
    assert np.allclose(dec.goal_xy, [1.9, 4.0])


# --- the monitor inside the navigator's decision (navigator_step), for every policy ---------------

def _navigator_inputs():
    from pydrake.math import RigidTransform

    from systems.decision.navigator_system import compute_value_map
    from systems.decision.value_map import ValueMapParams
    from systems.perception.frontiers import Frontier

    n = 100
    occ = OccupancyMap(origin=(-2.0, -2.0), resolution=0.1, cells=np.zeros((n, n), np.uint8),
                       explored=np.zeros((n, n), bool))
    c = occ.cell_to_world(*np.mgrid[0:n, 0:n])
    occ.cells[(c[..., 0] >= 0) & (c[..., 0] <= 6) & (c[..., 1] >= 0) & (c[..., 1] <= 6)] = FREE
    frontiers = [Frontier(frontier_id=i, size=30, centroid_xy=np.array(xy), anchor_xy=np.array(xy))
                 for i, xy in enumerate(((5.9, 3.0), (3.0, 5.9)))]
    X_WB = RigidTransform([1.0, 1.0, 0.0])
    return compute_value_map(occ=occ, X_WB=X_WB, frontiers=frontiers, g_obs=None, history_xy=np.zeros((0, 2)),
                             rel_by_label=np.zeros(64), params=ValueMapParams(robot_radius=0.3))


def test_navigator_blacklists_an_unreachable_goal_then_recovers_for_each_policy():
    from systems.control.local_planner import PlannerStatus
    from systems.decision.navigator_system import NavigatorParams, NavigatorState, navigator_step

    vm = _navigator_inputs()
    for policy in ("value_map", "frontier"):
        params = NavigatorParams(policy=policy, initial_spin_decisions=0)
        st = NavigatorState()
        goals, spins = [], []
        for k in range(3 * P.unreachable_decisions + P.recovery_spin_decisions):
            st, goal, spin = navigator_step(st, vm=vm, favm=None, detections=[], params=params, time=0.5 * k,
                                            planner=PlannerStatus(status="unreachable"))
            goals.append(None if goal.xy is None else tuple(np.round(goal.xy, 2)))
            spins.append(spin)
        first = goals[0]
        assert first is not None
        # After unreachable_decisions decisions the first goal is blacklisted and never chosen again.
        later = [g for g in goals[P.unreachable_decisions + 1:] if g is not None]
        assert all(np.hypot(g[0] - first[0], g[1] - first[1]) > P.blacklist_radius for g in later), (policy, goals)
        # A second stall in the same place starts the recovery turn.
        assert any(spins) and st.progress.recoveries >= 1, policy
        assert st.progress.blacklisted >= 2


def test_navigator_without_the_monitor_holds_the_unreachable_goal():
    from systems.control.local_planner import PlannerStatus
    from systems.decision.navigator_system import NavigatorParams, NavigatorState, navigator_step

    vm = _navigator_inputs()
    params = NavigatorParams(initial_spin_decisions=0, progress=ProgressParams(enabled=False))
    st, goals = NavigatorState(), []
    for k in range(30):
        st, goal, spin = navigator_step(st, vm=vm, favm=None, detections=[], params=params, time=0.5 * k,
                                        planner=PlannerStatus(status="unreachable"))
        goals.append(tuple(np.round(goal.xy, 2)))
        assert not spin
    assert len(set(goals)) == 1  # the deadlock of before issue 14


def test_target_blacklist_entries_expire_exploration_entries_stay():
    params = ProgressParams(target_blacklist_ttl=20)
    st, _ = _run(2, goal=(0.1, 0.0), kind="target", planner="reached", params=params)
    st, _ = _run(P.stall_decisions, goal=(3.0, 0.0), kind="explore", state=st, params=params)
    assert {e.kind for e in st.blacklist} == {"target", "explore"}
    t_at = next(e.at for e in st.blacklist if e.kind == "target")
    st, _ = _run(20 - (st.decisions - t_at), goal=None, kind="none", state=st, params=params)
    assert any(e.kind == "target" for e in st.blacklist)  # exactly ttl decisions old: kept
    st, _ = _run(1, goal=None, kind="none", state=st, params=params)
    assert [e.kind for e in st.blacklist] == ["explore"]
    st, _ = _run(200, goal=None, kind="none", state=st, params=params)
    assert st.blacklist and all(e.kind == "explore" for e in st.blacklist)  # (dwelling adds one)
    never = ProgressParams(target_blacklist_ttl=None)
    st, _ = _run(2, goal=(0.1, 0.0), kind="target", planner="reached", params=never)
    st, _ = _run(300, goal=None, kind="none", state=st, params=never)
    assert st.blacklist[0].kind == "target" and st.blacklist[0].reason == "reached_no_stop"  # kept


def test_navigator_stops_ping_ponging_between_two_waypoints():
    """Two exploration waypoints whose values flip each time the robot heads for one (the robot
    never reaches either): after max_goal_abandons give-ups a waypoint is not chosen again."""
    from systems.control.local_planner import PlannerStatus
    from systems.decision.navigator_system import NavigatorParams, NavigatorState, navigator_step
    from systems.decision.value_map import Candidates
    from systems.decision.waypoint_selector import SelectorParams

    base = _navigator_inputs()
    xy = np.array([[5.0, 1.0], [1.0, 5.0], [3.0, 3.0]])
    cand = Candidates(xy=xy, is_frontier=np.ones(3, bool), distance=np.linalg.norm(xy - base.robot_xy, axis=1))

    def run(params, n):
        st, chosen = NavigatorState(), []
        for k in range(n):
            held = st.selector.goal_xy
            j = -1 if held is None else int(np.argmin(np.linalg.norm(xy - held, axis=1)))
            m = {0: [0.5, 1.0, 0.1], 1: [1.0, 0.5, 0.1]}.get(j, [1.0, 0.9, 0.1])  # the other one wins
            vm = dataclasses.replace(base, value_map=dataclasses.replace(base.value_map, candidates=cand,
                                                                         m_bar=np.array(m)))
            st, goal, _ = navigator_step(st, vm=vm, favm=None, detections=[], params=params, time=0.5 * k,
                                         planner=PlannerStatus(status="tracking"))
            chosen.append(int(np.argmin(np.linalg.norm(xy - goal.xy, axis=1))))
        return st, chosen

    hyst = SelectorParams(explore_commit_radius=None)  # the flip needs hysteresis-only selection
    params = NavigatorParams(policy="value_map", initial_spin_decisions=0, explore_candidates="all", selector=hyst)
    assert params.max_goal_abandons == 2
    st, chosen = run(params, 12)
    assert chosen[:4] == [0, 1, 0, 1], chosen  # the flip
    assert set(chosen[4:]) == {1}, chosen  # waypoint 0, given up twice, is not chosen again
    assert len(st.abandoned_goals) == 3
    off = dataclasses.replace(params, max_goal_abandons=10**6)
    assert run(off, 8)[1] == [0, 1] * 4  # without the rule: the loop of calibration occlusion:5004
    # With the commitment there is no flip: the first waypoint is kept until reached.
    st, chosen = run(NavigatorParams(policy="value_map", initial_spin_decisions=0, explore_candidates="all",
                                     selector=SelectorParams(explore_commit_radius=1.0)), 8)
    assert chosen == [0] * 8 and st.abandoned_goals == ()


def test_a_glimpse_is_approached_then_looked_at_never_stopped_on_and_given_up_in_time():
    """A target track seen in one frame only (unverified) is a goal to look at again, for every
    policy but random: approached from afar, looked at (turn in place) when near, never a STOP;
    given up after glimpse_give_up_decisions, and then ignored (calibration occlusion 5124, 5187,
    5198: glimpsed once, never verified, 150 steps exploring elsewhere)."""
    from systems.control.local_planner import PlannerStatus
    from systems.decision.navigator_system import NavigatorParams, NavigatorState, navigator_step
    from systems.perception.detections import Detection

    vm = _navigator_inputs()  # robot at (1, 1) in a free 6 x 6 m room
    pts = np.array([[4.0, 4.0, 0.2], [4.1, 4.0, 0.2], [4.0, 4.1, 0.3]])
    glimpse = Detection(track_id=1, centroid=pts.mean(0), points=pts, frames_seen=1, last_seen=3.0, verified=False)
    for policy in ("value_map", "frontier"):
        params = NavigatorParams(policy=policy, initial_spin_decisions=0)
        st, goal, spin = navigator_step(NavigatorState(), vm=vm, favm=None, detections=[glimpse], params=params,
                                        time=0.5, planner=PlannerStatus(status="tracking"))
        assert not spin and not goal.stop and st.selector.goal_kind in ("target", "approach", "closest")
        assert np.linalg.norm(goal.xy - [4.0, 4.0]) < 1.0, (policy, goal.xy)  # towards the glimpse
        assert "glimpsed" in st.last_decision.reason
    # Near it (within glimpse_look_distance): turn in place to look; never a STOP, however long.
    near = dataclasses.replace(glimpse, points=pts - [2.5, 2.5, 0.0], centroid=(pts - [2.5, 2.5, 0.0]).mean(0))
    params = NavigatorParams(initial_spin_decisions=0)
    st, spins = NavigatorState(), []
    for k in range(params.glimpse_give_up_decisions + 5):
        st, goal, spin = navigator_step(st, vm=vm, favm=None, detections=[near], params=params, time=0.5 * k,
                                        planner=PlannerStatus(status="idle"))
        assert not goal.stop and not st.stop
        spins.append(spin)
    assert all(spins[:params.glimpse_give_up_decisions])
    assert not any(spins[params.glimpse_give_up_decisions + 1:])  # given up: exploring again
    assert len(st.rejected_glimpses) == 1 and st.glimpse_decisions_total == params.glimpse_give_up_decisions + 1
    # Off (or the random floor): the glimpse is ignored.
    off = NavigatorParams(initial_spin_decisions=0, verify_glimpses=False)
    st, goal, spin = navigator_step(NavigatorState(), vm=vm, favm=None, detections=[near], params=off, time=0.5,
                                    planner=PlannerStatus(status="idle"))
    assert not spin and st.selector.goal_kind == "explore"


def test_excluded_frontiers_are_readmitted_fewest_exclusions_first_held_then_looked_at():
    """Issue 14, calibration occlusion 5100-5199: in every wander_never_seen timeout of both
    policies, frontiers were left but all excluded (reached without clearing, abandoned, blacklisted)
    and the robot walked lattice points that reveal nothing. Re-admitted: the frontier excluded the
    fewest times is chosen (not the lattice's best point), held against the values, and on arrival
    the robot turns towards its unknown side although arrival looks are off by default. On by
    default for the frontier policy only; the mechanism is the same for both."""
    from systems.control.local_planner import PlannerStatus
    from systems.decision.navigator_system import NavigatorParams, NavigatorState, navigator_step, readmitted_frontiers
    from systems.decision.value_map import Candidates

    base = _navigator_inputs()  # robot at (1, 1); free floor [0, 6]^2, unknown outside
    xy = np.array([[4.0, 1.0], [1.0, 5.0], [3.0, 3.0], [2.0, 2.0]])
    front = np.array([True, True, False, False])

    def vm_with(m, robot=None):
        robot = base.robot_xy if robot is None else np.asarray(robot, float)
        cand = Candidates(xy=xy, is_frontier=front, distance=np.linalg.norm(xy - robot, axis=1))
        return dataclasses.replace(base, robot_xy=robot, value_map=dataclasses.replace(
            base.value_map, candidates=cand, m_bar=np.array(m, float)))

    # Frontier 0 reached twice, frontier 1 once: both excluded (reached_exclusion_radius).
    start = NavigatorState(reached_goals=((4.0, 1.0), (4.0, 1.1), (1.0, 5.0)))
    m = [0.9, 0.3, 1.0, 0.1]  # the lattice point (3, 3) has the best value, frontier 0 the next
    tracking = PlannerStatus(status="tracking")
    for policy in ("value_map", "frontier"):
        off = NavigatorParams(policy=policy, initial_spin_decisions=0, readmit_policies=())
        _, goal, _ = navigator_step(start, vm=vm_with(m), favm=None, detections=[], params=off, time=0.0,
                                    planner=tracking)
        assert not front[int(np.argmin(np.linalg.norm(xy - goal.xy, axis=1)))], policy  # the old wander
        on = NavigatorParams(policy=policy, initial_spin_decisions=0, readmit_policies=(policy,))
        assert on.readmit_look and not on.look.enabled
        st, goal, _ = navigator_step(start, vm=vm_with(m), favm=None, detections=[], params=on, time=0.0,
                                     planner=tracking)
        assert np.allclose(goal.xy, [1.0, 5.0]), (policy, goal.xy)  # fewest exclusions, not best value
        assert st.readmissions == 1 and st.readmit_xy == (1.0, 5.0)
        # Held although the values now favour the other frontier by far.
        st, goal, _ = navigator_step(st, vm=vm_with([5.0, 0.0, 1.0, 0.1]), favm=None, detections=[], params=on,
                                     time=0.5, planner=tracking)
        assert np.allclose(goal.xy, [1.0, 5.0]) and st.readmissions == 2, policy
        # Reached: released, and the robot turns to look at the unknown beyond y = 6.
        st = dataclasses.replace(st, last_robot_xy=np.array([1.0, 4.6]))  # walked there (no pose jump)
        st, goal, spin = navigator_step(st, vm=vm_with(m, robot=(1.0, 4.8)), favm=None, detections=[], params=on,
                                        time=1.0, planner=PlannerStatus(status="reached"))
        assert st.readmit_xy is None and st.looks == 1 and spin != 0.0 and goal.xy is None, policy

    # Defaults: the frontier baseline re-admits; the value map keeps its lattice walk (calibration).
    assert NavigatorParams().readmit_policies == ("frontier",)
    with pytest.raises(ValueError, match="readmit_policies"):
        from systems.decision.navigator_system import WaypointSelectorSystem
        WaypointSelectorSystem(NavigatorParams(readmit_policies=("nearest",)))
    # The pure rule: nothing qualifies at the robot's own spot; a held point wins within its radius.
    none = readmitted_frontiers(xy[:1], np.array([True]), (4.0, 1.2), reached_xy=(), abandoned_xy=(),
                                blacklist_xy=(), radius=0.75, blacklist_radius=0.6)
    assert not none.any()
    held = readmitted_frontiers(xy, front, (2.0, 2.0), reached_xy=((1.0, 5.0),), abandoned_xy=(), blacklist_xy=(),
                                radius=0.75, blacklist_radius=0.6, held_xy=(1.1, 5.0))
    assert held.tolist() == [False, True, False, False]
    hits = readmitted_frontiers(xy, front, (2.0, 2.0), reached_xy=((1.0, 5.0),), abandoned_xy=((4.0, 1.0),),
                                blacklist_xy=((4.1, 1.0),), radius=0.75, blacklist_radius=0.6)
    assert hits.tolist() == [False, True, False, False]  # 1 hit beats 2 (abandoned + blacklisted)
