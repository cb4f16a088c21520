"""Safety layer (systems/control/safety.py): clamp, watchdog (each fault injected), counted faults."""

import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from models.go2.params import Go2Limits, load_go2_params
from systems.control.safety import (COMMAND_TIMEOUT, NONFINITE_COMMAND, SENSOR_TIMEOUT, SafetyConfig, SafetyFilter,
                                    SafetyStatus, WallClockWatchdog, clamp_command, safety_update, watchdog_reason)
from systems.types import RgbdFrame

LIMITS = load_go2_params().limits
CFG = SafetyConfig()


def test_clamp_to_go2_yaml_limits():
    c, clamped, nonfinite = clamp_command([5.0, -2.0, 9.0], LIMITS)
    np.testing.assert_allclose(c, [LIMITS.vx_max, -LIMITS.vy_max, LIMITS.wz_max])
    assert clamped and not nonfinite
    c, clamped, _ = clamp_command([-3.0, 0.1, -0.2], LIMITS)
    assert c[0] == LIMITS.vx_min and not (c[1:] != [0.1, -0.2]).any() and clamped
    c, clamped, _ = clamp_command([0.2, 0.0, 0.1], LIMITS)
    np.testing.assert_allclose(c, [0.2, 0.0, 0.1])
    assert not clamped


@pytest.mark.parametrize("bad", [[math.nan, 0, 0], [0, math.inf, 0], [1.0, 2.0]])
def test_nonfinite_or_malformed_command_is_zero(bad):
    c, _, nonfinite = clamp_command(bad, LIMITS)
    assert nonfinite and not c.any()


def test_watchdog_reasons():
    assert watchdog_reason(1.0, 0.9, 0.8, CFG) == ""
    assert watchdog_reason(1.0, 0.69, 0.8, CFG) == COMMAND_TIMEOUT
    assert watchdog_reason(1.0, 0.9, 0.49, CFG) == SENSOR_TIMEOUT
    assert watchdog_reason(1.0, 0.9, -1.0, CFG) == SENSOR_TIMEOUT  # no frame yet
    assert watchdog_reason(1.0, 0.9, None, CFG) == ""  # sensor not watched


def test_safety_update_counts_onsets_not_ticks():
    s = SafetyStatus()
    cmd = [0.4, 0.0, 0.2]
    s = safety_update(s, command=cmd, now=0.0, command_time=0.0, frame_time=0.0, limits=LIMITS, config=CFG)
    assert not s.stopped and s.command == (0.4, 0.0, 0.2)
    # Frames stop at t = 0: from t = 0.52 the watchdog stops the robot, for as long as it lasts.
    for t in np.arange(0.02, 1.01, 0.02):
        s = safety_update(s, command=cmd, now=t, command_time=t, frame_time=0.0, limits=LIMITS, config=CFG)
    assert s.stopped and s.reason == SENSOR_TIMEOUT and s.command == (0.0, 0.0, 0.0)
    assert s.faults == {SENSOR_TIMEOUT: 1} and s.stop_ticks == 25
    # Frames resume: the command passes again.
    s = safety_update(s, command=cmd, now=1.02, command_time=1.02, frame_time=1.0, limits=LIMITS, config=CFG)
    assert not s.stopped and s.command == (0.4, 0.0, 0.2)
    # A second outage is a second fault.
    s = safety_update(s, command=cmd, now=2.0, command_time=2.0, frame_time=1.0, limits=LIMITS, config=CFG)
    assert s.faults == {SENSOR_TIMEOUT: 2}
    s = safety_update(s, command=[math.nan, 0, 0], now=2.02, command_time=2.02, frame_time=2.0,
                      limits=LIMITS, config=CFG)
    assert s.reason == NONFINITE_COMMAND and s.stopped and s.faults[NONFINITE_COMMAND] == 1


def test_wall_clock_watchdog_trips_once_per_outage():
    now = [0.0]
    dut = WallClockWatchdog(0.3, clock=lambda: now[0])
    assert dut.poll()  # never fed
    dut.feed()
    now[0] = 0.29
    assert not dut.poll()
    now[0] = 0.31
    assert dut.poll() and dut.poll()
    assert dut.trips == 2  # the first (never fed) and this one
    dut.feed()
    assert not dut.poll()
    with pytest.raises(ValueError):
        WallClockWatchdog(0.0)


def _run_filter(frame_time: float, command_time: float | None, t_end: float, command=(0.5, 0.0, 0.3)):
    dut = SafetyFilter(LIMITS, SafetyConfig())
    ctx = dut.CreateDefaultContext()
    dut.GetInputPort("velocity_command_in").FixValue(ctx, np.asarray(command, float))
    dut.GetInputPort("rgbd").FixValue(ctx, RgbdFrame(depth=np.ones((2, 2), np.float32), timestamp=frame_time))
    if command_time is not None:
        dut.GetInputPort("command_time").FixValue(ctx, [command_time])
    sim = Simulator(dut, ctx)
    sim.AdvanceTo(t_end)
    return (dut.GetOutputPort("velocity_command").Eval(ctx),
            dut.GetOutputPort("safety_status").Eval(ctx))


def test_filter_passes_fresh_command():
    cmd, status = _run_filter(frame_time=0.0, command_time=None, t_end=0.4)
    np.testing.assert_allclose(cmd, [0.5, 0.0, 0.3])
    assert not status.stopped and status.faults == {}


def test_filter_stops_when_sensor_frames_stop():
    cmd, status = _run_filter(frame_time=0.0, command_time=None, t_end=0.7)
    assert not cmd.any() and status.reason == SENSOR_TIMEOUT and status.faults == {SENSOR_TIMEOUT: 1}


def test_filter_stops_when_commands_stop():
    cmd, status = _run_filter(frame_time=1e9, command_time=0.0, t_end=0.4)  # frame "fresh"
    # frame_time in the future is fresh (now - t < 0.5); the command is 0.4 s old.
    assert not cmd.any() and status.reason == COMMAND_TIMEOUT and status.faults == {COMMAND_TIMEOUT: 1}


def test_filter_clamps():
    cmd, status = _run_filter(frame_time=0.0, command_time=None, t_end=0.1, command=(3.0, 0.0, -4.0))
    np.testing.assert_allclose(cmd, [LIMITS.vx_max, 0.0, -LIMITS.wz_max])
    assert status.clamped_ticks > 0 and not status.stopped


def test_limits_are_go2_yaml():
    assert isinstance(LIMITS, Go2Limits) and LIMITS.vx_max > 0 and LIMITS.wz_max > 0
