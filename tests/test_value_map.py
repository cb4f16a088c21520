"""Observation value map and waypoint selector (pure cores)."""

import math

import numpy as np
import pytest

from systems.types import FREE, NEGATIVE, OCCUPIED, UNKNOWN, OccupancyMap
from systems.decision.value_map import (Candidates, ValueMapParams, bin_landmarks, make_candidates, normalize,
                                        observation_value_map, reachable_mask, thin_history, traversable_mask)
from systems.decision.waypoint_selector import (SelectorParams, SelectorState, fuse_affordance, select_waypoint,
                                                waypoint_change_rate)


def _room(free_box=(0, 0, 6, 6), wall_x=None, res=0.1):
    """10 m x 10 m map, origin (-2, -2); FREE inside free_box, UNKNOWN elsewhere."""
    occ = OccupancyMap(origin=(-2.0, -2.0), resolution=res, cells=np.zeros((100, 100), np.uint8),
                       explored=np.zeros((100, 100), bool))
    x0, y0, x1, y1 = free_box
    c = occ.cell_to_world(*np.mgrid[0:100, 0:100])
    inside = (c[..., 0] >= x0) & (c[..., 0] <= x1) & (c[..., 1] >= y0) & (c[..., 1] <= y1)
    occ.cells[inside] = FREE
    if wall_x is not None:
        occ.cells[inside & (np.abs(c[..., 0] - wall_x) < 0.1)] = OCCUPIED
    return occ


def test_normalize_is_the_papers_N_and_degenerate_safe():
    x = np.array([1.0, 3.0, 2.0])
    assert np.allclose(normalize(x), (x - 1) / (2 + 1e-6))
    z = normalize(np.full(5, 7.0))
    assert np.all(z == 0) and np.all(np.isfinite(z))
    assert normalize(np.zeros(0)).size == 0
    y = normalize(np.array([np.nan, 1.0, 2.0]))
    assert np.all(np.isfinite(y)) and y[0] == 0.0


def test_candidates_are_reachable_free_lattice_points_plus_frontiers():
    occ = _room(wall_x=3.0)  # wall across the room at x = 3 splits it in two
    params = ValueMapParams(robot_radius=0.3)
    trav = traversable_mask(occ, params.robot_radius)
    reach = reachable_mask(trav, occ, (1.0, 1.0))
    cand = make_candidates(occ, reach, (1.0, 1.0), np.array([[2.0, 6.05]]), params)
    assert len(cand.xy) > 10
    assert np.all(cand.xy[:, 0] < 3.0 - 0.3)  # nothing beyond the wall
    assert np.all(np.linalg.norm(cand.xy - [1.0, 1.0], axis=1) <= 6.0 + 1e-9)
    assert cand.is_frontier.sum() == 1
    assert np.linalg.norm(cand.xy[cand.is_frontier][0] - [2.0, 6.0]) < 0.5
    # Lattice points are multiples of 0.5 m.
    lat = cand.xy[~cand.is_frontier]
    assert np.allclose(np.round(lat / 0.5) * 0.5, lat)


def test_components_prefer_what_they_should():
    params = ValueMapParams()
    cand = Candidates(xy=np.array([[0.0, 2.0], [2.0, 0.0], [-2.0, 0.0]]), is_frontier=np.zeros(3, bool),
                      distance=np.full(3, 2.0))
    vm = observation_value_map(
        candidates=cand, robot_xy=(0, 0), robot_yaw=0.0,
        frontier_xy=np.array([[0.0, 2.5]]), frontier_size=np.array([50]),
        landmark_xy=np.array([[2.0, 0.5]]), landmark_w=np.array([0.9]),
        history_xy=np.array([[-2.0, 0.0], [-1.5, 0.0]]), direction_hint=None, params=params)
    assert np.argmax(vm.m_act) == 0  # nearest the frontier
    assert np.argmax(vm.m_sem) == 1  # nearest the relevant landmark
    assert np.argmin(vm.m_traj) == 2  # revisit penalty where we have been
    assert vm.heuristic_source == "landmark" and np.argmax(vm.m_heu) == 1
    assert vm.m_bar.min() == 0.0 and vm.m_bar.max() <= 1.0 and np.all(np.isfinite(vm.m_bar))
    # Hand-computed m_act for candidate 0: log(1+50) * exp(-0.25/2) * exp(-2/4).
    assert vm.m_act[0] == pytest.approx(math.log(51) * math.exp(-0.125) * math.exp(-0.5))
    # An explicit direction hint overrides the landmark direction.
    vm2 = observation_value_map(
        candidates=cand, robot_xy=(0, 0), robot_yaw=0.0, frontier_xy=np.zeros((0, 2)), frontier_size=np.zeros(0),
        landmark_xy=np.zeros((0, 2)), landmark_w=np.zeros(0), history_xy=np.zeros((0, 2)),
        direction_hint=np.array([-1.0, 0.0]), params=params)
    assert vm2.heuristic_source == "hint" and np.argmax(vm2.m_heu) == 2
    # No information at all: everything is 0, nothing is NaN.
    assert np.all(vm2.m_act == 0) and np.all(np.isfinite(vm2.m_bar))


def test_bin_landmarks_keeps_most_relevant_per_cell():
    rel = np.zeros(50)
    rel[6], rel[9] = 0.8, 0.3
    xy = np.array([[0.1, 0.1], [0.12, 0.1], [0.2, 0.2], [5.0, 5.0], [9.0, 9.0]])
    lab = np.array([9, 6, 9, 9, 1])
    c, w, l = bin_landmarks(xy, lab, rel, 0.25)
    assert len(c) == 2 and sorted(w.tolist()) == [0.3, 0.8]
    assert l[np.argmax(w)] == 6


def test_thin_history():
    h = np.array([[0, 0], [0.01, 0], [0.5, 0], [0.51, 0.0]])
    assert len(thin_history(h, 0.25)) == 2


def _decide(state, cand, m_bar, m_fa=None, robot=(0, 0), targets=None, occ=None, params=None, excluded=None):
    occ = occ or _room(free_box=(-2, -2, 8, 8))
    reach = traversable_mask(occ, 0.3)
    return select_waypoint(state, candidates_xy=cand, m_bar=np.asarray(m_bar, float), m_fa=m_fa,
                           robot_xy=np.asarray(robot, float), target_points_xy=targets, reachable=reach,
                           occ=occ, params=params or SelectorParams(), excluded=excluded)


def test_selector_argmax_hysteresis_and_change_rate():
    cand = np.array([[3.0, 0.0], [0.0, 3.0]])
    hyst = SelectorParams(explore_commit_radius=None)  # hysteresis alone (commitment: below)
    st, d = _decide(SelectorState(), cand, [1.0, 0.5], params=hyst)
    assert np.allclose(d.goal_xy, [3, 0]) and d.reason == "argmax"
    # The other candidate becomes slightly better: hysteresis keeps the goal.
    st, d = _decide(st, cand, [0.95, 1.0], params=hyst)
    assert np.allclose(d.goal_xy, [3, 0]) and d.reason == "hysteresis"
    # Clearly better: switch.
    st, d = _decide(st, cand, [0.5, 1.0], params=hyst)
    assert np.allclose(d.goal_xy, [0, 3])
    # FAVM flips the argmax: counted as a waypoint change.
    st, d = _decide(st, cand, [0.0, 1.0], m_fa=np.array([1.0, 0.0]), params=hyst)
    assert d.changed_by_favm and st.favm_decisions == 1 and waypoint_change_rate(st) == 1.0
    assert np.allclose(fuse_affordance(np.array([0.0, 1.0]), np.array([1.0, 0.0]), 0.5), [0.5, 0.5])
    with pytest.raises(ValueError):
        fuse_affordance(np.array([0.0, 1.0]), np.array([np.nan, 0.0]), 0.5)


def test_commitment_keeps_a_moved_frontier_until_it_is_reached_or_excluded():
    params = SelectorParams(explore_commit_radius=1.0)
    cand = np.array([[3.0, 0.0], [0.0, 3.0]])
    st, d = _decide(SelectorState(), cand, [1.0, 0.5], params=params)
    assert np.allclose(d.goal_xy, [3, 0]) and d.reason == "argmax"
    # The other candidate is far better and the frontier's centroid moved 0.8 m as it was seen:
    # hysteresis alone would switch (match_radius 0.5 m); commitment follows the moved frontier.
    cand = np.array([[3.8, 0.0], [0.0, 3.0]])
    assert np.allclose(_decide(st, cand, [0.0, 1.0], params=SelectorParams(explore_commit_radius=None))[1].goal_xy, [0, 3])
    st2, d = _decide(st, cand, [0.0, 1.0], params=params)
    assert np.allclose(d.goal_xy, [3.8, 0]) and d.reason == "committed"
    # No commitment this decision (the frontier policy; a future arrived since the last one):
    # the values decide (with hysteresis) again.
    sel = select_waypoint(st, candidates_xy=cand, m_bar=np.array([0.0, 1.0]), m_fa=None,
                          robot_xy=np.zeros(2), target_points_xy=None,
                          reachable=traversable_mask(_room(free_box=(-2, -2, 8, 8)), 0.3),
                          occ=_room(free_box=(-2, -2, 8, 8)), params=params, commit=False)[1]
    assert np.allclose(sel.goal_xy, [0, 3])
    # Excluded (reached, blacklisted or no longer revealing): the values decide again.
    st3, d = _decide(st2, cand, [0.0, 1.0], params=params, excluded=np.array([True, False]))
    assert np.allclose(d.goal_xy, [0, 3]) and d.reason == "argmax"
    # Reached: the values decide again.
    _, d = _decide(st2, cand, [0.0, 1.0], params=params, robot=(3.5, 0.0))
    assert np.allclose(d.goal_xy, [0, 3])


def test_stop_only_on_verified_observed_target():
    cand = np.array([[3.0, 0.0]])
    st, d = _decide(SelectorState(), cand, [1.0], targets=np.array([[0.5, 0.3]]))
    assert d.stop  # within 0.8 m
    st, d = _decide(SelectorState(), cand, [1.0], targets=np.array([[4.0, 4.0]]))
    assert not d.stop and d.goal_kind == "target"
    assert np.linalg.norm(d.goal_xy - [4.0, 4.0]) <= 0.8 + 1e-9
    # Imagined evidence only enters through m_fa: however strong, it never stops the robot.
    st, d = _decide(SelectorState(), cand, [0.0], m_fa=np.array([1.0]))
    assert not d.stop and d.goal_kind == "explore"


def test_no_candidates_keeps_previous_goal_and_counts():
    st = SelectorState(goal_xy=np.array([1.0, 1.0]), goal_kind="explore")
    st, d = _decide(st, np.zeros((0, 2)), np.zeros(0))
    assert d.reason == "no candidates" and st.no_candidate_decisions == 1
    assert np.allclose(d.goal_xy, [1, 1])


def test_gaussian_sums_on_lattice_and_scattered_points_match_the_dense_form():
    from systems.decision.value_map import _gauss_sum, pairwise_sq_dist

    rng = np.random.default_rng(3)
    p = rng.uniform(-6, 6, (300, 2))
    lattice, w_l, _ = bin_landmarks(rng.uniform(-7, 7, (3000, 2)), rng.integers(1, 3, 3000),
                                    np.array([0.0, 0.4, 1.0]), 0.25)  # separable path
    scattered, w_s = rng.uniform(-7, 7, (50, 2)), rng.uniform(0, 1, 50)  # dense path
    for q, w in ((lattice, w_l), (scattered, w_s), (lattice[:1], w_l[:1])):
        dense = np.exp(-pairwise_sq_dist(p, q) / (2 * 0.8 ** 2)) @ w
        np.testing.assert_allclose(_gauss_sum(p, q, w, 0.8), dense, rtol=1e-10, atol=1e-12)
    # Hand value: one landmark of weight 2 at (1, 1) seen from (0, 0) with sigma 1.
    assert _gauss_sum(np.zeros((1, 2)), np.array([[1.0, 1.0]]), np.array([2.0]), 1.0)[0] == pytest.approx(2 * math.exp(-1.0))


def test_traversable_and_reachable_on_the_observed_box_equal_the_whole_grid_computation():
    import cv2

    from systems.decision.value_map import reachable_mask, traversable_mask

    rng = np.random.default_rng(5)
    n = 300
    occ = OccupancyMap(origin=(-7.5, -7.5), resolution=0.05, cells=np.zeros((n, n), np.uint8),
                       explored=np.zeros((n, n), bool))
    occ.cells[100:220, 80:200] = FREE
    occ.cells[rng.integers(100, 220, 80), rng.integers(80, 200, 80)] = OCCUPIED
    occ.cells[100, 80:200] = OCCUPIED  # a wall on the box edge
    occ.cells[150:160, 60:70] = NEGATIVE  # a pit outside the free area
    visited = np.array([[-3.0, -1.0], [-2.9, -1.0]])  # partly outside the observed cells
    got = traversable_mask(occ, 0.35, visited_xy=visited)

    # Reference: the whole-grid formula.
    r, c = occ.world_to_cell(visited)
    stamp = np.zeros((n, n), np.uint8)
    for rr, cc in zip(r, c):
        cv2.circle(stamp, (int(cc), int(rr)), 7, 1, thickness=-1)
    free = (occ.cells == FREE) | ((stamp > 0) & (occ.cells != OCCUPIED) & (occ.cells != NEGATIVE))
    obstacle = ((occ.cells == OCCUPIED) | (occ.cells == NEGATIVE)).astype(np.uint8)
    want = free & (cv2.distanceTransform(1 - obstacle, cv2.DIST_L2, 5) * 0.05 > 0.35)
    np.testing.assert_array_equal(got, want)
    assert got.any()

    robot = occ.cell_to_world(160, 140)
    n_lab, lab = cv2.connectedComponents(want.astype(np.uint8), connectivity=8)
    rr, cc = occ.world_to_cell(np.asarray(robot))
    if lab[rr, cc]:
        np.testing.assert_array_equal(reachable_mask(got, occ, robot), lab == lab[rr, cc])
    empty = OccupancyMap(origin=(-7.5, -7.5), resolution=0.05, cells=np.zeros((n, n), np.uint8),
                         explored=np.zeros((n, n), bool))
    assert not traversable_mask(empty, 0.35).any()
    assert not reachable_mask(np.zeros((n, n), bool), empty, robot).any()


def test_imagined_candidates_lie_on_imagined_floor_in_unknown_space_only():
    from systems.decision.value_map import imagined_candidates, reachable_mask, traversable_mask, with_imagined

    n = 200  # 10 m x 10 m, origin (-5, -5)
    occ = OccupancyMap(origin=(-5.0, -5.0), resolution=0.05, cells=np.zeros((n, n), np.uint8),
                       explored=np.zeros((n, n), bool))
    occ.cells[:, :100] = FREE  # observed: x < 0
    occ.cells[80:120, 100:104] = OCCUPIED  # an observed obstacle at x = 0..0.2, y = -1..1 (rows = y)
    params = ValueMapParams(candidate_radius=4.0, imagined_link_radius=2.0)
    robot = np.array([-2.0, 0.0])
    reach = reachable_mask(traversable_mask(occ, params.robot_radius), occ, robot)
    rng = np.random.default_rng(0)
    # Imagined floor over x in [0, 3], y in [-3, 3]; an imagined box (z = 0.3) around (2, 2);
    # a patch of low-confidence floor around (1, -2.5) that must not count.
    floor = np.c_[rng.uniform(0, 3, 6000), rng.uniform(-3, 3, 6000), np.zeros(6000)]
    conf = np.full(6000, 0.8)
    conf[np.hypot(floor[:, 0] - 1.0, floor[:, 1] + 2.5) < 0.6] = 0.1
    box = np.c_[rng.uniform(1.8, 2.2, 300), rng.uniform(1.8, 2.2, 300), np.full(300, 0.3)]
    means = np.r_[floor, box]
    labels = np.zeros(len(means), int)
    got = imagined_candidates(occ, reach, robot, means, labels, np.r_[conf, np.full(300, 0.8)], params)
    assert len(got) > 5
    r, c = occ.world_to_cell(got)
    assert np.all(occ.cells[r, c] == UNKNOWN)  # never on observed cells
    assert np.all(got[:, 0] >= 0) and np.all(got[:, 0] <= 2.0 + 1e-9)  # link radius from x < 0
    assert np.all(np.hypot(got[:, 0] - 2.0, got[:, 1] - 2.0) > 0.2 + params.robot_radius - 0.05)  # box
    assert not np.any(np.hypot(got[:, 0] - 1.0, got[:, 1] + 2.5) < 0.2)  # low confidence: no support
    # Clear of the observed obstacle by the robot radius (square window).
    assert not np.any((got[:, 0] < 0.2 + params.robot_radius) & (np.abs(got[:, 1]) < 1.0 + params.robot_radius))
    assert np.all(np.diff(np.linalg.norm(got - robot, axis=1)) >= -1e-12)  # nearest first
    cand = with_imagined(make_candidates(occ, reach, robot, np.zeros((0, 2)), params), got, robot)
    assert cand.imagined_mask().sum() == len(got) and not cand.is_frontier[cand.imagined_mask()].any()
    # Nothing imagined, or no confident floor: no imagined candidates.
    assert len(imagined_candidates(occ, reach, robot, np.zeros((0, 3)), [], [], params)) == 0
    assert len(imagined_candidates(occ, reach, robot, means, labels, np.zeros(len(means)), params)) == 0


def test_relaxed_stop_only_at_an_exhausted_approach_goal_within_the_success_bound():
    # Target points 0.95 m / 1.05 m from the only reachable cells (a free strip): no reachable point
    # within the 0.6 m goal radius, so the approach goal is the nearest reachable cell.
    n = 100
    for gap, stop in ((0.95, True), (1.05, False)):
        occ = OccupancyMap(origin=(0.0, 0.0), resolution=0.05, cells=np.full((n, n), UNKNOWN, np.uint8),
                           explored=np.zeros((n, n), bool))
        occ.cells[:, :40] = FREE  # x < 2.0 observed free
        reach = np.zeros((n, n), bool)
        reach[:, :40] = True
        robot = np.array([1.975, 2.5])  # on the last reachable column, facing the target
        tp = np.array([[1.975 + gap, 2.5]])
        sel, dec = select_waypoint(SelectorState(), candidates_xy=np.zeros((0, 2)), m_bar=np.zeros(0), m_fa=None,
                                   robot_xy=robot, target_points_xy=tp, reachable=reach, occ=occ,
                                   params=SelectorParams())
        assert dec.stop == stop, (gap, dec.reason)
        if not stop:
            # An approach point in the unknown space beyond the strip (issue 14), or the nearest
            # reachable cell.
            assert dec.goal_kind in ("target", "approach") and dec.goal_xy is not None


def test_geodesic_distance_walks_round_a_wall_and_is_exact_on_a_straight_corridor():
    # 0.05 m cells, 4 m x 4 m; a wall at x = 2 (two cells wide) from y = 0 to 3, open above.
    occ = OccupancyMap(origin=(0.0, 0.0), resolution=0.05, cells=np.full((80, 80), FREE, np.uint8))
    mask = np.ones((80, 80), bool)
    mask[:60, 39:41] = False
    from systems.decision.value_map import geodesic_distances
    robot = [1.025, 1.025]  # a cell centre
    pts = np.array([[1.025 + 0.5, 1.025], [3.025, 1.025], [1.025, 1.025]])
    d = geodesic_distances(mask, occ, robot, pts)
    assert d[0] == pytest.approx(0.5)  # 10 straight cells, exact
    assert d[2] == pytest.approx(0.0)
    # Round the wall's end, cell centre to cell centre, 8-connected: (1.025, 1.025) -> (1.925,
    # 3.025), the last column left of the wall in the first row above it (0.9 diagonal + 1.1
    # straight), 3 cells across (0.15), -> (3.025, 1.025) (0.95 diagonal + 1.05 straight).
    assert d[1] == pytest.approx(2.3 + 1.85 * math.sqrt(2.0))
    assert d[1] > 1.9  # the straight line is 2.0: the wall makes it more than twice as far
    # No path (an enclosed cell) and off-map points fall back to the straight line, never inf.
    mask2 = mask.copy()
    mask2[70:72, :] = False
    far = geodesic_distances(mask2, occ, robot, np.array([[1.0, 3.8]]), link_radius=0.0)
    assert np.isfinite(far).all() and far[0] == pytest.approx(math.hypot(0.025, 3.8 - 1.025), abs=1e-9)


def test_value_map_distance_option_is_checked():
    with pytest.raises(ValueError, match="euclidean"):
        ValueMapParams(distance="manhattan")
