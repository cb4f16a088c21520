"""Data carried on the ports between stages (abstract-valued ports carry these dataclasses).

Conventions (DESIGN.md section 4): world frame W z up, floor at z = 0, metres and radians.
Poses are 4x4 homogeneous numpy arrays named with Drake monogram notation (X_WC = camera C in
world W); camera frame C is Drake's (x right, y down, z forward).
"""

import dataclasses

import numpy as np

from systems.gaussians import Gaussians


@dataclasses.dataclass(kw_only=True)
class LidarScan:
    """One range scan as points in the base frame B at its capture (B on the floor, x forward,
    z up): the Go2's L1 LiDAR (systems/perception/lidar.py in simulation, systems/robot/go2_lidar.py
    on the robot). Consumed by the collision monitor."""

    points_B: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 3), np.float32))  # (N, 3) m
    X_WB: np.ndarray = dataclasses.field(default_factory=lambda: np.eye(4))  # odometry pose at capture
    timestamp: float = -1.0  # s; < 0 means "no scan yet"
    source: str = "none"  # "sim_vtk" | "go2_utlidar" | "none"

    @property
    def valid(self) -> bool:
        return self.timestamp >= 0


@dataclasses.dataclass(kw_only=True)
class RgbdFrame:
    """One aligned RGB-D(+labels) observation."""

    rgb: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 0, 3), np.uint8))
    depth: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 0), np.float32))
    # Category ids per pixel (scenes/categories.yaml), 0 = unknown. In simulation these are the
    # renderer's ground-truth labels; on hardware they come from a Segmenter.
    labels: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 0), np.int32))
    K: np.ndarray = dataclasses.field(default_factory=lambda: np.eye(3))
    X_WC: np.ndarray = dataclasses.field(default_factory=lambda: np.eye(4))
    timestamp: float = -1.0  # s; < 0 means "no frame yet"
    source: str = "none"  # "sim_vtk" | "realsense" | "replay" | "none"

    @property
    def valid(self) -> bool:
        return self.timestamp >= 0 and self.depth.size > 0

    @property
    def height(self) -> int:
        return int(self.depth.shape[0])

    @property
    def width(self) -> int:
        return int(self.depth.shape[1]) if self.depth.ndim == 2 else 0


@dataclasses.dataclass(kw_only=True)
class GroundTruthEvents:
    """Simulation-only ("gt_") event summary; never read by the navigator."""

    collisions: int = 0  # contact onsets with anything but the floor
    hazard_entries: int = 0  # entries into a pit footprint or touches of clutter
    in_hazard: bool = False  # base centre inside a hazard now (pit) / touching clutter now
    hazard_kind: str = ""  # "pit" | "clutter" | ""
    contact_names: tuple = ()  # names of geometries currently in contact


# Occupancy cell codes (uint8) of the navigator's own map (built from observations only).
UNKNOWN = 0
FREE = 1
OCCUPIED = 2  # an obstacle between the floor and the robot's height
NEGATIVE = 3  # a negative obstacle: floor expected but missing (a pit / drop)


@dataclasses.dataclass(kw_only=True)
class OccupancyMap:
    """2D occupancy of the observed world, in the navigator's own fixed grid.

    ``cells[i, j]`` covers world x in origin_x + [j, j+1) * res and y in origin_y + [i, i+1) * res
    (rows follow y, columns follow x), like scenes.grid.GridSpec.
    """

    origin: tuple = (0.0, 0.0)  # world xy of cell (0, 0)'s lower-left corner
    resolution: float = 0.05  # m
    cells: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 0), np.uint8))
    explored: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 0), bool))
    timestamp: float = -1.0

    @property
    def shape(self) -> tuple:
        return self.cells.shape

    def world_to_cell(self, xy):
        xy = np.asarray(xy, float)
        col = np.floor((xy[..., 0] - self.origin[0]) / self.resolution).astype(int)
        row = np.floor((xy[..., 1] - self.origin[1]) / self.resolution).astype(int)
        return row, col

    def cell_to_world(self, row, col) -> np.ndarray:
        return np.stack([self.origin[0] + (np.asarray(col, float) + 0.5) * self.resolution,
                         self.origin[1] + (np.asarray(row, float) + 0.5) * self.resolution], axis=-1)

    def in_bounds(self, row, col):
        return (row >= 0) & (row < self.cells.shape[0]) & (col >= 0) & (col < self.cells.shape[1])


@dataclasses.dataclass(kw_only=True)
class ImaginedFuture:
    """The latest valid fused future published by the imagination stage."""

    gaussians: Gaussians = dataclasses.field(default_factory=Gaussians)  # G_img in W (source = img)
    created_time: float = -1.0  # s, sim time the result became available; < 0 = none yet
    trajectories: list = dataclasses.field(default_factory=list)  # CameraTrajectory it came from
    is_oracle: bool = False
    backend: str = "none"

    @property
    def valid(self) -> bool:
        return self.created_time >= 0 and len(self.gaussians) > 0
