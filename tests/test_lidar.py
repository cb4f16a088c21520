"""The Go2's L1 LiDAR in simulation (systems/perception/lidar.py) and the collision monitor's use
of its scans: cube-face geometry against hand-computed values, points of synthetic depth images,
the rendered scan of a known scene, and closed loop: a low obstacle the head camera cannot see is
stopped for by the monitor only with the LiDAR."""

import dataclasses
import math
import textwrap

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem

from models.go2.params import LidarMount, load_go2_params
from systems.control.collision_monitor import (STALE_SCAN, CollisionMonitor, CollisionMonitorConfig, MonitorStatus,
                                               current_points, monitor_update, scan_points_M)
from systems.perception.lidar import (DEFAULT_FACES, FACES, LidarRays, SimulatedLidarConfig, face_rays,
                                      face_rotation, scan_points)
from systems.types import LidarScan

GO2 = load_go2_params()
MOUNT = GO2.lidar


def test_face_rotations_are_right_handed_and_look_where_named():
    for face in FACES:
        R = face_rotation(face)
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
    axes = {f: face_rotation(f)[:, 2] for f in FACES}  # the optical axis z_C in B
    np.testing.assert_allclose(axes["forward"], [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(axes["left"], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(axes["right"], [0, -1, 0], atol=1e-12)
    np.testing.assert_allclose(axes["down"], [0, 0, -1], atol=1e-12)
    np.testing.assert_allclose(axes["up"], [0, 0, 1], atol=1e-12)
    # The forward face: image right is the robot's right, image down is down.
    np.testing.assert_allclose(face_rotation("forward")[:, 0], [0, -1, 0], atol=1e-12)
    np.testing.assert_allclose(face_rotation("forward")[:, 1], [0, 0, -1], atol=1e-12)
    # Tilting the axis down by 30 deg tilts the forward face's axis down by 30 deg.
    z = face_rotation("forward", 30.0)[:, 2]
    np.testing.assert_allclose(z, [math.cos(math.radians(30)), 0, -math.sin(math.radians(30))], atol=1e-12)


def test_the_hemisphere_keeps_the_forward_face_and_half_of_each_side_face():
    n = 8
    mount = LidarMount()
    counts = {f: int(face_rays(f, n, mount)[1].sum()) for f in FACES}
    assert counts == {"forward": 64, "left": 32, "right": 32, "down": 32, "up": 32}
    d_B, inside = face_rays("left", n, mount)
    assert np.all(d_B[inside, 0] > 0) and np.all(d_B[~inside, 0] < 0)  # in front of the mount's plane only


def test_points_of_a_wall_one_metre_ahead_are_hand_computed():
    n = 16
    mount = LidarMount()
    rays = LidarRays.build(["forward", "down"], n, mount)
    wall = np.full((n, n), 1.0, np.float32)  # forward face: every pixel 1 m along x
    floor = np.full((n, n), mount.z, np.float32)  # down face: the floor mount.z below
    P = scan_points([wall, floor], rays, mount)
    fwd, dn = P[:n * n], P[n * n:]
    np.testing.assert_allclose(fwd[:, 0], mount.x + 1.0, atol=1e-6)
    assert abs(fwd[:, 1].mean()) < 1e-6 and fwd[:, 2].mean() == pytest.approx(mount.z, abs=1e-6)
    assert fwd[:, 1].min() == pytest.approx(-(1 - 1 / n), abs=1e-6)  # the edge pixel's centre at 45 deg less half a pixel
    np.testing.assert_allclose(dn[:, 2], 0.0, atol=1e-6)  # the floor, in front of the mount only
    assert len(dn) == n * n // 2 and np.all(dn[:, 0] > mount.x)
    # No return (0, inf, NaN) and returns beyond range_max are dropped.
    bad = wall.copy()
    bad[0, 0], bad[0, 1], bad[0, 2] = 0.0, np.inf, np.nan
    bad[1, :] = mount.range_max + 1.0
    assert len(scan_points([bad, floor], rays, mount)) == len(P) - 3 - n


def test_scan_points_enter_the_monitor_memory_in_the_odometry_frame():
    cfg = CollisionMonitorConfig(enabled=True, frame_timeout_s=10.0)  # no camera frames in this test
    X = np.eye(4)
    X[:2, 3] = [1.0, 2.0]  # the base at (1, 2), yaw 0, at capture
    pts = np.array([[0.8, 0.0, 0.2], [0.8, 0.1, 0.01], [0.8, 0.2, 0.9], [9.0, 0.0, 0.2]], np.float32)
    P, X_WM = scan_points_M(LidarScan(points_B=pts, X_WB=X, timestamp=1.0), GO2.body_height, cfg)
    np.testing.assert_allclose(P, [[0.8, 0.0]], atol=1e-6)  # floor, overhead and far points dropped
    assert X_WM == pytest.approx((1.0, 2.0, 0.0))
    st = monitor_update(MonitorStatus(), command=(0.0, 0.0, 0.0), now=1.0, pose=(1.0, 2.0, 0.0), frame=None,
                        params=GO2, X_BC=GO2.camera.X_BC(), config=cfg,
                        scan=LidarScan(points_B=pts, X_WB=X, timestamp=1.0))
    assert st.scans == 1
    # Seen from the base moved 0.5 m forward, the point is 0.3 m ahead.
    np.testing.assert_allclose(current_points(st.memory, (1.5, 2.0, 0.0)), [[0.3, 0.0]], atol=1e-6)
    # A scan port that stops delivering is a fault; the same scan is taken in once.
    later = monitor_update(st, command=(0.3, 0.0, 0.0), now=1.5, pose=(1.0, 2.0, 0.0), frame=None, params=GO2,
                           X_BC=GO2.camera.X_BC(), config=cfg,
                           scan=LidarScan(points_B=pts, X_WB=X, timestamp=1.0))
    assert later.scans == 1 and later.fault == STALE_SCAN and later.faults == {STALE_SCAN: 1}
    # Malformed scans neither raise nor add points.
    for bad in (LidarScan(points_B=np.zeros((3, 2)), X_WB=X, timestamp=2.0),
                LidarScan(points_B=pts, X_WB=np.full((4, 4), np.nan), timestamp=2.0)):
        st2 = monitor_update(st, command=(0.0, 0.0, 0.0), now=2.0, pose=(1.0, 2.0, 0.0), frame=None, params=GO2,
                             X_BC=GO2.camera.X_BC(), config=cfg, scan=bad)
        assert len(st2.memory.points_M) == 1


# ------------------------------------------------------------------------------------------
# Rendered by Drake, in the simulated station.

SCENE = textwrap.dedent("""
    format: 1
    name: lidar_test
    target: sofa
    start: {xy: [0.0, 0.0], yaw_deg: 0}
    floor: {min: [-3, -2], max: [5, 2]}
    walls:
      - {start: [-3, 0.30], end: [5, 0.30]}
    objects:
      - {category: cabinet, center: [2.2, -0.7], size: [0.5, 0.8, 0.8]}
      - {category: backpack, center: [0.75, -1.5], size: [0.3, 0.3, 0.15]}
      - {category: sofa, center: [-1.0, -1.5], size: [1.0, 0.6, 0.8]}
""")


@pytest.fixture(scope="module")
def scenario():
    from scenes.scenario import parse_scenario

    return parse_scenario(SCENE)


def _station(scenario, lidar: bool):
    from diagrams.station import MakeNavigationStation, StationConfig
    from systems.perception.rgbd_sensor import SensorConfig

    return MakeNavigationStation(scenario, config=StationConfig(
        sensor=SensorConfig(width=96, height=72, rate_hz=5.0), lidar=SimulatedLidarConfig(enabled=lidar)))


def test_the_rendered_scan_sees_the_cabinet_face_and_the_wall_beside_the_robot(scenario):
    from diagrams.station import SetInitialPose

    station = _station(scenario, lidar=True)
    assert station.HasOutputPort("lidar_scan") and not _station(scenario, lidar=False).HasOutputPort("lidar_scan")
    ctx = station.CreateDefaultContext()
    station.GetInputPort("velocity_command").FixValue(ctx, np.zeros(3))
    SetInitialPose(station, ctx, (0.0, -0.7), 0.0)
    sim = Simulator(station, ctx)
    sim.Initialize()
    scan = station.GetOutputPort("lidar_scan").Eval(ctx)
    assert scan.valid and scan.source == "sim_vtk" and scan.X_WB[1, 3] == pytest.approx(-0.7)
    P = scan.points_B.astype(float)
    assert len(P) > 1000 and np.all(P[:, 0] > MOUNT.x - 1e-6)  # a forward hemisphere
    # The cabinet's face at x = 1.95 (body y -0.4..0.4, up to 0.8 m).
    cab = P[(np.abs(P[:, 1]) < 0.3) & (P[:, 2] > 0.1) & (P[:, 2] < 0.7) & (P[:, 0] < 3.0)]
    assert len(cab) > 20 and cab[:, 0].min() == pytest.approx(1.95, abs=0.02) and np.all(cab[:, 0] > 1.93)
    # The wall's face beside the robot (y = 0.25 world, 0.95 to the left), within the left face.
    wall = P[(P[:, 0] < 1.0) & (P[:, 1] > 0.5) & (P[:, 2] > 0.1)]
    assert len(wall) > 20 and np.median(wall[:, 1]) == pytest.approx(0.95, abs=0.02)
    # The scan is taken at the mount's rate.
    sim.AdvanceTo(1.05)
    assert station.GetOutputPort("lidar_scan").Eval(ctx).timestamp == pytest.approx(1.0)


def _drive(scenario, command, t_end, *, monitor: bool, lidar: bool):
    """Drives the station (start (0, -1.5), facing +x) through the monitor; returns (collisions,
    final x, monitor status)."""
    from diagrams.station import SetInitialPose

    class Const(LeafSystem):
        def __init__(self):
            super().__init__()
            self.DeclareVectorOutputPort("velocity_command", 3, lambda c, o: o.SetFromVector(np.asarray(command)))

    builder = DiagramBuilder()
    station = builder.AddNamedSystem("station", _station(scenario, lidar))
    cmd = builder.AddSystem(Const()).get_output_port(0)
    dut = None
    if monitor:
        dut = builder.AddNamedSystem("dut", CollisionMonitor(GO2, CollisionMonitorConfig(enabled=True, pixel_stride=2)))
        builder.Connect(cmd, dut.GetInputPort("velocity_command_in"))
        builder.Connect(station.GetOutputPort("rgbd"), dut.GetInputPort("rgbd"))
        builder.Connect(station.GetOutputPort("X_WB"), dut.GetInputPort("X_WB"))
        if lidar:
            builder.Connect(station.GetOutputPort("lidar_scan"), dut.GetInputPort("lidar_scan"))
        cmd = dut.GetOutputPort("velocity_command")
    builder.Connect(cmd, station.GetInputPort("velocity_command"))
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    sctx = station.GetMyMutableContextFromRoot(context)
    SetInitialPose(station, sctx, (0.0, -1.5), 0.0)
    sim = Simulator(diagram, context)
    sim.Initialize()
    sim.AdvanceTo(t_end)
    events = station.GetOutputPort("gt_events").Eval(sctx)
    x = station.GetOutputPort("gt_X_WB").Eval(sctx).translation()[0]
    status = dut.GetOutputPort("collision_monitor_status").Eval(dut.GetMyContextFromRoot(context)) if dut else None
    return events.collisions, x, status


def test_a_low_obstacle_the_camera_cannot_see_is_stopped_for_only_with_the_lidar(scenario):
    # A 0.15 m backpack 0.25 m ahead of the nose (face at x = 0.6): the head camera (0.45 m high at
    # x = 0.3, 27 deg below its axis at most) sees nothing of it nearer than ~0.6 m, so the
    # camera-only monitor drives into it; the L1 at the chin sees it and the monitor stops short.
    forward = (0.4, 0.0, 0.0)
    assert _drive(scenario, forward, 3.0, monitor=False, lidar=False)[0] >= 1
    collisions, _, status = _drive(scenario, forward, 3.0, monitor=True, lidar=False)
    assert collisions >= 1 and status.stops == 0 and status.scans == 0  # the camera-only monitor never saw it
    collisions, x, status = _drive(scenario, forward, 3.0, monitor=True, lidar=True)
    assert collisions == 0 and status.stops >= 1 and status.scans >= 25
    gap = 0.6 - (x + GO2.footprint.length / 2)
    assert 0.0 < gap < 0.25  # stopped short of it
    assert not status.faults  # 10 Hz scans: no stale_scan


def test_the_lidar_is_built_only_for_the_monitor_and_default_faces_leave_out_up():
    assert "up" not in DEFAULT_FACES and set(DEFAULT_FACES) < set(FACES)
    with pytest.raises(ValueError, match="lidar faces"):
        SimulatedLidarConfig(faces=["sideways"])
    from evaluation.episode import EpisodeConfig, run_episode
    from pathlib import Path

    from scenes.scenario import load_scenario

    sc = load_scenario(Path(__file__).resolve().parent.parent / "scenes/builtin/cat_behind_sofa.yaml")
    on = run_episode(sc, EpisodeConfig(max_steps=2, width=64, height=48, collision_monitor="on"))
    assert on["outcome"] != "error", on.get("message")
    assert on["collision_monitor"]["lidar"] is True and on["collision_monitor"]["scans"] >= 10


# ------------------------------------------------------------------------------------------
# On the robot: the L1's PointCloud2 (systems/robot/go2_lidar.py), in the published layout.

def _cloud(points, *, extra_fields=True, bigendian=False, fields=("x", "y", "z"), height=1, pad_rows=0):
    """A sensor_msgs/PointCloud2 in unitree_sdk2py's IDL types: x, y, z FLOAT32 at offsets 0/4/8
    (+ intensity FLOAT32 at 12 and a 4-byte pad: point_step 20, as a Velodyne-style L1 cloud)."""
    from unitree_sdk2py.idl.sensor_msgs.msg.dds_ import PointCloud2_, PointField_
    from unitree_sdk2py.idl.std_msgs.msg.dds_ import Header_
    from unitree_sdk2py.idl.builtin_interfaces.msg.dds_ import Time_

    P = np.asarray(points, np.float32)
    step = 20 if extra_fields else 12
    rec = np.zeros((len(P), step // 4), (">f4" if bigendian else "<f4"))
    rec[:, :3] = P
    if extra_fields:
        rec[:, 3] = 7.0
    width = len(P) // height
    row = step * width
    raw = rec.tobytes()
    data = b"".join(raw[r * row:(r + 1) * row] + b"\0" * pad_rows for r in range(height))
    offs = {"x": 0, "y": 4, "z": 8}
    flds = [PointField_(name=n, offset=offs[n], datatype=7, count=1) for n in fields]
    if extra_fields:
        flds.append(PointField_(name="intensity", offset=12, datatype=7, count=1))
    return PointCloud2_(header=Header_(stamp=Time_(sec=1, nanosec=0), frame_id="odom"), height=height, width=width,
                        fields=flds, is_bigendian=bigendian, point_step=step, row_step=row + pad_rows,
                        data=list(data), is_dense=False)


def test_pointcloud2_decoding_of_the_published_layout():
    from systems.robot.go2_lidar import decode_pointcloud2

    P = [[1.0, 2.0, 0.3], [np.nan, 0.0, 0.0], [-0.5, 0.25, 0.1], [4.0, -1.0, 0.0]]
    np.testing.assert_allclose(decode_pointcloud2(_cloud(P)), [P[0], P[2], P[3]], atol=1e-6)  # NaN dropped
    np.testing.assert_allclose(decode_pointcloud2(_cloud(P, bigendian=True)), [P[0], P[2], P[3]], atol=1e-6)
    np.testing.assert_allclose(decode_pointcloud2(_cloud(P, extra_fields=False, height=2, pad_rows=4)),
                               [P[0], P[2], P[3]], atol=1e-6)  # two rows, row_step with padding
    with pytest.raises(ValueError, match="without field"):
        decode_pointcloud2(_cloud(P, fields=("x", "y")))
    short = _cloud(P)
    short.data = short.data[:-5]
    with pytest.raises(ValueError, match="short of"):
        decode_pointcloud2(short)
    with pytest.raises(ValueError, match="over the limit"):
        decode_pointcloud2(_cloud(P), max_points=3)


def test_the_robot_lidar_source_turns_odometry_frame_clouds_into_base_frame_scans():
    from pydrake.math import RigidTransform, RotationMatrix

    from systems.robot.go2_lidar import Go2LidarConfig, Go2LidarLink, Go2LidarSource

    handlers = []
    link = Go2LidarLink(Go2LidarConfig(enabled=True), subscribe=lambda h: handlers.append(h))
    cfg = Go2LidarConfig(enabled=True, world_from_odom=(1.0, 0.0, math.pi / 2))  # O at (1, 0), turned 90 deg in W
    src = Go2LidarSource(link, cfg, MOUNT)
    ctx = src.CreateDefaultContext()
    # The base at (1, 1) in W, facing +y (W), i.e. at (1, 0) in O facing O's +x.
    src.GetInputPort("X_WB").FixValue(ctx, RigidTransform(RotationMatrix.MakeZRotation(math.pi / 2), [1.0, 1.0, 0.0]))
    sim = Simulator(src, ctx)
    sim.Initialize()
    sim.AdvanceTo(0.03)  # the tick at 0: no cloud yet, nothing
    assert not src.GetOutputPort("lidar_scan").Eval(ctx).valid
    handlers[0](_cloud([[2.5, 0.0, 0.2]]))  # 1.5 m ahead of the base in O
    handlers[0](_cloud([[2.5, 0.0, 0.2]], fields=("x",)))  # malformed: counted, the previous cloud kept
    assert link.stats().messages == 2 and link.stats().refused == 1 and "without field" in link.stats().last_error
    sim.AdvanceTo(0.07)  # the tick at 0.05 takes it
    scan = src.GetOutputPort("lidar_scan").Eval(ctx)
    assert scan.valid and scan.timestamp == pytest.approx(0.05) and scan.source == "go2_utlidar"
    np.testing.assert_allclose(scan.points_B, [[1.5, 0.0, 0.2]], atol=1e-6)
    sim.AdvanceTo(0.12)  # the same cloud again at 0.10: the scan is not renewed
    assert src.GetOutputPort("lidar_scan").Eval(ctx).timestamp == pytest.approx(0.05)
    with pytest.raises(ValueError, match="lidar frame"):
        Go2LidarConfig(frame="map")


def test_on_the_hardware_station_the_l1_feeds_the_monitor():
    """The hardware station with a LiDAR link (fake subscription, fake SDK link, no camera)
    exports lidar_scan; ConnectNavigator wires it into the monitor."""
    import sys
    from pathlib import Path

    from diagrams.hardware_station import HardwareStationConfig, MakeHardwareStation
    from diagrams.navigator import AddNavigator, ConnectNavigator, NavigatorConfig, make_task
    from scenes.scenario import load_scenario
    from systems.robot.go2_lidar import Go2LidarConfig, Go2LidarLink

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from test_hardware_station import NoCamera, _link

    sc = load_scenario(Path(__file__).resolve().parent.parent / "scenes/builtin/cat_behind_sofa.yaml")
    link, _, _ = _link([0.0])
    try:
        plain = MakeHardwareStation(sc, HardwareStationConfig(), link=link, camera=NoCamera())
        assert not plain.HasOutputPort("lidar_scan")  # off by default: nothing subscribed
        lidar_link = Go2LidarLink(Go2LidarConfig(enabled=True), subscribe=lambda h: h)
        builder = DiagramBuilder()
        station = builder.AddNamedSystem("station", MakeHardwareStation(
            sc, HardwareStationConfig(lidar=Go2LidarConfig(enabled=True)), link=link, camera=NoCamera(),
            lidar_link=lidar_link))
        nav = AddNavigator(builder, make_task(sc.target, sc.instruction),
                           NavigatorConfig(collision_monitor=CollisionMonitorConfig(enabled=True)), GO2, name="nav")
        ConnectNavigator(builder, nav, rgbd=station.GetOutputPort("rgbd"), X_WB=station.GetOutputPort("X_WB"),
                         base_velocity=station.GetOutputPort("base_velocity"),
                         velocity_command=station.GetInputPort("velocity_command"), safety=False,
                         lidar_scan=station.GetOutputPort("lidar_scan"))
        diagram = builder.Build()
        monitor = nav["collision_monitor"]
        sources = {(dst.get_name(), int(i)): src.get_name() for (dst, i), (src, _) in diagram.connection_map().items()}
        assert sources[(monitor.get_name(), int(monitor.GetInputPort("lidar_scan").get_index()))] == "station"
    finally:
        link.close()
