"""Collision monitor (systems/control/collision_monitor.py): the sweep of the go2.yaml box, the
body-frame memory, depth faults, and the monitor in closed loop with the simulated station
(an obstacle no map has seen; a turn in place next to a wall). Deterministic: no timed asserts."""

import dataclasses
import math
import textwrap

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from models.go2.params import load_go2_params
from systems.control.collision_monitor import (CLEAR, DROPOUT, ODOMETRY, SLOW, STALE_FRAME, STOP, CollisionMonitor,
                                               CollisionMonitorConfig, MonitorStatus, PointMemory, box_distance,
                                               current_points, decide, frame_points_M,
                                               load_collision_monitor_config, monitor_update, planar)
from systems.types import RgbdFrame

GO2 = load_go2_params()
FP = GO2.footprint
CFG = CollisionMonitorConfig(enabled=True)
X_BC = GO2.camera.X_BC()


def wall_points(y: float, x0: float = -1.0, x1: float = 2.0, step: float = 0.02) -> np.ndarray:
    xs = np.arange(x0, x1, step)
    return np.column_stack([xs, np.full_like(xs, y)])


def pose_matrix(x, y, yaw):
    X = np.eye(4)
    X[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
    X[:2, 3] = [x, y]
    return X


def wall_frame(t: float, X_WB: np.ndarray, wall_x: float, width=160, height=120) -> RgbdFrame:
    """A depth frame of a camera on the base at X_WB looking at the plane x = wall_x (and the floor)."""
    K = GO2.camera.intrinsics(width, height)
    X_WC = X_WB @ X_BC
    u = (np.arange(width) + 0.5 - K[0, 2]) / K[0, 0]
    v = (np.arange(height) + 0.5 - K[1, 2]) / K[1, 1]
    R, p = X_WC[:3, :3], X_WC[:3, 3]
    d = R[:, 0, None, None] * u[None, None, :] + R[:, 1, None, None] * v[None, :, None] + R[:, 2, None, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        t_wall = np.where(d[0] > 1e-9, (wall_x - p[0]) / d[0], np.inf)
        t_floor = np.where(d[2] < -1e-9, -p[2] / d[2], np.inf)
    z = np.minimum(t_wall, t_floor)
    z = np.where((z >= 0.2) & (z <= 5.0), z, 0.0).astype(np.float32)
    return RgbdFrame(depth=z, K=K, X_WC=X_WC, timestamp=t)


def test_box_distance_is_the_go2_yaml_box():
    P = np.array([[0.35 + 0.1, 0.0], [0.0, 0.155 + 0.05], [0.0, 0.0], [0.35 + 0.03, 0.155 + 0.04]])
    d = box_distance(P, np.zeros((1, 3)), FP.length / 2, FP.width / 2)[0]
    np.testing.assert_allclose(d, [0.1, 0.05, -0.155, 0.05], atol=1e-12)


def test_turn_in_place_next_to_a_wall_is_stopped_and_the_turn_away_is_not():
    # The left side 5 cm from a wall (y = 0.205): the box's front-left corner swings into it on a
    # left turn (the circumscribed disc, 0.383 m, is wider than the gap); a right turn swings the
    # front corner away... and the rear-left corner into it: both turns move a corner closer.
    P = wall_points(0.155 + 0.05)
    left = decide(P, (0.0, 0.0, 0.8), footprint=FP, limits=GO2.limits, config=CFG)
    assert left.action == STOP and left.command == (0.0, 0.0, 0.0) and left.time_to_collision < 0.15
    right = decide(P, (0.0, 0.0, -0.8), footprint=FP, limits=GO2.limits, config=CFG)
    assert right.action == STOP
    # Along the wall, or away from it, passes unchanged: the box comes no closer to any point.
    for cmd in [(0.5, 0.0, 0.0), (-0.3, 0.0, 0.0), (0.0, -0.2, 0.0)]:
        d = decide(P, cmd, footprint=FP, limits=GO2.limits, config=CFG)
        assert d.action == CLEAR and d.command == cmd, cmd
    # Far from the wall (the disc fits): the turn is clear.
    assert decide(wall_points(0.383 + 0.2), (0.0, 0.0, 0.8), footprint=FP, limits=GO2.limits,
                  config=CFG).action == CLEAR


def points_ahead(gap: float) -> np.ndarray:
    """A wall across the robot's path, ``gap`` m ahead of the box's front."""
    return np.array([[FP.length / 2 + gap, y] for y in np.linspace(-0.3, 0.3, 31)])


def test_zones_and_time_to_collision():
    def run(gap, cmd=(0.5, 0.0, 0.0), config=CFG):
        return decide(points_ahead(gap), cmd, footprint=FP, limits=GO2.limits, config=config)

    # Zones at 0.5 m/s: the slow zone (6 cm) is met within 1 s from 0.56 m, the stop zone (3 cm) within
    # 0.4 s from 0.23 m (to a sample of the sweep).
    assert run(0.7).action == CLEAR
    slow = run(0.45)
    assert slow.action == SLOW and slow.scale == CFG.slow_factor
    np.testing.assert_allclose(slow.command, (0.5 * CFG.slow_factor, 0.0, 0.0))
    assert run(0.15).action == STOP
    assert run(0.15, (-0.3, 0.0, 0.0)).action == CLEAR  # backing away
    ttc = dataclasses.replace(CFG, mode="ttc")
    assert run(0.6, config=ttc).action == CLEAR  # the stop zone 1.14 s ahead: beyond ttc_s
    d = run(0.4, config=ttc)
    # Contact (0.4 - 0.03) / 0.5 = 0.74 s ahead at the full command: scaled so it is ttc_s = 1 s ahead.
    assert d.action == SLOW and 0.6 < d.scale < 0.9
    assert run(0.15, config=ttc).action == SLOW  # 0.24 s ahead: creeping at 0.24 of the command
    assert run(0.08, config=ttc).action == STOP  # below min_scale
    with pytest.raises(ValueError, match="mode"):
        CollisionMonitorConfig(mode="bogus")


def test_back_projection_keeps_the_wall_not_the_floor():
    X_WB = pose_matrix(1.0, 2.0, 0.3)
    f = wall_frame(0.0, X_WB, wall_x=2.5)
    P, dropout = frame_points_M(f, planar(X_WB), GO2.body_height, CFG)
    assert len(P) > 20 and dropout == 0.0
    # Points in the base frame M lie on the plane x_W = 2.5 (no floor points, none above the body).
    c, s = math.cos(0.3), math.sin(0.3)
    xw = 1.0 + c * P[:, 0] - s * P[:, 1]
    np.testing.assert_allclose(xw, 2.5, atol=1e-4)


def test_the_memory_keeps_points_seen_before_a_turn():
    # Facing a wall 0.8 m ahead of the base centre (x_W = 0.8), the base turns in place to the
    # left by 90 deg (0.1 rad per 0.05 s tick, a frame every tick): at the end the camera looks
    # along the wall and sees only its far part; the part beside the body (seen before the turn)
    # is still in the memory, moved by the odometry into the turned base frame (y_B = -0.8).
    status = MonitorStatus()
    yaws = np.linspace(0.0, math.pi / 2, 17)
    for k, yaw in enumerate(yaws):
        t = 0.05 * k
        status = monitor_update(status, command=(0.0, 0.0, 0.0), now=t, pose=(0.0, 0.0, yaw),
                                frame=wall_frame(t, pose_matrix(0.0, 0.0, yaw), wall_x=0.8), params=GO2, X_BC=X_BC,
                                config=CFG)
        assert not status.fault
    P = current_points(status.memory, (0.0, 0.0, math.pi / 2))
    np.testing.assert_allclose(P[:, 1], -0.8, atol=1e-6)  # all on the wall
    last = frame_points_M(wall_frame(0.8, pose_matrix(0.0, 0.0, math.pi / 2), wall_x=0.8),
                          (0.0, 0.0, math.pi / 2), GO2.body_height, CFG)[0]
    assert last[:, 0].min() > 0.3  # the last frame alone sees the wall only ahead of the camera
    assert (np.abs(P[:, 0]) < 0.3).any()  # the memory still has it beside the body
    # A turn to the right, back towards the wall, 0.8 - 0.383 m away, is clear; moved to 5 cm from it, stopped.
    assert decide(P, (0.0, 0.0, -0.8), footprint=FP, limits=GO2.limits, config=CFG).action == CLEAR
    near = P + [0.0, 0.8 - 0.155 - 0.05]
    assert decide(near, (0.0, 0.0, -0.8), footprint=FP, limits=GO2.limits, config=CFG).action == STOP
    # ... and the points expire after memory_time_s.
    late = 0.8 + CFG.memory_time_s + 0.5
    status = monitor_update(status, command=(0.0, 0.0, 0.0), now=late, pose=(0.0, 0.0, math.pi / 2),
                            frame=wall_frame(late, pose_matrix(0.0, 0.0, math.pi / 2), wall_x=50.0), params=GO2,
                            X_BC=X_BC, config=CFG)
    assert len(status.memory.points_M) == 0


def test_the_remembered_wall_stops_the_turn_the_camera_cannot_see():
    # Facing along a wall 5 cm from the left side. The camera (69 deg) sees the wall only from
    # 0.6 m ahead; the part beside the body was seen a metre back (memory frame M at x = -1).
    y_face = 0.155 + 0.05
    seen_from_back = wall_points(y_face, -0.4 + 1.0, 3.0 + 1.0) - [0.0, 0.0]  # x_M = x_W + 1
    mem = PointMemory(points_M=seen_from_back, seen_at=np.zeros(len(seen_from_back)), X_WM=(-1.0, 0.0, 0.0),
                      frame_time=0.0)
    P = current_points(mem, (0.0, 0.0, 0.0))
    assert (np.abs(P[:, 0]) < 0.35).any() and np.allclose(P[:, 1], y_face)  # beside the body now
    assert decide(P, (0.0, 0.0, 0.8), footprint=FP, limits=GO2.limits, config=CFG).action == STOP
    only_in_view = P[P[:, 0] > 0.6]  # what the current frame alone would give
    assert decide(only_in_view, (0.0, 0.0, 0.8), footprint=FP, limits=GO2.limits, config=CFG).action != STOP


def test_depth_dropouts_slow_the_robot_and_count_a_fault():
    X0 = pose_matrix(0.0, 0.0, 0.0)
    status = monitor_update(MonitorStatus(), command=(0.4, 0.0, 0.0), now=0.0, pose=(0.0, 0.0, 0.0),
                            frame=wall_frame(0.0, X0, wall_x=5.0), params=GO2, X_BC=X_BC, config=CFG)
    assert status.decision.action == CLEAR and not status.faults
    good = wall_frame(0.2, X0, wall_x=5.0)
    for kind, depth in (("nan", np.full_like(good.depth, np.nan)), ("zeros", np.zeros_like(good.depth))):
        bad = dataclasses.replace(good, depth=depth)
        s = monitor_update(status, command=(0.4, 0.0, 0.0), now=0.2, pose=(0.0, 0.0, 0.0), frame=bad,
                           params=GO2, X_BC=X_BC, config=CFG)
        assert s.fault == DROPOUT and s.faults == {DROPOUT: 1}, kind
        assert s.decision.action == SLOW and s.decision.command == pytest.approx((0.4 * CFG.fault_slow_factor, 0, 0))
        # A lasting dropout is one fault (onsets), and a good frame clears it.
        s = monitor_update(s, command=(0.4, 0.0, 0.0), now=0.22, pose=(0.0, 0.0, 0.0), frame=bad,
                           params=GO2, X_BC=X_BC, config=CFG)
        assert s.faults == {DROPOUT: 1} and s.decision.action == SLOW
        s = monitor_update(s, command=(0.4, 0.0, 0.0), now=0.4, pose=(0.0, 0.0, 0.0),
                           frame=dataclasses.replace(good, timestamp=0.4), params=GO2, X_BC=X_BC, config=CFG)
        assert s.fault == "" and s.decision.action == CLEAR
    # A missing frame (none newer than frame_timeout_s) slows too; an empty frame counts as a dropout.
    s = status
    for t in np.arange(0.02, 0.5, 0.02):
        s = monitor_update(s, command=(0.4, 0.0, 0.0), now=float(t), pose=(0.0, 0.0, 0.0),
                           frame=wall_frame(0.0, X0, wall_x=5.0), params=GO2, X_BC=X_BC, config=CFG)
    assert s.fault == STALE_FRAME and s.faults == {STALE_FRAME: 1} and s.decision.action == SLOW
    empty = RgbdFrame(depth=np.zeros((0, 0), np.float32), K=good.K, X_WC=good.X_WC, timestamp=0.2)
    s = monitor_update(status, command=(0.4, 0.0, 0.0), now=0.2, pose=(0.0, 0.0, 0.0), frame=empty,
                       params=GO2, X_BC=X_BC, config=CFG)
    assert s.fault == DROPOUT
    # Odometry that jumps or is NaN: a fault, the memory is cleared.
    s = monitor_update(status, command=(0.4, 0.0, 0.0), now=0.02, pose=(3.0, 0.0, 0.0), frame=None,
                       params=GO2, X_BC=X_BC, config=CFG)
    assert s.fault == ODOMETRY and len(s.memory.points_M) == 0 and s.decision.action == SLOW
    assert s.counts()["faults"] == 1


def test_yaml_config_is_typed_and_the_shipped_file_is_the_defaults_enabled():
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    shipped = load_collision_monitor_config(root / "systems/control/collision_monitor.yaml")
    assert shipped == dataclasses.replace(CollisionMonitorConfig(), enabled=True)
    assert load_collision_monitor_config(data="mode: ttc\nttc_s: 1.5\n").ttc_s == 1.5
    with pytest.raises(Exception, match="stop_margn"):
        load_collision_monitor_config(data="stop_margn: 0.1\n")
    assert CollisionMonitorConfig().enabled is False  # off by default (runs on main unchanged)


def test_episode_option_values(tmp_path):
    from evaluation.episode import collision_monitor_config_of

    assert collision_monitor_config_of("on").enabled and not collision_monitor_config_of("off").enabled
    f = tmp_path / "cm.yaml"
    f.write_text("mode: ttc\n")
    c = collision_monitor_config_of(str(f))
    assert c.enabled and c.mode == "ttc"
    with pytest.raises(ValueError, match="on, off or a YAML"):
        collision_monitor_config_of("maybe")
    f.write_text("bogus_key: 1\n")
    with pytest.raises(ValueError, match="bogus_key"):
        collision_monitor_config_of(str(f))


def test_calibration_override_prefix():
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "scripts"))
    import calibrate_navigator

    _, nav = calibrate_navigator.navigator_config_of({"cm.enabled": True, "cm.mode": "ttc"})
    assert nav.collision_monitor.enabled and nav.collision_monitor.mode == "ttc"
    _, nav = calibrate_navigator.navigator_config_of({})
    assert not nav.collision_monitor.enabled


# ------------------------------------------------------------------------------------------
# In closed loop with the simulated station (real contact, the real camera; no map anywhere).

SCENE = textwrap.dedent("""
    format: 1
    name: collision_monitor_test
    target: sofa
    start: {xy: [0.0, 0.0], yaw_deg: 0}
    floor: {min: [-3, -2], max: [5, 2]}
    walls:
      - {start: [-3, 0.30], end: [5, 0.30]}
    objects:
      - {category: cabinet, center: [2.2, -0.7], size: [0.5, 0.8, 0.8]}
      - {category: sofa, center: [-1.0, -1.5], size: [1.0, 0.6, 0.8]}
""")


@pytest.fixture(scope="module")
def station_scenario():
    from scenes.scenario import parse_scenario

    return parse_scenario(SCENE)


def _run(scenario, start_xy, yaw, command_fn, t_end, monitor: bool):
    """Drives the station with a command schedule (a tiny LeafSystem), optionally through the
    monitor; returns (gt events, final pose xy yaw, monitor status or None)."""
    from pydrake.systems.framework import LeafSystem

    from diagrams.station import MakeNavigationStation, SetInitialPose, StationConfig
    from systems.perception.rgbd_sensor import SensorConfig

    class Schedule(LeafSystem):
        def __init__(self):
            super().__init__()
            self.DeclareVectorOutputPort("velocity_command", 3, lambda c, o: o.SetFromVector(command_fn(c.get_time())))

    builder = DiagramBuilder()
    station = builder.AddNamedSystem("station", MakeNavigationStation(scenario, config=StationConfig(
        sensor=SensorConfig(width=96, height=72, rate_hz=5.0))))
    src = builder.AddSystem(Schedule())
    command = src.get_output_port(0)
    dut = None
    if monitor:
        dut = builder.AddNamedSystem("dut", CollisionMonitor(GO2, dataclasses.replace(CFG, pixel_stride=2)))
        builder.Connect(command, dut.GetInputPort("velocity_command_in"))
        builder.Connect(station.GetOutputPort("rgbd"), dut.GetInputPort("rgbd"))
        builder.Connect(station.GetOutputPort("X_WB"), dut.GetInputPort("X_WB"))
        command = dut.GetOutputPort("velocity_command")
    builder.Connect(command, station.GetInputPort("velocity_command"))
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    sctx = station.GetMyMutableContextFromRoot(context)
    SetInitialPose(station, sctx, start_xy, yaw)
    sim = Simulator(diagram, context)
    sim.Initialize()
    sim.AdvanceTo(t_end)
    events = station.GetOutputPort("gt_events").Eval(sctx)
    X = station.GetOutputPort("gt_X_WB").Eval(sctx).GetAsMatrix4()
    status = dut.GetOutputPort("collision_monitor_status").Eval(dut.GetMyContextFromRoot(context)) if dut else None
    return events, (X[0, 3], X[1, 3], math.atan2(X[1, 0], X[0, 0])), status


def test_an_obstacle_no_map_has_seen_stops_the_moving_robot_before_contact(station_scenario):
    # Driving straight at 0.5 m/s at a cabinet (face at x = 1.95) that no map holds.
    def forward(t):
        return np.array([0.5, 0.0, 0.0])

    start = (0.0, -0.7)
    ev, pose, _ = _run(station_scenario, start, 0.0, forward, 4.5, monitor=False)
    assert ev.collisions >= 1  # without the monitor the robot drives into it
    ev, pose, status = _run(station_scenario, start, 0.0, forward, 4.5, monitor=True)
    assert ev.collisions == 0 and not ev.contact_names
    gap = 1.95 - (pose[0] + FP.length / 2)
    assert 0.0 < gap < 0.25  # stopped short of it (slowed first, then stopped)
    c = status.counts()
    assert c["stops"] >= 1 and c["slows"] >= 1 and status.decision.action == STOP
    assert c["reasons"].get("stop_zone", 0) >= 1 and c["reasons"].get("slow_zone", 0) >= 1


def test_a_turn_in_place_beside_a_wall_is_stopped_before_the_box_touches_it(station_scenario):
    # Drive along the wall (face at y = 0.25, the left side 9.5 cm from it: the disc of 0.383 m
    # does not fit), then turn left in place: the front-left corner swings into the wall, which the
    # camera (looking ahead) no longer sees beside the body: the memory has it.
    def schedule(t):
        return np.array([0.3, 0.0, 0.0]) if t < 3.0 else np.array([0.0, 0.0, 0.8])

    start = (-1.8, 0.0)
    ev, pose, _ = _run(station_scenario, start, 0.0, schedule, 5.0, monitor=False)
    assert ev.collisions >= 1
    ev, pose, status = _run(station_scenario, start, 0.0, schedule, 5.0, monitor=True)
    assert ev.collisions == 0
    c = status.counts()
    assert c["stops"] >= 1 and c["slows"] == 0 and status.decision.action == STOP
    assert pose[0] > -1.0  # the drive along the wall (9.5 cm from it) was neither stopped nor slowed
    assert abs(pose[2]) < 0.2  # the turn was stopped at its start


def test_the_episode_result_line_counts_the_interventions_and_off_adds_nothing():
    from pathlib import Path

    from evaluation.episode import EpisodeConfig, run_episode, summary_line
    from scenes.scenario import load_scenario

    sc = load_scenario(Path(__file__).resolve().parent.parent / "scenes/builtin/cat_behind_sofa.yaml")
    on = run_episode(sc, EpisodeConfig(max_steps=3, width=64, height=48, collision_monitor="on"))
    assert on["outcome"] != "error", on.get("message")
    cm = on["collision_monitor"]
    assert cm["enabled"] and {"stops", "slows", "faults", "stop_ticks", "slow_ticks"} <= set(cm)
    assert " cm=stops:" in summary_line(on)
    off = run_episode(sc, EpisodeConfig(max_steps=3, width=64, height=48))
    assert "collision_monitor" not in off and " cm=" not in summary_line(off)


def test_navigator_diagram_exports_the_monitor_after_the_mux_when_enabled():
    from diagrams.navigator import MakeNavigatorDiagram, NavigatorConfig, make_task

    task = make_task("sofa", None)
    on = MakeNavigatorDiagram(task, NavigatorConfig(collision_monitor=CollisionMonitorConfig(enabled=True)))
    assert on.HasOutputPort("collision_monitor_status") and on.HasOutputPort("velocity_command")
    assert on.GetSubsystemByName("nav_collision_monitor") is not None
    assert on.HasInputPort("lidar_scan")  # optional: the L1's scans (left unconnected: the camera only)
    off = MakeNavigatorDiagram(task, NavigatorConfig())
    assert not off.HasOutputPort("collision_monitor_status")


def test_the_unseen_space_guard_stops_a_sweep_into_floor_no_frame_has_shown():
    # Facing a far wall: the frame shows the floor ahead (from ~0.9 m past the camera), the body
    # stands on its own cells; beside the body nothing was seen. Off by default (only seen points).
    cfg = dataclasses.replace(CFG, unseen_action="stop")
    status = MonitorStatus()
    for k, x in enumerate(np.linspace(-1.5, 0.0, 8)):  # driving in: the floor ahead was seen
        t = 0.2 * k
        status = monitor_update(status, command=(0.5, 0.0, 0.0), now=t, pose=(x, 0.0, 0.0),
                                frame=wall_frame(t, pose_matrix(x, 0.0, 0.0), wall_x=4.0), params=GO2,
                                X_BC=X_BC, config=cfg)
    mem, pose = status.memory, (0.0, 0.0, 0.0)
    assert len(mem.free_keys) > 100

    def act(cmd, config=cfg):
        return decide(np.zeros((0, 2)), cmd, footprint=FP, limits=GO2.limits, config=config, memory=mem,
                      pose=pose).action

    assert act((0.5, 0.0, 0.0)) == CLEAR  # ahead: the floor was seen on the way in
    assert act((-0.3, 0.0, 0.0)) == CLEAR  # back where the body stood
    assert act((0.0, 0.3, 0.0)) == STOP  # sideways into space no frame has shown
    assert act((0.0, 0.3, 0.0), dataclasses.replace(cfg, unseen_action="slow")) == SLOW
    assert act((0.0, 0.3, 0.0), CFG) == CLEAR  # the default ignores unseen space


def test_on_the_hardware_station_the_monitor_sits_after_the_mux_before_the_station():
    """Same place as in simulation (ConnectNavigator with safety=False: the station's own
    SafetyFilter follows it); no robot: a fake SDK link and no camera."""
    import sys
    from pathlib import Path

    from diagrams.hardware_station import HardwareStationConfig, MakeHardwareStation
    from diagrams.navigator import AddNavigator, ConnectNavigator, NavigatorConfig, make_task
    from scenes.scenario import load_scenario

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from test_hardware_station import NoCamera, _link

    sc = load_scenario(Path(__file__).resolve().parent.parent / "scenes/builtin/cat_behind_sofa.yaml")
    link, _, _ = _link([0.0])
    try:
        builder = DiagramBuilder()
        station = builder.AddNamedSystem("station", MakeHardwareStation(sc, HardwareStationConfig(), link=link,
                                                                        camera=NoCamera()))
        nav = AddNavigator(builder, make_task(sc.target, sc.instruction),
                           NavigatorConfig(collision_monitor=CollisionMonitorConfig(enabled=True)), GO2, name="nav")
        ConnectNavigator(builder, nav, rgbd=station.GetOutputPort("rgbd"), X_WB=station.GetOutputPort("X_WB"),
                         base_velocity=station.GetOutputPort("base_velocity"),
                         velocity_command=station.GetInputPort("velocity_command"), safety=False)
        diagram = builder.Build()
        monitor = nav["collision_monitor"]
        sources = {(dst.get_name(), int(i)): src.get_name() for (dst, i), (src, _) in diagram.connection_map().items()}
        assert sources[("station", int(station.GetInputPort("velocity_command").get_index()))] == monitor.get_name()
        assert sources[(monitor.get_name(), int(monitor.GetInputPort("velocity_command_in").get_index()))] == \
            "nav_command_mux"
        assert "safety" not in nav  # the station's own SafetyFilter is the last stage
    finally:
        link.close()
