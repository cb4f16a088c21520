"""Typed Go2 parameters, loaded from models/go2/go2.yaml."""

import dataclasses
import math
from pathlib import Path

import numpy as np
from pydrake.common.yaml import yaml_load_typed

GO2_DIR = Path(__file__).resolve().parent
GO2_YAML = GO2_DIR / "go2.yaml"


@dataclasses.dataclass(kw_only=True)
class Go2Limits:
    vx_min: float = -0.5  # m/s
    vx_max: float = 1.0  # m/s
    vy_max: float = 0.3  # m/s, symmetric
    wz_max: float = 1.0  # rad/s, symmetric
    ax_max: float = 1.0  # m/s^2
    ay_max: float = 0.6  # m/s^2
    alpha_max: float = 2.0  # rad/s^2
    jerk_max: float = 4.0  # m/s^3 and rad/s^3

    def clamp(self, v: np.ndarray) -> np.ndarray:
        """Clamps a body-frame command (vx, vy, wz); non-finite entries become 0."""
        v = np.where(np.isfinite(v), v, 0.0)
        return np.array([np.clip(v[0], self.vx_min, self.vx_max),
                         np.clip(v[1], -self.vy_max, self.vy_max),
                         np.clip(v[2], -self.wz_max, self.wz_max)])


@dataclasses.dataclass(kw_only=True)
class CameraMount:
    x: float = 0.30  # m, forward of the base centre
    y: float = 0.0  # m, left
    z: float = 0.45  # m above the floor
    pitch_deg: float = 0.0  # positive looks down
    width: int = 640  # px
    height: int = 480  # px
    hfov_deg: float = 69.0  # horizontal field of view
    depth_min: float = 0.2  # m
    depth_max: float = 5.0  # m

    def intrinsics(self, width: int | None = None, height: int | None = None) -> np.ndarray:
        """Pinhole K for the given resolution (square pixels, principal point at the centre)."""
        w = self.width if width is None else width
        h = self.height if height is None else height
        f = (w / 2) / math.tan(math.radians(self.hfov_deg) / 2)
        return np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1.0]])

    def vfov_rad(self, width: int | None = None, height: int | None = None) -> float:
        K = self.intrinsics(width, height)
        h = self.height if height is None else height
        return 2 * math.atan((h / 2) / K[1, 1])

    def X_BC(self) -> np.ndarray:
        """4x4 pose of the camera frame C (Drake: x right, y down, z forward) in the base frame B.

        B sits on the floor under the base centre, x forward, z up.
        """
        # C axes expressed in B for zero pitch: z_C = x_B, x_C = -y_B, y_C = -z_B.
        R0 = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
        p = math.radians(self.pitch_deg)
        # Pitch down = rotate about the camera's x axis by -p (y down, z forward).
        Rx = np.array([[1, 0, 0], [0, math.cos(p), math.sin(p)], [0, -math.sin(p), math.cos(p)]])
        X = np.eye(4)
        X[:3, :3] = R0 @ Rx
        X[:3, 3] = [self.x, self.y, self.z]
        return X


@dataclasses.dataclass(kw_only=True)
class LidarMount:
    """The Go2's 4D LiDAR L1 (standard on every Go2): a hemispherical scanner at the front of the
    head, "360 deg x 90 deg" (Unitree), i.e. every direction within 90 deg of its axis. Unitree does
    not publish the mount pose or the axis tilt: the values are a modelling choice (BUILD_NOTES
    "Collision monitor: the L1 LiDAR"). Its frame L has the base frame's axes (x forward, z up)."""

    x: float = 0.29  # m, forward of the base centre (the front face of the head, go2.sdf "head" ends at 0.285)
    y: float = 0.0  # m
    z: float = 0.28  # m above the floor (the chin, below the head camera's 0.45)
    axis_pitch_deg: float = 0.0  # the hemisphere's axis: forward, tilted down by this (0 = level)
    range_min: float = 0.05  # m (the L1's published minimum)
    range_max: float = 5.0  # m kept (the L1 reaches 30 m; the collision monitor keeps 3 m)
    rate_hz: float = 10.0  # scans per second (the L1: ~11 Hz)

    def p_BL(self) -> np.ndarray:
        return np.array([self.x, self.y, self.z])

    def axis_B(self) -> np.ndarray:
        """Unit vector of the hemisphere's axis in B."""
        p = math.radians(self.axis_pitch_deg)
        return np.array([math.cos(p), 0.0, -math.sin(p)])


@dataclasses.dataclass(kw_only=True)
class Footprint:
    """The Go2's horizontal footprint: the collision box of go2.sdf (centred on the base frame B,
    x forward). The one definition of the robot's size; every user derives its radius from it
    (plus a margin named in its own config): the planner's inflation and safety filter, the
    generator's solvability check, the ground-truth grid and geodesics, the STOP geometry."""

    length: float = 0.70  # m, along x (forward)
    width: float = 0.31  # m, along y

    @property
    def circumscribed_radius(self) -> float:
        """m, half the diagonal: the disc the box sweeps turning in place about B (0.383 m)."""
        return 0.5 * math.hypot(self.length, self.width)

    @property
    def inscribed_radius(self) -> float:
        """m, half the width: the largest disc about B inside the box (0.155 m)."""
        return 0.5 * min(self.length, self.width)

    def half_extent_across(self, heading_error: float) -> float:
        """m, half the width of the strip the box sweeps moving straight along a direction at
        ``heading_error`` (rad) from its own x axis: 0.5 (L |sin| + W |cos|) (0.155 m aligned,
        0.288 m at 25 deg, the circumscribed radius 0.383 m at most)."""
        s, c = abs(math.sin(heading_error)), abs(math.cos(heading_error))
        return min(0.5 * (self.length * s + self.width * c), self.circumscribed_radius)

    def corners(self, x: float = 0.0, y: float = 0.0, yaw: float = 0.0) -> np.ndarray:
        """(4, 2) world xy of the box's corners for the base at (x, y, yaw), counter-clockwise."""
        hx, hy = self.length / 2, self.width / 2
        local = np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy]])
        c, s = math.cos(yaw), math.sin(yaw)
        return local @ np.array([[c, s], [-s, c]]) + np.array([x, y])


@dataclasses.dataclass(kw_only=True)
class Go2Params:
    footprint: Footprint = dataclasses.field(default_factory=Footprint)
    body_height: float = 0.40  # m
    mass: float = 15.0  # kg
    limits: Go2Limits = dataclasses.field(default_factory=Go2Limits)
    navigation_speed: float = 0.5  # m/s cap used by the navigator
    response_time_constant: float = 0.1  # s, first-order velocity tracking
    camera: CameraMount = dataclasses.field(default_factory=CameraMount)
    lidar: LidarMount = dataclasses.field(default_factory=LidarMount)

    @property
    def planning_radius(self) -> float:
        """m, r_robot: the disc the local planner inflates by (plus its own margins) and the
        safety filter checks = the footprint's circumscribed radius, so that the box may turn in
        place wherever the disc fits (derived, not a go2.yaml key)."""
        return self.footprint.circumscribed_radius


def load_go2_params(path: str | Path = GO2_YAML) -> Go2Params:
    return yaml_load_typed(schema=Go2Params, filename=str(path))
