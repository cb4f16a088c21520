"""The simulated Go2 sport-mode interface: a base that tracks body-frame velocity commands.

The Go2 (models/go2/go2.sdf) is one rigid body on a ``PlanarJoint`` (x, y, yaw) relative to the
world; its legs are visual only. The body-frame velocity follows a first-order response to the
command, dv_B/dt = (v_cmd_B - v_B) / tau (tau from models/go2/go2.yaml, the command clamped to
its limits, a non-finite command zeroed), like the Go2's sport mode. In planar-joint
coordinates (v_W: translational velocity in the world, yaw rate) that is

    M dv_W/dt = M k R(yaw) v_cmd_B  +  M wz z x v_W  -  M k v_W,   k = 1 / tau

with M the 3 x 3 (diagonal) mass matrix of the joint. The last term is the joint's viscous
DAMPING (D = M k, set on the PlanarJoint), which Drake's discrete solvers treat implicitly
(unconditionally stable, also when the command presses the base against a wall). The first
two terms are the generalized force of :class:`Go2VelocityTracker` (explicit); the second one
transports the velocity with the turning body. On a plant of step h, with
k = (exp(h/tau) - 1)/h and the discrete transport of :func:`tracking_force`, the free response
is exactly v_B+ = v_B + (1 - exp(-h/tau)) (v_cmd - v_B), carried along by the body's rotation:
the samples of the continuous response, for any h.

Walls, objects and clutter stop the base through real Drake contact between the body box and
the scene's collision geometry; the command force (at most M k v_max, ~170 N) then presses
against the contact force.

Contact model (StationConfig defaults, diagrams/station.py): point contact, SAP
(``discrete_contact_approximation="sap"``), h = 0.02 s. Measured on this project's scenes: SAP
stops the 15 kg body at a wall with ~5 mm penetration and no tangential drift, and costs
~2 ms per simulated second in free motion and ~15-30 ms per simulated second while pressed
against a wall. TAMSI is about 4x cheaper in contact but is deprecated in Drake 1.51 (removal
scheduled on or after 2026-09-01); SAP's "lagged" variant drifts sideways along walls and at
h = 0.02 s penetrates ~10 cm. h = 0.01 s also works (2.5 mm penetration) at ~2x the cost.
"""

import dataclasses
import math
import xml.etree.ElementTree as ET

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import Role, SceneGraph
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import BodyIndex, Frame, ModelInstanceIndex, PlanarJoint
from pydrake.systems.framework import BasicVector, Context, DiagramBuilder, LeafSystem

from models.go2.params import GO2_DIR, Go2Limits, Go2Params

GO2_SDF = GO2_DIR / "go2.sdf"


# ------------------------------------------------------------------------------------------
# Pure functions.

def sanitize_command(v_cmd_B, limits: Go2Limits) -> tuple[float, float, float]:
    """A safe body-frame command (vx, vy, wz): a command with any non-finite entry (or of the
    wrong size) becomes zero (a corrupt command is not partially trusted); the rest is clamped
    to the limits. Plain floats: this runs at every plant step."""
    try:
        vx, vy, wz = (float(c) for c in v_cmd_B)
    except (TypeError, ValueError):
        return 0.0, 0.0, 0.0
    if not (math.isfinite(vx) and math.isfinite(vy) and math.isfinite(wz)):
        return 0.0, 0.0, 0.0
    return (min(max(vx, limits.vx_min), limits.vx_max),
            min(max(vy, -limits.vy_max), limits.vy_max),
            min(max(wz, -limits.wz_max), limits.wz_max))


def rotate_z(yaw: float, v) -> np.ndarray:
    """Rotates the planar part (v[0], v[1]) of a twist (vx, vy, wz) by yaw; wz is unchanged."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]])


def body_velocity(yaw: float, v_W) -> np.ndarray:
    """Planar-joint velocity (vx_W, vy_W, wz) -> body-frame (vx_B, vy_B, wz)."""
    return rotate_z(-yaw, v_W)


def tracking_gain(time_constant: float, time_step: float) -> float:
    """k of the tracking law (module docstring): (exp(h/tau) - 1)/h for a discrete plant of step
    h, whose implicit damping M k then gives the exact first-order samples; 1/tau if h = 0."""
    if time_step > 0:
        return math.expm1(time_step / time_constant) / time_step
    return 1.0 / time_constant


def tracking_force(M: np.ndarray, q, v, v_cmd_B, limits: Go2Limits, gain: float,
                   time_step: float = 0.0) -> np.ndarray:
    """The explicit generalized force on the planar joint (fx_W, fy_W, tz); the joint's implicit
    damping M k supplies the -M k v_W part of the tracking law (module docstring).

    Discrete (h > 0): F = M [k R(yaw + h wz) v_cmd_B + (R(h wz) - I) v_W / h] on x, y and
    Izz k wz_cmd on yaw. With the implicit damping the next velocity is then exactly
    v_W+ = R(h wz) [v_W + a (R(yaw) v_cmd_B - v_W)], a = 1 - exp(-h/tau): the body-frame
    first-order step followed by the body's rotation over the step, so a steady turn keeps
    v_B = v_cmd_B. Continuous (h = 0): F = M [k R(yaw) v_cmd_B + wz z x v_W].
    q = (x, y, yaw), v = (vx_W, vy_W, wz); ``gain`` is :func:`tracking_gain`.
    """
    cmd = sanitize_command(v_cmd_B, limits)
    wz = float(v[2])
    vx, vy = float(v[0]), float(v[1])
    if time_step > 0:
        # rotate_z(yaw + h wz, cmd) * gain plus the transport term, on plain floats (the same
        # IEEE operations as the array expressions; this runs at every plant step).
        yaw = float(q[2]) + time_step * wz
        cy, sy = math.cos(yaw), math.sin(yaw)
        c, s = math.cos(time_step * wz) - 1.0, math.sin(time_step * wz)
        a = np.array([(cy * cmd[0] - sy * cmd[1]) * gain + (c * vx - s * vy) / time_step,
                      (sy * cmd[0] + cy * cmd[1]) * gain + (s * vx + c * vy) / time_step,
                      cmd[2] * gain])
    else:
        a = rotate_z(float(q[2]), cmd) * gain
        a[0] -= wz * vy
        a[1] += wz * vx
    return np.asarray(M, float) @ a


def planar_mass_matrix(mass: float, p_BoBcm, I_zz_Bo: float) -> np.ndarray:
    """Mass matrix of a body on a planar joint (x, y, yaw about the body origin's z axis) at
    yaw 0; ``I_zz_Bo`` is the moment of inertia about that axis."""
    px, py = float(p_BoBcm[0]), float(p_BoBcm[1])
    return np.array([[mass, 0.0, -mass * py],
                     [0.0, mass, mass * px],
                     [-mass * py, mass * px, I_zz_Bo]])


def planar_pose(q: np.ndarray) -> RigidTransform:
    """X_WB of the base frame (on the floor under the base centre) from (x, y, yaw)."""
    return RigidTransform(RotationMatrix.MakeZRotation(float(q[2])), [float(q[0]), float(q[1]), 0.0])


def go2_sdf_text(params: Go2Params, path=GO2_SDF) -> str:
    """The Go2 SDF with its `camera` frame moved to ``params.camera.X_BC()`` and its collision
    box's length and width set to ``params.footprint`` (go2.yaml is the single source of truth
    for the mount and the footprint; the file holds the defaults)."""
    tree = ET.parse(str(path))
    frame = tree.getroot().find("./model/frame[@name='camera']")
    if frame is None or frame.find("pose") is None:
        raise ValueError(f"{path}: no <frame name='camera'> with a <pose>")
    X_BC = RigidTransform(np.asarray(params.camera.X_BC(), float))
    rpy = RollPitchYaw(X_BC.rotation()).vector()
    frame.find("pose").text = " ".join(f"{x:.17g}" for x in (*X_BC.translation(), *rpy))
    size = tree.getroot().find("./model/link[@name='base']/collision[@name='body_collision']/geometry/box/size")
    if size is None:
        raise ValueError(f"{path}: no <collision name='body_collision'> box on the base link")
    height = size.text.split()[2]
    size.text = f"{params.footprint.length:.17g} {params.footprint.width:.17g} {height}"
    return ET.tostring(tree.getroot(), encoding="unicode")


# ------------------------------------------------------------------------------------------
# Systems.

class Go2VelocityTracker(LeafSystem):
    """First-order tracking of body-frame velocity commands: the explicit generalized force of
    the tracking law (module docstring; the joint's damping supplies the rest).

    Input ports:
      velocity_command: 3-vector (vx, vy, wz), body frame. Clamped to the limits; any non-finite
        entry zeroes the whole command; an unconnected/unfixed port reads as zero.
      state: the Go2 model instance's state [x, y, yaw, vx_W, vy_W, wz].
    Output ports:
      generalized_force: the plant-wide generalized force (size plant.num_velocities()), nonzero
        only on the planar joint's velocities; connect to ``applied_generalized_force``.
    """

    def __init__(self, *, M: np.ndarray, limits: Go2Limits, time_constant: float,
                 time_step: float = 0.0, num_plant_velocities: int = 3, velocity_start: int = 0):
        super().__init__()
        if not time_constant > 0:
            raise ValueError(f"time_constant must be > 0 (got {time_constant})")
        self._M = np.array(M, float).reshape(3, 3)
        self._limits = limits
        self._gain = tracking_gain(float(time_constant), float(time_step))
        self._h = float(time_step)
        self._nv = int(num_plant_velocities)
        self._v0 = int(velocity_start)
        self._command = self.DeclareVectorInputPort("velocity_command", 3)
        self._state = self.DeclareVectorInputPort("state", 6)
        self.DeclareVectorOutputPort("generalized_force", self._nv, self._calc_force,
                                     {self.all_input_ports_ticket()})

    def _calc_force(self, context: Context, output: BasicVector):
        x = self._state.Eval(context)
        cmd = self._command.Eval(context) if self._command.HasValue(context) else np.zeros(3)
        f = np.zeros(self._nv)
        f[self._v0:self._v0 + 3] = tracking_force(self._M, x[:3], x[3:6], cmd, self._limits, self._gain,
                                                  self._h)
        output.SetFromVector(f)


class Go2BaseState(LeafSystem):
    """The base pose and body-frame velocity from the Go2's planar-joint state.

    Input ports:
      state: [x, y, yaw, vx_W, vy_W, wz]
    Output ports:
      X_WB: RigidTransform of the base frame B (on the floor under the base centre)
      base_velocity: 3-vector (vx, vy, wz) in the body frame
    """

    def __init__(self):
        super().__init__()
        self._state = self.DeclareVectorInputPort("state", 6)
        self.DeclareAbstractOutputPort("X_WB", lambda: AbstractValue.Make(RigidTransform()),
                                       self._calc_X_WB, {self._state.ticket()})
        self.DeclareVectorOutputPort("base_velocity", 3, self._calc_velocity, {self._state.ticket()})

    def _calc_X_WB(self, context, output):
        output.set_value(planar_pose(self._state.Eval(context)[:3]))

    def _calc_velocity(self, context, output):
        x = self._state.Eval(context)
        output.SetFromVector(body_velocity(float(x[2]), x[3:6]))


@dataclasses.dataclass(kw_only=True)
class Go2Handles:
    """What AddGo2 added."""

    model_instance: ModelInstanceIndex  # the `go2` model instance
    body_index: BodyIndex  # the `base` body
    joint: PlanarJoint  # world -> base, (x, y, yaw)
    camera_frame: Frame  # the `camera` frame (Drake camera axes) on the base
    tracker: Go2VelocityTracker  # input `velocity_command`
    base_state: Go2BaseState  # outputs `X_WB`, `base_velocity`
    M: np.ndarray  # 3 x 3 mass matrix of the planar joint


def _find_scene_graph(builder: DiagramBuilder) -> SceneGraph:
    for system in builder.GetSystems():
        if isinstance(system, SceneGraph):
            return system
    raise RuntimeError("AddGo2: the builder has no SceneGraph (use AddMultibodyPlant)")


def AddGo2Model(plant: MultibodyPlant, scene_graph: SceneGraph, params: Go2Params,
                name: str = "go2") -> tuple[ModelInstanceIndex, PlanarJoint, np.ndarray]:
    """Parses the Go2 into an unfinalized plant and adds its planar joint (x, y, yaw) with the
    tracking damping M k (module docstring). Returns (model instance, joint, M).

    The Go2's visuals keep only their illustration role (Meshcat): the robot never appears in
    its own camera.
    """
    parser = Parser(plant)
    parser.SetAutoRenaming(True)
    (instance,) = parser.AddModelsFromString(go2_sdf_text(params), "sdf")
    if name != "go2":
        plant.RenameModelInstance(instance, name)
    body = plant.GetBodyByName("base", instance)
    scene_graph.RemoveRole(plant.get_source_id(), plant.GetBodyFrameIdOrThrow(body.index()),
                           Role.kPerception)
    inertia = body.default_spatial_inertia()
    p_cm = inertia.get_com()
    if abs(p_cm[0]) > 1e-9 or abs(p_cm[1]) > 1e-9:
        raise ValueError("go2.sdf: the base's centre of mass must lie on its z axis")
    I_zz_Bo = float(inertia.CalcRotationalInertia().get_moments()[2])
    M = planar_mass_matrix(inertia.get_mass(), p_cm, I_zz_Bo)
    k = tracking_gain(params.response_time_constant, plant.time_step())
    joint = plant.AddJoint(PlanarJoint(f"{name}_planar", plant.world_frame(), body.body_frame(),
                                       damping=np.diag(M) * k))
    return instance, joint, M


def AddGo2(builder: DiagramBuilder, plant: MultibodyPlant, params: Go2Params,
           scene_graph: SceneGraph | None = None) -> Go2Handles:
    """Adds the Go2 to an UNFINALIZED plant, FINALIZES the plant, and adds and wires the tracker.

    Add the scene (scenes.drake_scene.AddScene) before calling this. The tracker's
    `velocity_command` input is left for the caller to connect or export.
    """
    if plant.is_finalized():
        raise RuntimeError("AddGo2: the plant must not be finalized yet (AddGo2 finalizes it)")
    scene_graph = _find_scene_graph(builder) if scene_graph is None else scene_graph
    instance, joint, M = AddGo2Model(plant, scene_graph, params)
    plant.Finalize()
    body = plant.GetBodyByName("base", instance)
    v0 = joint.velocity_start()
    if plant.num_positions(instance) != 3 or plant.num_velocities(instance) != 3:
        raise RuntimeError("AddGo2: the go2 model instance must have exactly the planar joint")
    tracker = builder.AddNamedSystem("go2_velocity_tracker", Go2VelocityTracker(
        M=M, limits=params.limits, time_constant=params.response_time_constant,
        time_step=plant.time_step(), num_plant_velocities=plant.num_velocities(), velocity_start=v0))
    builder.Connect(plant.get_state_output_port(instance), tracker.GetInputPort("state"))
    builder.Connect(tracker.GetOutputPort("generalized_force"),
                    plant.get_applied_generalized_force_input_port())
    base_state = builder.AddNamedSystem("go2_base_state", Go2BaseState())
    builder.Connect(plant.get_state_output_port(instance), base_state.GetInputPort("state"))
    return Go2Handles(model_instance=instance, body_index=body.index(), joint=joint,
                      camera_frame=plant.GetFrameByName("camera", instance), tracker=tracker,
                      base_state=base_state, M=M)


def SetGo2Pose(plant: MultibodyPlant, plant_context: Context, joint: PlanarJoint, xy, yaw: float,
               velocity=(0.0, 0.0, 0.0)) -> None:
    """Sets the base pose (x, y, yaw in radians) and planar-joint velocity in a plant context."""
    joint.set_pose(plant_context, np.asarray(xy, float)[:2], float(yaw))
    joint.set_translational_velocity(plant_context, np.asarray(velocity, float)[:2])
    joint.set_angular_velocity(plant_context, float(velocity[2]))
