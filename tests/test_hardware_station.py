"""Hardware path (issue 7): Go2 SDK link + its watchdog (fake client), the hardware station's
ports, the RealSense software-device read path, the emulator's frame message, and the full
DDS loop against the Go2 emulator (kill + restart)."""

import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from diagrams.hardware_station import HardwareStationConfig, MakeHardwareStation
from diagrams.station import MakeNavigationStation
from scenes.scenario import load_scenario
from models.go2.params import load_go2_params
from systems.robot.go2_sdk import (Go2Link, Go2SdkConfig, move_or_stop, planar_X, state_to_world, world_to_state)
from systems.types import RgbdFrame

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = ROOT / "scenes/builtin/cat_behind_sofa.yaml"
LIMITS = load_go2_params().limits


class FakeClient:
    def __init__(self):
        self.calls = []

    def Move(self, vx, vy, wz):
        self.calls.append(("Move", vx, vy, wz))
        return 0

    def StopMove(self):
        self.calls.append(("StopMove",))
        return 0

    def names(self):
        return [c[0] for c in self.calls]


class FakeState:
    class _Stamp:
        sec, nanosec = 1, 0

    class _Imu:
        rpy = [0.0, 0.0, 0.5]

    stamp, imu_state = _Stamp(), _Imu()
    position, velocity, yaw_speed = [1.0, 2.0, 0.3], [0.2, 0.0, 0.0], 0.1


def _link(now):
    client = FakeClient()
    handlers = []
    link = Go2Link(Go2SdkConfig(command_period=1e9), LIMITS, client=client,
                   subscribe=lambda h: handlers.append(h), clock=lambda: now[0])
    link._closed = True  # drive step() by hand (the thread exits after its first tick)
    link._thread.join(2.0)
    client.calls.clear()
    link._last_sent = ""  # forget the thread's tick
    return link, client, handlers[0]


def test_odometry_round_trip():
    X_WO = planar_X(1.0, 1.0, 0.7)
    X_WB, v_B = state_to_world([0.5, -0.2, 0.0], [0, 0, 0.3], [0.1, 0.2, 0.0], 0.4, X_WO)
    p, rpy, v, wz = world_to_state(X_WB, v_B, X_WO)
    np.testing.assert_allclose(p[:2], [0.5, -0.2], atol=1e-12)
    np.testing.assert_allclose([rpy[2], *v[:2], wz], [0.3, 0.1, 0.2, 0.4], atol=1e-12)
    assert math.isclose(math.atan2(X_WB[1, 0], X_WB[0, 0]), 1.0)


def test_link_moves_clamped_and_stops_on_each_watchdog_fault():
    now = [100.0]
    link, client, on_state = _link(now)
    assert link.step() == "stop" and client.names() == ["StopMove"]  # nothing yet: stop, once
    assert link.step() == "stop" and client.names() == ["StopMove"]
    f0 = dict(link.stats().faults)  # start-up: never fed counts one onset of each
    on_state(FakeState())
    link.post_command([5.0, 0.0, 0.2])
    assert link.step() == "move"
    assert client.calls[-1] == ("Move", LIMITS.vx_max, 0.0, 0.2)
    # Fault 1: the Drake loop stops posting commands for > 0.3 s.
    now[0] += 0.31
    on_state(FakeState())
    assert link.step() == "stop" and client.names()[-1] == "StopMove"
    assert link.stats().faults.get("command_timeout") == f0.get("command_timeout", 0) + 1
    link.post_command([0.3, 0.0, 0.0])
    assert link.step() == "move"
    # Fault 2: the robot's state topic goes silent for > 0.3 s.
    now[0] += 0.2
    link.post_command([0.3, 0.0, 0.0])
    link.step()
    now[0] += 0.15
    link.post_command([0.3, 0.0, 0.0])
    assert link.step() == "stop" and link.stats().stopped_reason == "state_timeout"
    assert link.stats().faults.get("state_timeout") == f0.get("state_timeout", 0) + 1
    on_state(FakeState())
    assert link.step() == "move"
    # A zero command (navigator STOP) is StopMove, sent once; close() ends in StopMove too.
    link.post_command([0.0, 0.0, 0.0])
    n = len(client.calls)
    link.step(), link.step()
    assert client.names()[n:] == ["StopMove"]
    link.close()
    assert client.names()[-1] == "StopMove"
    assert move_or_stop(np.array([0.0, 0.0, 0.01])) == "move"


class NoCamera:
    def poll(self, timeout_ms=0):
        return None


def test_hardware_station_ports_are_the_sim_ports_minus_gt():
    sc = load_scenario(SCENARIO)
    now = [0.0]
    link, client, on_state = _link(now)
    hw = MakeHardwareStation(sc, HardwareStationConfig(), link=link, camera=NoCamera())
    sim = MakeNavigationStation(sc)

    def names(d, n, get):
        return sorted(get(i).get_name() for i in range(n(d)))
    sim_out = [p for p in names(sim, lambda d: d.num_output_ports(), sim.get_output_port) if not p.startswith("gt_")]
    assert names(hw, lambda d: d.num_output_ports(), hw.get_output_port) == sim_out
    assert names(hw, lambda d: d.num_input_ports(), hw.get_input_port) == \
        names(sim, lambda d: d.num_input_ports(), sim.get_input_port)
    # No camera frames: the in-diagram watchdog stops the command (sensor_timeout).
    ctx = hw.CreateDefaultContext()
    hw.GetInputPort("velocity_command").FixValue(ctx, [0.4, 0.0, 0.0])
    Simulator(hw, ctx).AdvanceTo(0.6)
    status = hw.GetSubsystemByName("safety").GetOutputPort("safety_status").Eval(
        hw.GetSubsystemByName("safety").GetMyContextFromRoot(ctx))
    assert status.stopped and status.reason == "sensor_timeout"
    assert link._command.tolist() == [0.0, 0.0, 0.0]


def test_software_device_read_back():
    pytest.importorskip("pyrealsense2")
    from systems.robot.realsense_source import SoftwareCamera, arrays_to_rgbd
    K = np.array([[210.0, 0, 161.0], [0, 211.0, 119.0], [0, 0, 1]])
    dut = SoftwareCamera(320, 240, K)
    rgb = np.random.default_rng(0).integers(0, 255, (240, 320, 3), dtype=np.uint8)
    z16 = np.full((240, 320), 1500, np.uint16)
    z16[:, :40] = 0  # invalid strip
    out = None
    for i in range(1, 6):
        dut.push(rgb, z16, i, 33.3 * i)
        out = dut.poll(500) or out
    assert out is not None
    np.testing.assert_allclose(out["K"], K)  # intrinsics from the stream profile
    assert np.array_equal(out["rgb"], rgb)
    frame = arrays_to_rgbd(out, np.eye(4), 1.0)
    assert frame.depth.dtype == np.float32 and frame.labels.shape == (0, 0)
    assert np.allclose(frame.depth[120, 200], 1.5, atol=1e-3)  # aligned, in metres
    assert (frame.depth[:, :30] == 0).all()
    dut.close()


def test_frame_message_round_trip():
    pytest.importorskip("cyclonedds")
    from systems.robot.realsense_source import decode_frame, encode_frame, frame_msg_type
    depth = np.full((4, 5), 2.0, np.float32)
    depth[0, 0] = np.nan
    f = RgbdFrame(rgb=np.full((4, 5, 3), 7, np.uint8), depth=depth, labels=np.arange(20, dtype=np.int32).reshape(4, 5),
                  K=np.array([[5.0, 0, 2.5], [0, 5.0, 2.0], [0, 0, 1]]), timestamp=1.25)
    msg = frame_msg_type().deserialize(encode_frame(f, 3).serialize())
    d = decode_frame(msg)
    assert d["depth_z16"][0, 0] == 0 and d["depth_z16"][1, 1] == 2000
    assert np.array_equal(d["labels"], f.labels) and d["frame_number"] == 3
    msg.rgb = msg.rgb[:-4]
    with pytest.raises(ValueError, match="sizes"):
        decode_frame(msg)


def test_dds_loop_against_emulator_kill_and_restart():
    """scripts/check_go2_link.py in a subprocess (the SDK's DDS factory is a process singleton)."""
    pytest.importorskip("unitree_sdk2py")
    pytest.importorskip("pyrealsense2")
    domain = 40 + os.getpid() % 150
    out = subprocess.run([sys.executable, str(ROOT / "scripts/check_go2_link.py"), "--domain", str(domain)],
                         cwd=ROOT, capture_output=True, text=True, timeout=170)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert r["state_up"] and r["moved_m"] > 0.3  # Move drove the emulated Go2 (0.3 m/s for 3 s)
    assert r["frames_received"] > 0
    assert r["state_timeout_faults"] >= 1 and r["stopmove_after_kill"]  # watchdog: fault + StopMove
    assert r["recovered"]  # a restarted emulator's state flows again, the link moves on
