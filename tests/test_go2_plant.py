"""Go2 model and sport-mode velocity tracking (systems/robot/go2_plant.py, models/go2/go2.sdf)."""

import math

import numpy as np
import pytest
from pydrake.geometry import Box, Role
from pydrake.math import RigidTransform
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from models.go2.params import Go2Limits, load_go2_params
from systems.robot.go2_plant import (
    AddGo2,
    SetGo2Pose,
    body_velocity,
    go2_sdf_text,
    sanitize_command,
    tracking_force,
    tracking_gain,
)

PARAMS = load_go2_params()
H = 0.02  # the station's default plant step


def _make_go2_only(time_step=H):
    """A plant with only the Go2 (no scene): free motion."""
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(
        MultibodyPlantConfig(time_step=time_step, discrete_contact_approximation="sap"), builder)
    handles = AddGo2(builder, plant, PARAMS, scene_graph)
    builder.ExportInput(handles.tracker.GetInputPort("velocity_command"), "velocity_command")
    builder.ExportOutput(handles.base_state.GetOutputPort("X_WB"), "X_WB")
    builder.ExportOutput(handles.base_state.GetOutputPort("base_velocity"), "base_velocity")
    diagram = builder.Build()
    return diagram, plant, scene_graph, handles


def _run(command, t, yaw=0.0):
    diagram, plant, _, handles = _make_go2_only()
    context = diagram.CreateDefaultContext()
    SetGo2Pose(plant, plant.GetMyMutableContextFromRoot(context), handles.joint, [1.0, 2.0], yaw)
    diagram.GetInputPort("velocity_command").FixValue(context, np.asarray(command, float))
    Simulator(diagram, context).AdvanceTo(t)
    return (diagram.GetOutputPort("X_WB").Eval(context),
            diagram.GetOutputPort("base_velocity").Eval(context))


def test_sanitize_command_clamps_and_zeroes_non_finite():
    lim = Go2Limits()
    assert sanitize_command([5.0, -2.0, 9.0], lim) == (1.0, -0.3, 1.0)
    assert sanitize_command([-3.0, 2.0, -9.0], lim) == (-0.5, 0.3, -1.0)
    assert sanitize_command([0.2, 0.1, -0.3], lim) == (0.2, 0.1, -0.3)
    for bad in ([math.nan, 0.0, 0.5], [0.3, math.inf, 0.0], [0.1, 0.0, -math.inf], [1.0, 2.0], "xyz"):
        assert sanitize_command(bad, lim) == (0.0, 0.0, 0.0)


def test_tracking_gain_and_force():
    assert tracking_gain(0.1, 0.0) == pytest.approx(10.0)
    assert tracking_gain(0.1, 0.02) == pytest.approx((math.exp(0.2) - 1) / 0.02)
    M = np.diag([15.0, 15.0, 0.7])
    # Facing +y (yaw 90 deg): a forward body command is a +y world force.
    f = tracking_force(M, [0, 0, math.pi / 2], [0, 0, 0], [0.5, 0, 0.2], Go2Limits(), 10.0)
    np.testing.assert_allclose(f, [0.0, 75.0, 1.4], atol=1e-9)
    # Discrete law + implicit damping M k: one step gives the exact rotated first-order update.
    h, k = 0.02, tracking_gain(0.1, 0.02)
    q, v, cmd = np.array([0, 0, 0.3]), np.array([0.2, -0.1, 0.5]), np.array([0.8, 0.1, 0.4])
    f = tracking_force(M, q, v, cmd, Go2Limits(), k, h)
    v_next = np.linalg.solve(M + h * M * k, M @ v + h * f)
    a = 1 - math.exp(-h / 0.1)
    v_B = body_velocity(q[2], v)
    expected_B = v_B + a * (cmd - v_B)
    np.testing.assert_allclose(body_velocity(q[2] + h * v[2], v_next), expected_B, atol=1e-12)
    np.testing.assert_allclose(body_velocity(math.pi / 2, [0.0, 0.5, 0.1]), [0.5, 0.0, 0.1], atol=1e-12)


def test_model_mass_camera_frame_and_collision_box():
    dut, plant, scene_graph, handles = _make_go2_only()
    body = plant.get_body(handles.body_index)
    assert body.default_mass() == pytest.approx(15.0)
    np.testing.assert_allclose(np.diag(handles.M), [15.0, 15.0, 0.7326], rtol=1e-3)
    X_BC = handles.camera_frame.GetFixedPoseInBodyFrame()
    np.testing.assert_allclose(X_BC.GetAsMatrix4(), PARAMS.camera.X_BC(), atol=1e-12)
    inspector = scene_graph.model_inspector()
    frame_id = plant.GetBodyFrameIdOrThrow(handles.body_index)
    collision = inspector.GetGeometries(frame_id, Role.kProximity)
    assert len(collision) == 1
    box = inspector.GetShape(collision[0])
    assert isinstance(box, Box)
    np.testing.assert_allclose([box.width(), box.depth(), box.height()], [0.70, 0.31, 0.37])
    z = inspector.GetPoseInFrame(collision[0]).translation()[2]
    assert z - 0.185 == pytest.approx(0.03) and z + 0.185 == pytest.approx(0.40)
    # Legs and trunk are illustration only: nothing of the robot is in its own camera.
    assert len(inspector.GetGeometries(frame_id, Role.kIllustration)) > 10
    assert inspector.GetGeometries(frame_id, Role.kPerception) == []


def test_sdf_camera_frame_follows_params():
    params = load_go2_params()
    params.camera.pitch_deg = 20.0
    params.camera.z = 0.5
    text = go2_sdf_text(params)
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(MultibodyPlantConfig(time_step=H), builder)
    dut = AddGo2(builder, plant, params, scene_graph)
    np.testing.assert_allclose(dut.camera_frame.GetFixedPoseInBodyFrame().GetAsMatrix4(),
                               params.camera.X_BC(), atol=1e-12)
    assert "camera" in text


def test_first_order_response_is_exact_in_free_motion():
    _, v = _run([0.5, 0.0, 0.0], 0.1)  # t = tau = 5 steps
    np.testing.assert_allclose(v, [0.5 * (1 - math.exp(-1.0)), 0.0, 0.0], atol=1e-6)


def test_velocity_limits_are_clamped():
    X, v = _run([5.0, -4.0, 7.0], 1.2)
    np.testing.assert_allclose(v, [1.0, -0.3, 1.0], rtol=1e-3, atol=2e-3)
    _, v = _run([-5.0, 0.0, -7.0], 1.2)
    np.testing.assert_allclose(v, [-0.5, 0.0, -1.0], rtol=1e-3, atol=2e-3)


def test_body_frame_command_in_world():
    X, v = _run([0.5, 0.0, 0.0], 2.0, yaw=math.pi / 2)
    # Facing +y: moves along +y by about 0.5 * (2 - tau) m.
    p = X.translation()
    assert p[0] == pytest.approx(1.0, abs=1e-6)
    assert p[1] == pytest.approx(2.0 + 0.5 * (2.0 - 0.1), abs=0.01)
    np.testing.assert_allclose(v, [0.5, 0.0, 0.0], atol=1e-3)


@pytest.mark.parametrize("command", [[math.nan, 0.0, 0.5], [0.5, math.inf, 0.0], [0.5, 0.0, -math.inf]])
def test_non_finite_command_gives_zero_motion(command):
    X, v = _run(command, 1.0)
    np.testing.assert_allclose(X.translation(), [1.0, 2.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(v, [0.0, 0.0, 0.0], atol=1e-9)
    assert np.all(np.isfinite(X.GetAsMatrix4()))


def test_unconnected_command_reads_as_zero():
    dut, plant, _, handles = _make_go2_only()
    context = dut.CreateDefaultContext()
    Simulator(dut, context).AdvanceTo(0.5)
    assert dut.GetOutputPort("X_WB").Eval(context).IsNearlyEqualTo(RigidTransform(), 1e-12)
