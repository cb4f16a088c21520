"""The simulated navigation station: ports, contact with walls, pits and clutter, the script."""

import json
import math
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator

from diagrams.station import MakeNavigationStation, SetInitialPose, SetStartPose, StationConfig
from scenes import categories
from scenes.scenario import ScenarioError, parse_scenario
from systems.perception.rgbd_sensor import SensorConfig
from systems.sim.sim_monitors import ContactPair, MonitorMemory, in_pit, pit_rects, update_events
from systems.types import GroundTruthEvents, RgbdFrame

REPO = Path(__file__).resolve().parent.parent
HALF_LENGTH = 0.35  # Go2 collision box half length
# A room with a wall at x = 4 (face at 3.95), a pit and a clutter patch in separate lanes.
SCENE = textwrap.dedent("""
    format: 1
    name: station_test
    target: sofa
    start: {xy: [1.0, 0.0], yaw_deg: 0}
    floor: {min: [-1, -3], max: [6, 4]}
    walls:
      - {start: [4, -3], end: [4, 4]}
    objects:
      - {category: sofa, center: [1.0, 3.3], size: [2.0, 0.9, 0.8]}
    hazards:
      - {kind: pit, center: [2.5, -2.0], size: [1.0, 1.0]}
      - {kind: clutter, center: [2.5, 1.8], size: [0.6, 0.6]}
""")
# Cheap camera: these tests are about motion and contact.
FAST = StationConfig(sensor=SensorConfig(width=32, height=24, rate_hz=1.0))


@pytest.fixture(scope="module")
def station():
    sc = parse_scenario(SCENE)
    return sc, MakeNavigationStation(sc, config=FAST)


def _drive(station, xy, command, t, yaw=0.0):
    _, dut = station
    context = dut.CreateDefaultContext()
    SetInitialPose(dut, context, xy, yaw)
    dut.GetInputPort("velocity_command").FixValue(context, np.asarray(command, float))
    simulator = Simulator(dut, context)
    simulator.AdvanceTo(t)
    return (dut.GetOutputPort("gt_X_WB").Eval(context), dut.GetOutputPort("gt_events").Eval(context),
            dut.GetOutputPort("base_velocity").Eval(context))


def test_exported_ports(station):
    sc, dut = station
    assert [dut.get_input_port(i).get_name() for i in range(dut.num_input_ports())] == ["velocity_command"]
    outputs = {dut.get_output_port(i).get_name() for i in range(dut.num_output_ports())}
    assert {"rgbd", "X_WB", "base_velocity", "gt_X_WB", "gt_events", "gt_contact_results"} <= outputs
    context = dut.CreateDefaultContext()
    # The default context starts at scenario.start.
    X = dut.GetOutputPort("X_WB").Eval(context)
    assert isinstance(X, RigidTransform)
    np.testing.assert_allclose(X.translation(), [1.0, 0.0, 0.0])
    SetInitialPose(dut, context, [2.0, -1.0], math.radians(90))
    X = dut.GetOutputPort("X_WB").Eval(context)
    np.testing.assert_allclose(X.GetAsMatrix4()[:3, 0], [0.0, 1.0, 0.0], atol=1e-12)
    SetStartPose(dut, context, sc)
    np.testing.assert_allclose(dut.GetOutputPort("X_WB").Eval(context).translation()[:2], [1.0, 0.0])
    assert isinstance(dut.GetOutputPort("rgbd").Eval(context), RgbdFrame)
    assert isinstance(dut.GetOutputPort("gt_events").Eval(context), GroundTruthEvents)


def test_hardware_station_rejects_a_simulation_config(station):
    sc, _ = station  # the hardware station itself: tests/test_hardware_station.py
    with pytest.raises(TypeError, match="HardwareStationConfig"):
        MakeNavigationStation(sc, hardware=True, config=StationConfig())


def test_wall_stops_the_base_and_counts_one_collision(station):
    X, events, v = _drive(station, [1.0, 0.0], [1.0, 0.0, 0.0], 5.0)
    x = X.translation()[0]
    wall_face = 4.0 - 0.05
    assert wall_face - HALF_LENGTH - 0.05 < x < wall_face - HALF_LENGTH + 0.01
    assert abs(X.translation()[1]) < 0.01  # pushed straight: no sideways drift
    assert abs(v[0]) < 0.05  # a sub-millimetre rocking between the box corners remains
    assert events.collisions == 1
    assert events.hazard_entries == 0 and not events.in_hazard
    assert events.contact_names == ("wall_0",)


def test_pit_entry_is_a_hazard(station):
    X, events, _ = _drive(station, [1.0, -2.0], [0.5, 0.0, 0.0], 3.0)
    assert 2.0 < X.translation()[0] < 3.0
    assert events.in_hazard and events.hazard_kind == "pit"
    assert events.hazard_entries == 1
    assert events.collisions == 0  # the floor is not an obstacle


def test_clutter_touch_is_a_collision_and_a_hazard(station):
    X, events, _ = _drive(station, [1.0, 1.8], [0.5, 0.0, 0.0], 3.0)
    assert X.translation()[0] < 2.2 - HALF_LENGTH + 0.01  # stopped by the 0.08 m clutter
    assert events.collisions == 1
    assert events.hazard_entries == 1
    assert events.in_hazard and events.hazard_kind == "clutter"
    assert events.contact_names == ("clutter_1",)


def test_nan_command_does_not_move_the_station(station):
    X, events, v = _drive(station, [1.0, 0.0], [math.nan, 0.2, 0.5], 1.0)
    np.testing.assert_allclose(X.translation(), [1.0, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(v, 0.0, atol=1e-9)


def test_monitor_counts_onsets_with_release_time():
    wall = ContactPair(key=(1, 2), category_id=categories.WALL, name="wall_0")
    clutter = ContactPair(key=(1, 3), category_id=categories.CLUTTER, name="clutter_0")
    m = MonitorMemory()
    m = update_events(m, [wall], False, 0.00, 0.25)
    m = update_events(m, [wall], False, 0.05, 0.25)
    m = update_events(m, [], False, 0.10, 0.25)
    m = update_events(m, [wall], False, 0.15, 0.25)  # chatter: same collision
    assert (m.collisions, m.hazard_entries) == (1, 0)
    m = update_events(m, [], False, 0.20, 0.25)
    m = update_events(m, [wall, clutter], False, 0.60, 0.25)  # apart > 0.25 s: new onset
    assert (m.collisions, m.hazard_entries, m.hazard_kind) == (3, 1, "clutter")
    m = update_events(m, [], True, 0.65, 0.25)
    m = update_events(m, [], True, 0.70, 0.25)
    assert (m.hazard_entries, m.events().in_hazard, m.events().hazard_kind) == (2, True, "pit")
    m = update_events(m, [], False, 0.75, 0.25)
    assert m.events() == GroundTruthEvents(collisions=3, hazard_entries=2)


def test_pit_rects():
    rects = pit_rects(parse_scenario(SCENE))
    assert in_pit(rects, [2.5, -2.0]) and not in_pit(rects, [2.5, 1.8]) and not in_pit(rects, [1.0, -2.0])


def _simulate(tmp_path, *args):
    out = tmp_path / "result.json"
    proc = subprocess.run([sys.executable, str(REPO / "scripts" / "simulate.py"), *args, "--out", str(out)],
                          capture_output=True, text=True, timeout=120, cwd=REPO)
    return proc, json.loads(out.read_text())


def test_simulate_script_turns_bad_input_into_error_results(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(SCENE.replace("size: [2.0, 0.9, 0.8]", "size: [2.0, -0.9, 0.8]"))
    with pytest.raises(ScenarioError, match=r"objects\[0\]\.size\[1\]"):
        parse_scenario(bad.read_text(), str(bad))
    proc, result = _simulate(tmp_path, "--scenario", str(bad))
    assert proc.returncode == 1
    assert result["outcome"] == "error" and "size[1]" in result["message"]
    assert "outcome=error" in proc.stdout
    proc, result = _simulate(tmp_path, "--scenario", str(bad).replace(".yaml", ""), "--resolution", "12")
    assert result["outcome"] == "error" and "resolution" in result["message"]
