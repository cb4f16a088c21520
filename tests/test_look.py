"""The arrival look (systems/decision/look.py): geometry on hand-made maps, and the navigator's turn."""

import math

import numpy as np

from systems.decision.look import LookParams, frontier_unknown_cells, look_turn
from systems.types import FREE, OCCUPIED, UNKNOWN, OccupancyMap


def _map(unknown_box=None, size=4.0, res=0.05):
    """A free square [-size/2, size/2]^2 (robot at the centre) with an UNKNOWN box (x0, y0, x1, y1)."""
    n = int(round(size / res))
    occ = OccupancyMap(origin=(-size / 2, -size / 2), resolution=res, cells=np.full((n, n), FREE, np.uint8),
                       explored=np.ones((n, n), bool))
    if unknown_box is not None:
        x0, y0, x1, y1 = unknown_box
        xy = occ.cell_to_world(*np.meshgrid(np.arange(n), np.arange(n), indexing="ij"))
        inside = (xy[..., 0] >= x0) & (xy[..., 0] < x1) & (xy[..., 1] >= y0) & (xy[..., 1] < y1)
        occ.cells[inside] = UNKNOWN
    return occ


def test_turns_towards_unknown_cells_behind_to_the_right():
    # Unknown region 1 m to the robot's right (−y) while it faces +x: a clockwise quarter turn.
    occ = _map(unknown_box=(-0.5, -1.6, 0.5, -1.0))
    dyaw = look_turn(occ, (0.0, 0.0), 0.0, LookParams(enabled=True))
    assert dyaw < 0 and abs(dyaw + math.pi / 2) < math.radians(10)
    # Facing it already: nothing to do.
    assert look_turn(occ, (0.0, 0.0), -math.pi / 2, LookParams(enabled=True)) == 0.0
    # Facing away (+y): half a turn, either way within the bin width.
    assert abs(abs(look_turn(occ, (0.0, 0.0), math.pi / 2, LookParams(enabled=True))) - math.pi) < math.radians(10)


def test_only_the_unknown_side_of_frontiers_within_range_counts():
    # Beyond the radius: no look.
    assert look_turn(_map(unknown_box=(-0.5, -1.9, 0.5, -1.7)), (0.0, 0.0), 0.0, LookParams(enabled=True, radius=1.5)) == 0.0
    # Unknown cells enclosed by obstacles (a furniture interior) border no free cell: no look.
    occ = _map(unknown_box=(-0.5, -1.5, 0.5, -1.0))
    r, c = np.nonzero(occ.cells == UNKNOWN)
    ring = np.zeros_like(occ.cells, bool)
    for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        ring[np.clip(r + dr, 0, occ.cells.shape[0] - 1), np.clip(c + dc, 0, occ.cells.shape[1] - 1)] = True
    occ.cells[ring & (occ.cells == FREE)] = OCCUPIED
    assert len(frontier_unknown_cells(occ, (0.0, 0.0), 1.5, 0.45)) == 0
    assert look_turn(occ, (0.0, 0.0), 0.0, LookParams(enabled=True)) == 0.0
    # Under the robot (within min_range): not a reason to turn.
    assert look_turn(_map(unknown_box=(-0.3, -0.3, 0.3, 0.3)), (0.0, 0.0), math.pi, LookParams(enabled=True)) == 0.0
    # Disabled, no map, non-finite pose.
    occ = _map(unknown_box=(-0.5, -1.6, 0.5, -1.0))
    assert look_turn(occ, (0.0, 0.0), 0.0, LookParams(enabled=False)) == 0.0
    assert look_turn(None, (0.0, 0.0), 0.0, LookParams(enabled=True)) == 0.0
    assert look_turn(occ, (np.nan, 0.0), 0.0, LookParams(enabled=True)) == 0.0


def test_navigator_looks_on_arrival_then_decides_again():
    from systems.decision.navigator_system import NavigatorParams, NavigatorState, ValueMapOutput, navigator_step
    from systems.decision.value_map import Candidates, ObservationValueMap
    from systems.decision.waypoint_selector import SelectorState

    occ = _map(unknown_box=(-0.5, -1.6, 0.5, -1.0))
    cand = Candidates(xy=np.array([[1.5, 1.5]]), is_frontier=np.array([True]), distance=np.array([2.1]))
    z = np.zeros(1)
    vmap = ObservationValueMap(candidates=cand, m_act=z, m_sem=z, m_traj=z, m_heu=z, m_bar=np.ones(1),
                               heuristic_direction=np.array([1.0, 0.0]), heuristic_source="heading")
    vm = ValueMapOutput(value_map=vmap, reachable=np.ones(occ.shape, bool), occupancy=occ,
                        robot_xy=np.zeros(2), robot_yaw=0.0, reason="ok")
    params = NavigatorParams(initial_spin_decisions=0, look=LookParams(enabled=True))
    # The previous decision sent the robot to a waypoint it has now reached.
    st = NavigatorState(decision_count=1, selector=SelectorState(goal_kind="explore", goal_xy=np.array([0.1, 0.0])))
    st, goal, spin = navigator_step(st, vm=vm, favm=None, detections=[], params=params, time=0.5)
    assert spin == -1.0 and goal.xy is None and st.looks == 1 and st.selector.goal_kind == "look"
    turned = 1
    while True:
        st, goal, spin = navigator_step(st, vm=vm, favm=None, detections=[], params=params, time=0.5 * (turned + 1))
        if not spin:
            break
        assert spin == -1.0
        turned += 1
    # A quarter turn at 0.9 rad/s in 0.5 s decisions: round(1.57 / 0.45) = 3 decisions.
    assert turned == 3 and goal.xy is not None and st.looks == 1
    # Off: no turn.
    st = NavigatorState(decision_count=1, selector=SelectorState(goal_kind="explore", goal_xy=np.array([0.1, 0.0])))
    off = NavigatorParams(initial_spin_decisions=0, look=LookParams(enabled=False))
    _, goal, spin = navigator_step(st, vm=vm, favm=None, detections=[], params=off, time=0.5)
    assert not spin and goal.xy is not None
