"""The Go2's L1 LiDAR in simulation: a hemisphere of range returns rendered by Drake depth cameras.

The collision monitor (systems/control/collision_monitor.py) needs range points around the front
of the body: the head camera (69 x 54 deg at 0.45 m) never sees the box's front corners within
~0.5 m, nor low things close in front. Every Go2 carries Unitree's 4D LiDAR L1 at the front of the
head: "360 x 90 deg", every direction within 90 deg of its axis (a hemisphere), ~21600 points/s
at ~11 Hz, from 0.05 m. Its mount and axis are ``models.go2.params.LidarMount`` (go2.yaml
``lidar:``; Unitree publishes neither, so they are a modelling choice). Everything of the robot
lies behind the mount's plane (go2.sdf: the head ends at x = 0.285 m), so the hemisphere needs no
self-occlusion mask; the body's blind sectors (beside and behind it) stay blind, as on the robot.

**Rendering.** The hemisphere is the front half of a cube map: 90 x 90 deg depth cameras
(``SimulatedLidarConfig.faces``: forward, left, right, down by default, "up" optional; rays behind
the mount's plane are dropped), ``face_resolution`` px a side (32: 2.8 deg at a face centre,
~2560 rays, about the L1's ~2000 points per scan), rendered by the head camera's VTK engine (the
robot is never drawn: go2_plant keeps its visuals illustration-only). Exact ranges (the L1's
+-2 cm is not modelled). :class:`SimulatedLidar` samples the faces at ``LidarMount.rate_hz`` into
a :class:`~systems.types.LidarScan`: points in the base frame at capture, with the odometry pose.

Pure functions (face rotations, rays, points of a set of depth images) and the thin system.
"""

import dataclasses
import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import (ClippingRange, DepthRange, DepthRenderCamera, MakeRenderEngineVtk,
                              RenderCameraCore, RenderEngineVtkParams, SceneGraph)
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import Context, DiagramBuilder, LeafSystem, OutputPort, State
from pydrake.systems.sensors import CameraInfo, Image, PixelType, RgbdSensor

from models.go2.params import LidarMount
from systems.types import LidarScan

FACES = ("forward", "left", "right", "down", "up")
# Rendered by default: the "up" face (rays more than 45 deg above the axis) is left out: within
# the collision monitor's band (floor to body height + 5 cm) it sees only the 6-17 cm in front of
# the box's nose above 0.38 m, and it is a fifth of the sensor's cost.
DEFAULT_FACES = ("forward", "left", "right", "down")


@dataclasses.dataclass(kw_only=True)
class SimulatedLidarConfig:
    enabled: bool = False  # add the sensor to the simulated station (the station then exports ``lidar_scan``)
    face_resolution: int = 32  # px a side of each 90 x 90 deg cube face (2.8 deg at its centre)
    faces: list[str] = dataclasses.field(default_factory=lambda: list(DEFAULT_FACES))  # cube faces rendered (of FACES)
    renderer_name: str = "vtk"  # the head camera's renderer (systems/perception/rgbd_sensor.SensorConfig)

    def __post_init__(self):
        bad = [f for f in self.faces if f not in FACES]
        if bad or not self.faces:
            raise ValueError(f"lidar faces {self.faces!r}: expected a non-empty list of {', '.join(FACES)}")
        if self.face_resolution < 2:
            raise ValueError(f"lidar face_resolution must be >= 2 (got {self.face_resolution})")


def face_rotation(face: str, axis_pitch_deg: float = 0.0) -> np.ndarray:
    """R_BV: the axes of face ``face``'s camera (Drake convention: x right, y down, z forward)
    expressed in the base frame B (x forward, y left, z up), the whole cube tilted down by
    ``axis_pitch_deg`` about B's y axis."""
    if face in ("forward", "left", "right"):
        psi = {"forward": 0.0, "left": math.pi / 2, "right": -math.pi / 2}[face]
        z = [math.cos(psi), math.sin(psi), 0.0]
        x = [math.sin(psi), -math.cos(psi), 0.0]
        y = [0.0, 0.0, -1.0]
    elif face == "down":
        z, x, y = [0.0, 0.0, -1.0], [0.0, -1.0, 0.0], [-1.0, 0.0, 0.0]
    elif face == "up":
        z, x, y = [0.0, 0.0, 1.0], [0.0, -1.0, 0.0], [1.0, 0.0, 0.0]
    else:
        raise ValueError(f"unknown lidar face {face!r}; known: {', '.join(FACES)}")
    R = np.column_stack([x, y, z])
    p = math.radians(axis_pitch_deg)
    Ry = np.array([[math.cos(p), 0.0, math.sin(p)], [0.0, 1.0, 0.0], [-math.sin(p), 0.0, math.cos(p)]])
    return Ry @ R


def face_intrinsics(n: int) -> np.ndarray:
    """Pinhole K of a 90 x 90 deg face of n x n pixels."""
    f = (n / 2) / math.tan(math.pi / 4)
    return np.array([[f, 0.0, n / 2], [0.0, f, n / 2], [0.0, 0.0, 1.0]])


def face_rays(face: str, n: int, mount: LidarMount) -> tuple[np.ndarray, np.ndarray]:
    """(d_B (n*n, 3): the pixel rays in B scaled to unit camera depth (z_C = 1), in_hemisphere
    (n*n,) bool: the ray lies within 90 deg of the mount's axis), row-major pixels."""
    K = face_intrinsics(n)
    u = (np.arange(n) + 0.5 - K[0, 2]) / K[0, 0]
    v = (np.arange(n) + 0.5 - K[1, 2]) / K[1, 1]
    U, V = np.meshgrid(u, v)
    d_C = np.column_stack([U.ravel(), V.ravel(), np.ones(n * n)])
    d_B = d_C @ face_rotation(face, mount.axis_pitch_deg).T
    return d_B, d_B @ mount.axis_B() > 1e-9


@dataclasses.dataclass(frozen=True)
class LidarRays:
    """Precomputed rays of the rendered faces (only those inside the hemisphere)."""

    d_B: tuple  # per face: (M, 3) rays (z_C = 1) in B
    index: tuple  # per face: (M,) flat pixel indices of those rays
    norm: tuple  # per face: (M,) |d_B| (range = depth * norm)

    @staticmethod
    def build(faces, n: int, mount: LidarMount) -> "LidarRays":
        d, idx, nrm = [], [], []
        for f in faces:
            d_B, inside = face_rays(f, n, mount)
            d.append(d_B[inside])
            idx.append(np.flatnonzero(inside))
            nrm.append(np.linalg.norm(d_B[inside], axis=1))
        return LidarRays(tuple(d), tuple(idx), tuple(nrm))


def scan_points(depths, rays: LidarRays, mount: LidarMount) -> np.ndarray:
    """(N, 3) float32 points in B from the faces' depth images (camera-axis depth, m; 0 / inf /
    NaN = no return), kept within [range_min, range_max] of the mount."""
    out = []
    p = mount.p_BL()
    for depth, d_B, idx, nrm in zip(depths, rays.d_B, rays.index, rays.norm):
        z = np.asarray(depth, float).reshape(-1)[idx]
        with np.errstate(invalid="ignore"):
            r = z * nrm
            ok = np.isfinite(r) & (r >= mount.range_min) & (r <= mount.range_max)
        out.append(p + z[ok, None] * d_B[ok])
    return (np.concatenate(out) if out else np.zeros((0, 3))).astype(np.float32)


@dataclasses.dataclass(frozen=True)
class _ScanHolder:
    """Immutable holder of a scan in abstract state (Drake's deepcopy shares it)."""

    scan: LidarScan

    def __deepcopy__(self, memo):
        return self


class SimulatedLidar(LeafSystem):
    """Samples the cube faces' depth images at the mount's rate into a LidarScan.

    Input ports: depth_<face> (ImageDepth32F) for each rendered face, X_WB (RigidTransform).
    Output ports: lidar_scan (LidarScan; timestamp < 0 before the first scan).
    State: abstract [the latest scan, in an immutable holder].
    """

    def __init__(self, mount: LidarMount, config: SimulatedLidarConfig):
        super().__init__()
        if not mount.rate_hz > 0:
            raise ValueError(f"lidar rate_hz must be > 0 (got {mount.rate_hz})")
        self._mount, self._config = mount, config
        n = config.face_resolution
        self._rays = LidarRays.build(config.faces, n, mount)
        self._depth = [self.DeclareAbstractInputPort(f"depth_{f}", AbstractValue.Make(Image[PixelType.kDepth32F](n, n)))
                       for f in config.faces]
        self._X_WB = self.DeclareAbstractInputPort("X_WB", AbstractValue.Make(RigidTransform()))
        self._scan = self.DeclareAbstractState(AbstractValue.Make(_ScanHolder(LidarScan())))
        period = 1.0 / mount.rate_hz
        self.DeclareInitializationUnrestrictedUpdateEvent(self._sample)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, period, self._sample)
        self.DeclareAbstractOutputPort("lidar_scan", lambda: AbstractValue.Make(LidarScan()), self._calc,
                                       {self.abstract_state_ticket(self._scan)})

    @property
    def rays(self) -> LidarRays:
        return self._rays

    def _sample(self, context: Context, state: State) -> None:
        depths = [port.Eval(context).data for port in self._depth]
        scan = LidarScan(points_B=scan_points(depths, self._rays, self._mount),
                         X_WB=self._X_WB.Eval(context).GetAsMatrix4(), timestamp=context.get_time(), source="sim_vtk")
        state.get_mutable_abstract_state(int(self._scan)).set_value(_ScanHolder(scan))

    def _calc(self, context: Context, output) -> None:
        output.set_value(context.get_abstract_state(int(self._scan)).get_value().scan)


def AddSimulatedLidar(builder: DiagramBuilder, scene_graph: SceneGraph, plant: MultibodyPlant, mount: LidarMount,
                      config: SimulatedLidarConfig, X_WB: OutputPort, body_name: str = "base") -> SimulatedLidar:
    """Adds one depth-only RgbdSensor per face on the Go2's base (a VTK renderer if absent) and the
    SimulatedLidar; returns it (its ``lidar_scan`` port). The plant must be finalized."""
    if not scene_graph.HasRenderer(config.renderer_name):
        scene_graph.AddRenderer(config.renderer_name, MakeRenderEngineVtk(RenderEngineVtkParams()))
    body = plant.GetBodyByName(body_name)
    parent_id = plant.GetBodyFrameIdOrThrow(body.index())
    n = config.face_resolution
    K = face_intrinsics(n)
    info = CameraInfo(width=n, height=n, focal_x=K[0, 0], focal_y=K[1, 1], center_x=K[0, 2], center_y=K[1, 2])
    # A face's corner ray is sqrt(3) times its axis depth: render to range_max along every ray.
    far = mount.range_max * 1.01
    core = RenderCameraCore(config.renderer_name, info, ClippingRange(0.5 * mount.range_min, far), RigidTransform())
    camera = DepthRenderCamera(core, DepthRange(0.6 * mount.range_min, far))
    lidar = builder.AddNamedSystem("lidar", SimulatedLidar(mount, config))
    for face in config.faces:
        X_BV = RigidTransform(RotationMatrix(face_rotation(face, mount.axis_pitch_deg)), mount.p_BL())
        sensor = builder.AddNamedSystem(f"lidar_{face}", RgbdSensor(parent_id, X_BV, camera))
        builder.Connect(scene_graph.get_query_output_port(), sensor.query_object_input_port())
        builder.Connect(sensor.depth_image_32F_output_port(), lidar.GetInputPort(f"depth_{face}"))
    builder.Connect(X_WB, lidar.GetInputPort("X_WB"))
    return lidar
