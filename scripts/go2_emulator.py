#!/usr/bin/env python
"""Go2 emulator: this project's simulated Go2 and scene behind the robot's own DDS interfaces.

    python scripts/go2_emulator.py --scenario scenes/builtin/cat_behind_sofa.yaml [--domain 0]

Runs the simulation station (diagrams/station.py, sim) at real-time rate 1 and, on loopback DDS
(systems/go2_sdk.dds_config_xml("lo")):
  - serves the sport service (unitree_sdk2py.rpc.server.Server "sport", API 1.0.0.1) on
    rt/api/sport/request -> response: Move (1008), StopMove (1003), StandUp (1004),
    Damp (1001), BalanceStand (1002); other APIs answer "not implemented" (the SDK's 3203);
  - publishes the sport-mode state (SportModeState_) on rt/sportmodestate at 50 Hz, in the
    odometry frame whose origin is the start pose (like a Go2 that booted there);
  - publishes each rendered camera frame (colour + z16 depth + the ground-truth labels, a
    simulation-only channel) on rt/emulator/rgbd (systems/realsense_source.frame_msg_type),
    which the hardware station pushes into a pyrealsense2 software_device.
Robot-side safety like the real sport mode: a Move older than 0.3 s, StopMove, Damp, or not
standing -> zero velocity. This is the Drake ``hardware_sim`` pattern: the navigator process
cannot tell it from the robot except for the camera transport.

Prints one JSON status line per second (``--quiet`` off) and a final one on exit (SIGTERM/SIGINT).

Ground truth for evaluation (the hardware station has no gt_* ports): ``--gt-out FILE`` appends
JSON lines, flushed as written, so a SIGKILL loses at most the line being written:
  {"kind": "header", "scenario", "segment", "start": [x, y, yaw_rad], "odom_origin": [x, y, yaw_rad], ...}
  {"kind": "sample", "segment", "t" (emulator sim s), "wall" (unix s), "xy" (m, world W),
   "yaw" (rad), "collisions", "hazard_entries", "in_hazard", "hazard_kind"}   every --gt-period
  {"kind": "final", ...}                                              on a clean exit
(``segment`` = this process's id; collision counts are per segment). ``--resume-from FILE``
starts the robot at the last sample of such a file (the odometry origin stays the scenario's
start, as on a robot whose link dropped and came back), so a restart after a kill continues the
same episode. Read it with :func:`read_gt_log`.
"""

from __future__ import annotations

import json
import math
import os
import signal
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402

from evaluation.cli import ArgumentParser, UsageError, fail, load_scenario_arg, parse_resolution  # noqa: E402


class SportEmulatorState:
    """The sport service's view of the robot (thread-safe; handlers run on the SDK's thread)."""

    def __init__(self, move_timeout_s: float = 0.3, standing: bool = True):
        self._lock = threading.Lock()
        self.move_timeout_s = move_timeout_s
        self._command = np.zeros(3)
        self._t_move = -math.inf
        self.standing = standing
        self.counts = {"Move": 0, "StopMove": 0, "StandUp": 0, "Damp": 0, "BalanceStand": 0}
        self.timeouts = 0
        self._timed_out = False

    def on(self, name: str, command=None) -> None:
        with self._lock:
            self.counts[name] += 1
            if name == "Move":
                self._command = np.asarray(command, float)
                self._t_move = time.monotonic()
            elif name == "StopMove":
                self._command = np.zeros(3)
                self._t_move = -math.inf
            elif name == "Damp":
                self.standing = False
                self._command = np.zeros(3)
            elif name in ("StandUp", "BalanceStand"):
                self.standing = True

    def command(self) -> np.ndarray:
        with self._lock:
            stale = time.monotonic() - self._t_move > self.move_timeout_s
            if stale and self._t_move > -math.inf and not self._timed_out:
                self.timeouts += 1
            self._timed_out = stale and self._t_move > -math.inf
            if stale or not self.standing or not np.all(np.isfinite(self._command)):
                return np.zeros(3)
            return self._command.copy()


def read_gt_log(path) -> dict:
    """A --gt-out file -> {"samples": [...], "segments": [segment ids in order], "finals": [...]}.
    A torn last line (the process was killed mid-write) is skipped."""
    samples, segments, finals = [], [], []
    for line in Path(path).read_text().splitlines():
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue
        kind = rec.get("kind")
        if kind == "header":
            segments.append(rec["segment"])
        elif kind == "sample":
            samples.append(rec)
        elif kind == "final":
            finals.append(rec)
    return dict(samples=samples, segments=segments, finals=finals)


def gt_totals(log: dict) -> dict:
    """Collision / hazard counts summed over segments (each segment counts from zero)."""
    last = {}
    for s in log["samples"]:
        last[s["segment"]] = s
    return dict(collisions=sum(s["collisions"] for s in last.values()),
                hazard_entries=sum(s["hazard_entries"] for s in last.values()),
                in_hazard=any(s["in_hazard"] for s in log["samples"]),
                hazard_kind=next((s["hazard_kind"] for s in log["samples"] if s["hazard_kind"]), ""))


def make_sport_server(state: SportEmulatorState):
    from unitree_sdk2py.go2.sport import sport_api as api
    from unitree_sdk2py.rpc.server import Server

    class SportServer(Server):
        def __init__(self):
            super().__init__(api.SPORT_SERVICE_NAME)

        def Init(self):
            self._SetApiVersion(api.SPORT_API_VERSION)
            self._RegistHandler(api.SPORT_API_ID_MOVE, self._move, False)
            for api_id, name in ((api.SPORT_API_ID_STOPMOVE, "StopMove"), (api.SPORT_API_ID_STANDUP, "StandUp"),
                                 (api.SPORT_API_ID_DAMP, "Damp"), (api.SPORT_API_ID_BALANCESTAND, "BalanceStand")):
                self._RegistHandler(api_id, (lambda n: lambda parameter: self._simple(n))(name), False)

        def _move(self, parameter: str):
            p = json.loads(parameter)
            state.on("Move", (float(p["x"]), float(p["y"]), float(p["z"])))
            return 0, ""

        def _simple(self, name: str):
            state.on(name)
            return 0, ""

    server = SportServer()
    server.Init()
    server.Start(False)
    return server


def main(argv=None) -> int:
    ap = ArgumentParser(prog="go2_emulator.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", required=True)
    ap.add_argument("--domain", type=int, default=0, help="DDS domain id (the Go2 uses 0)")
    ap.add_argument("--interface", default="lo", help="network interface (default: loopback)")
    ap.add_argument("--resolution", default="320x240", help="camera WxH (a D435i streams 640x480)")
    ap.add_argument("--state-rate", type=float, default=50.0, help="sport-mode state rate (Hz)")
    ap.add_argument("--realtime", type=float, default=1.0, help="real-time rate (1 = the robot)")
    ap.add_argument("--duration", type=float, default=0.0, help="stop after this many sim seconds (0 = run)")
    ap.add_argument("--no-labels", action="store_true", help="do not ship the ground-truth label image")
    ap.add_argument("--lidar", action="store_true", help="also publish the simulated L1 LiDAR's cloud (PointCloud2 in "
                    "the odometry frame on rt/utlidar/cloud_deskewed, systems/robot/go2_lidar.py)")
    ap.add_argument("--quiet", action="store_true")
    ap.add_argument("--gt-out", default="", help="append the ground-truth trajectory here (JSON lines)")
    ap.add_argument("--gt-period", type=float, default=0.1, help="ground-truth sample period (sim s)")
    ap.add_argument("--resume-from", default="", help="start at the last pose of this --gt-out file")
    args = ap.parse_args(argv)
    try:  # before DDS or the station (evaluation/cli.py: one line, exit 2)
        scenario = load_scenario_arg(args.scenario)
        w, h = parse_resolution(args.resolution)
    except UsageError as e:
        return fail("go2_emulator.py", e)

    from pydrake.systems.analysis import Simulator

    from diagrams.station import MakeNavigationStation, SetInitialPose, SetStartPose, StationConfig
    from systems.robot.go2_sdk import SPORT_STATE_TOPIC, init_dds, planar_X, world_to_state
    from systems.robot.realsense_source import FRAME_TOPIC, encode_frame, frame_msg_type
    from systems.perception.rgbd_sensor import SensorConfig

    from systems.perception.lidar import SimulatedLidarConfig

    station = MakeNavigationStation(scenario, config=StationConfig(sensor=SensorConfig(width=w, height=h),
                                                                   lidar=SimulatedLidarConfig(enabled=args.lidar)))
    context = station.CreateDefaultContext()
    SetStartPose(station, context, scenario)
    X_WO = planar_X(*scenario.start.xy, math.radians(scenario.start.yaw_deg))
    start = [float(scenario.start.xy[0]), float(scenario.start.xy[1]), math.radians(scenario.start.yaw_deg)]
    if args.resume_from and Path(args.resume_from).exists():
        samples = read_gt_log(args.resume_from)["samples"]
        if samples:
            start = [*samples[-1]["xy"], samples[-1]["yaw"]]
            SetInitialPose(station, context, start[:2], start[2])
    gt_file = None
    if args.gt_out:
        Path(args.gt_out).parent.mkdir(parents=True, exist_ok=True)
        gt_file = open(args.gt_out, "a", buffering=1)  # line-buffered: one flushed line per sample
        gt_file.write(json.dumps(dict(kind="header", scenario=scenario.name, segment=os.getpid(), start=start,
                                      odom_origin=[float(X_WO[0, 3]), float(X_WO[1, 3]),
                                                   math.radians(scenario.start.yaw_deg)],
                                      wall=time.time(), units="m, rad, s; world frame W")) + "\n")

    init_dds(args.domain, args.interface)
    from unitree_sdk2py.core.channel import ChannelPublisher
    from unitree_sdk2py.idl.default import unitree_go_msg_dds__SportModeState_
    from unitree_sdk2py.idl.unitree_go.msg.dds_ import SportModeState_

    sport = SportEmulatorState()
    make_sport_server(sport)
    state_pub = ChannelPublisher(SPORT_STATE_TOPIC, SportModeState_)
    state_pub.Init()
    frame_pub = ChannelPublisher(FRAME_TOPIC, frame_msg_type())
    frame_pub.Init()
    lidar_pub = None
    if args.lidar:
        from unitree_sdk2py.idl.sensor_msgs.msg.dds_ import PointCloud2_

        from systems.robot.go2_lidar import LIDAR_TOPIC, encode_pointcloud2
        lidar_pub = ChannelPublisher(LIDAR_TOPIC, PointCloud2_)
        lidar_pub.Init()
    last_scan_t = -1.0
    scans = 0
    X_OW = np.linalg.inv(X_WO)

    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())

    cmd_port = station.GetInputPort("velocity_command")
    cmd_port.FixValue(context, np.zeros(3))
    simulator = Simulator(station, context)
    simulator.set_target_realtime_rate(args.realtime)
    simulator.Initialize()
    dt = 1.0 / args.state_rate
    last_frame_t = -1.0
    frames = 0
    t_print = time.monotonic()
    msg = unitree_go_msg_dds__SportModeState_()
    next_gt = 0.0

    def gt_sample(now, X_WB):
        ev = station.GetOutputPort("gt_events").Eval(context)
        gt_file.write(json.dumps(dict(
            kind="sample", segment=os.getpid(), t=round(now, 4), wall=time.time(),
            xy=[float(X_WB[0, 3]), float(X_WB[1, 3])], yaw=math.atan2(X_WB[1, 0], X_WB[0, 0]),
            collisions=int(ev.collisions), hazard_entries=int(ev.hazard_entries), in_hazard=bool(ev.in_hazard),
            hazard_kind=ev.hazard_kind or "")) + "\n")
    while not stop.is_set():
        t = context.get_time()
        if args.duration and t >= args.duration:
            break
        cmd_port.FixValue(context, sport.command())
        simulator.AdvanceTo(t + dt)
        X_WB = station.GetOutputPort("X_WB").Eval(context).GetAsMatrix4()
        v_B = station.GetOutputPort("base_velocity").Eval(context)
        position, rpy, velocity, yaw_speed = world_to_state(X_WB, v_B, X_WO)
        now = context.get_time()
        if gt_file is not None and now >= next_gt - 1e-9:
            gt_sample(now, X_WB)
            next_gt = now + args.gt_period
        msg.stamp.sec, msg.stamp.nanosec = int(now), int((now % 1.0) * 1e9)
        msg.position, msg.imu_state.rpy, msg.velocity, msg.yaw_speed = position, rpy, velocity, float(yaw_speed)
        msg.mode = 1 if sport.standing else 0
        state_pub.Write(msg)
        frame = station.GetOutputPort("rgbd").Eval(context)
        if frame.valid and frame.timestamp != last_frame_t:
            last_frame_t = frame.timestamp
            frames += 1
            frame_pub.Write(encode_frame(frame, frames, with_labels=not args.no_labels))
        if lidar_pub is not None:
            scan = station.GetOutputPort("lidar_scan").Eval(context)
            if scan.valid and scan.timestamp != last_scan_t:  # into the odometry frame, as the Go2 deskews it
                last_scan_t = scan.timestamp
                scans += 1
                X_OB = X_OW @ np.asarray(scan.X_WB, float)
                P_O = np.asarray(scan.points_B, float) @ X_OB[:3, :3].T + X_OB[:3, 3]
                lidar_pub.Write(encode_pointcloud2(P_O, frame_id="odom", stamp_s=scan.timestamp))
        if not args.quiet and time.monotonic() - t_print > 1.0:
            t_print = time.monotonic()
            print(json.dumps(dict(t=round(now, 2), xy=[round(float(x), 3) for x in X_WB[:2, 3]],
                                  frames=frames, counts=sport.counts, move_timeouts=sport.timeouts)), flush=True)
    final = dict(final=True, t=round(context.get_time(), 2), frames=frames, scans=scans, counts=sport.counts,
                 move_timeouts=sport.timeouts)
    if gt_file is not None:
        gt_sample(context.get_time(), station.GetOutputPort("X_WB").Eval(context).GetAsMatrix4())
        gt_file.write(json.dumps(dict(kind="final", segment=os.getpid(), **final)) + "\n")
        gt_file.close()
    print(json.dumps(final), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
