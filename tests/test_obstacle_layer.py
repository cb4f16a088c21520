"""The collision monitor's obstacle layer (systems/control/obstacle_layer.py), the planner's
room_xy and the navigator's make_room (issue 17): hand-computed cells, persistence by distance
walked, the wiring with the monitor on, and a turn the box cannot make here made after walking."""

import dataclasses
import math

import numpy as np
import pytest

from models.go2.params import load_go2_params
from systems.control.collision_monitor import CollisionMonitorConfig, PointMemory
from systems.control.grid_search import hazard_distance, make_map_view
from systems.control.local_planner import PlannerMemory, PlannerStatus, local_planner_update
from systems.control.obstacle_layer import (LayerState, ObstacleLayerConfig, memory_points_W, overlay_points,
                                            update_layer)
from systems.control.planner_config import LocalPlannerConfig
from systems.types import FREE, OCCUPIED, UNKNOWN, OccupancyMap

GO2 = load_go2_params()


def free_map(n=40, res=0.1, ts=1.0):
    return OccupancyMap(origin=(0.0, 0.0), resolution=res, cells=np.full((n, n), FREE, np.uint8),
                        explored=np.ones((n, n), bool), timestamp=ts)


def test_overlay_marks_the_cells_of_the_points_and_keys_the_map_on_the_newest_time():
    occ = free_map()
    out = overlay_points(occ, np.array([[0.25, 0.35], [9.0, 9.0], [np.nan, 1.0]]), stamp=2.0)
    assert out.cells[3, 2] == OCCUPIED and out.explored[3, 2]
    assert int(np.count_nonzero(out.cells == OCCUPIED)) == 1  # the outside and the NaN point are ignored
    assert out.timestamp == 2.0 and occ.cells[3, 2] == FREE  # the input is not modified
    assert not out.cells.flags.writeable
    # Nothing to mark and no newer stamp: the map itself; a newer stamp alone re-keys it.
    assert overlay_points(occ, np.zeros((0, 2)), stamp=0.5) is occ
    assert overlay_points(occ, np.zeros((0, 2)), stamp=3.0).timestamp == 3.0
    # No map yet (timestamp < 0): passed through, so the planner still waits for the mapper.
    empty = OccupancyMap()
    assert overlay_points(empty, np.array([[0.1, 0.1]]), stamp=1.0) is empty


def memory(points_M, X_WM, t):
    return PointMemory(points_M=np.asarray(points_M, float), seen_at=np.full(len(points_M), t),
                       X_WM=X_WM, frame_time=t)


def test_memory_points_go_to_the_odometry_frame_and_only_the_near_ones():
    m = memory([[0.5, 0.0], [0.0, 2.0]], (1.0, 0.0, math.pi / 2), 1.0)
    P = memory_points_W(m, radius=1.0)
    np.testing.assert_allclose(P, [[1.0, 0.5]], atol=1e-12)  # (0.5, 0) in M, M rotated 90 deg at (1, 0)


def test_cells_stay_while_the_robot_stands_and_go_after_it_walked_travel_m():
    cfg = ObstacleLayerConfig(radius=1.0, travel_m=1.0, resolution=0.05, max_jump_m=0.3)
    st = update_layer(LayerState(), memory([[0.0, 0.42]], (0.0, 0.0, 0.0), 1.0), cfg)
    assert st.keys.tolist() == [[0, 8]] and st.stamp == 1.0
    assert update_layer(st, memory([[0.0, 0.42]], (0.0, 0.0, 0.0), 1.0), cfg) is st  # nothing new
    # Standing still for a minute with the wall out of view: kept (no time limit).
    for k in range(60):
        st = update_layer(st, memory([], (0.0, 0.0, 0.0), 2.0 + k), cfg)
    assert st.keys.tolist() == [[0, 8]]
    # The same cells seen again: the layer's key for the planner (changed_at) stays, the stamp moves.
    assert st.changed_at == 1.0 and st.stamp == 61.0
    st2 = update_layer(st, memory([[0.0, 0.43]], (0.0, 0.0, 0.0), 62.0), cfg)
    assert st2.changed_at == 1.0 and st2.keys.tolist() == [[0, 8]]
    assert update_layer(st, memory([[0.0, 0.52]], (0.0, 0.0, 0.0), 62.0), cfg).changed_at == 62.0
    # Walking 1.2 m (0.2 m per update) without seeing it again: dropped after 1.0 m.
    for k in range(6):
        st = update_layer(st, memory([], (0.2 * (k + 1), 0.0, 0.0), 70.0 + k), cfg)
        assert (len(st.keys) == 1) == (0.2 * (k + 1) <= 1.0 + 1e-9)
    assert st.travel == pytest.approx(1.2)
    # An odometry jump clears the layer and counts.
    st = update_layer(st, memory([[0.0, 0.42]], (1.2, 0.0, 0.0), 80.0), cfg)
    st = update_layer(st, memory([], (5.0, 0.0, 0.0), 81.0), cfg)
    assert len(st.keys) == 0 and st.clears == 1


def test_config_rejects_bad_values():
    with pytest.raises(ValueError):
        ObstacleLayerConfig(radius=0.0)
    with pytest.raises(ValueError):
        CollisionMonitorConfig(planner_layer_radius=float("nan"))


def wall_map():
    """Free 4 x 4 m, a wall along x = 0.05 (cells of column 0 OCCUPIED), resolution 0.05."""
    cells = np.full((80, 80), FREE, np.uint8)
    cells[:, 0] = OCCUPIED
    return OccupancyMap(origin=(0.0, 0.0), resolution=0.05, cells=cells, explored=cells != UNKNOWN, timestamp=1.0)


def test_the_planner_reports_where_the_box_could_turn_when_it_cannot_turn_here():
    occ = wall_map()
    pose = np.array([0.44, 2.0, 0.4])  # 0.39 m from the wall: the turning disc + margin (0.443 m) does not fit
    reach = GO2.planning_radius + LocalPlannerConfig().box_safety_margin
    for search in (False, True):
        cfg = dataclasses.replace(LocalPlannerConfig(), room_search=search)
        st = local_planner_update(PlannerMemory(), occupancy=occ, pose=pose, base_velocity=np.zeros(3), goal=None,
                                  time=0.0, config=cfg, params=GO2).status
        assert not st.turn_clear
        if not search:
            assert st.room_xy is None
            continue
        assert st.room_xy is not None
        view, _ = make_map_view(occ)
        c = float(hazard_distance(view, np.asarray(st.room_xy)[None], reach + 0.1)[0])
        assert c > 0.39 + 0.01 and np.linalg.norm(np.asarray(st.room_xy) - pose[:2]) < 0.6


def test_the_navigator_walks_to_room_before_a_turn_it_cannot_make_then_turns():
    from systems.decision.navigator_system import NavigatorParams, NavigatorState, ValueMapOutput, navigator_step
    from systems.decision.value_map import Candidates, ObservationValueMap

    occ = free_map(ts=1.0)
    cand = Candidates(xy=np.array([[3.0, 3.0]]), is_frontier=np.array([True]), distance=np.array([2.5]))
    z = np.zeros(1)
    vmap = ObservationValueMap(candidates=cand, m_act=z, m_sem=z, m_traj=z, m_heu=z, m_bar=np.ones(1),
                               heuristic_direction=np.array([1.0, 0.0]), heuristic_source="heading")
    vm = ValueMapOutput(value_map=vmap, reachable=np.ones(occ.shape, bool), occupancy=occ,
                        robot_xy=np.array([0.44, 2.0]), robot_yaw=0.0, reason="ok")
    blocked = PlannerStatus(status="idle", turn_clear=False, room_xy=(0.7, 2.0))
    clear = PlannerStatus(status="reached", turn_clear=True)
    params = NavigatorParams(initial_spin_decisions=3, make_room=True, make_room_decisions=4)
    # First decision: the look-around is wanted, the box cannot turn: walk to room_xy instead.
    st, goal, spin = navigator_step(NavigatorState(), vm=vm, favm=None, detections=[], params=params, time=0.5,
                                    planner=blocked)
    assert not spin and goal.xy is not None and np.allclose(goal.xy, [0.7, 2.0]) and st.make_rooms == 1
    assert st.spin_remaining == 3  # the turn is still owed
    # There (the turn is clear): the look-around resumes.
    st, goal, spin = navigator_step(st, vm=vm, favm=None, detections=[], params=params, time=1.0, planner=clear)
    assert spin and st.spin_remaining == 2
    # Off (the default): the turn is dropped, as before.
    st, goal, spin = navigator_step(NavigatorState(), vm=vm, favm=None, detections=[],
                                    params=dataclasses.replace(params, make_room=False), time=0.5, planner=blocked)
    assert not spin and st.spin_remaining == 0 and st.make_rooms == 0
    # Bounded: never more than make_room_decisions walks for one turn that never clears.
    st = NavigatorState()
    for k in range(10):
        st, goal, spin = navigator_step(st, vm=vm, favm=None, detections=[], params=params, time=0.5 * (k + 1),
                                        planner=blocked)
    assert st.spin_remaining == 0 and not spin


def test_with_the_monitor_on_the_planner_reads_the_layer_and_off_the_mapper():
    from diagrams.navigator import MakeNavigatorDiagram, NavigatorConfig, make_task

    task = make_task("sofa", None)
    on = MakeNavigatorDiagram(task, NavigatorConfig(collision_monitor=CollisionMonitorConfig(enabled=True)))
    layer = on.GetSubsystemByName("nav_obstacle_layer")
    planner = on.GetSubsystemByName("nav_planner")
    assert planner.config.room_search
    graph = on.connection_map()
    src = graph[(planner, planner.GetInputPort("occupancy").get_index())]
    assert src[0] is layer
    monitor = on.GetSubsystemByName("nav_collision_monitor")
    assert graph[(layer, layer.GetInputPort("collision_monitor_status").get_index())][0] is monitor
    no_layer = MakeNavigatorDiagram(task, NavigatorConfig(collision_monitor=CollisionMonitorConfig(
        enabled=True, planner_layer=False)))
    assert not no_layer.HasSubsystemNamed("nav_obstacle_layer")
    off = MakeNavigatorDiagram(task, NavigatorConfig())
    assert not off.HasSubsystemNamed("nav_obstacle_layer")
    assert not off.GetSubsystemByName("nav_planner").config.room_search
