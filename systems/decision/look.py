"""Where to look on arrival at an exploration waypoint (issue 14, the `wander_never_seen` class).

A frontier waypoint is reached facing the direction of travel; the unknown cells it was chosen to
reveal often lie beside or behind the robot, outside the camera's field of view. The reached
waypoint is then excluded from later choices, so without a look the frontier is never seen.

``look_turn`` returns the signed yaw change that brings the most unknown cells bordering observed
free space (the unknown side of nearby frontiers) into the camera's horizontal field of view.
Pure numpy on the navigator's own occupancy map.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from systems.nputil import has_4_neighbour
from systems.types import FREE, UNKNOWN, OccupancyMap


@dataclasses.dataclass(kw_only=True)
class LookParams:
    enabled: bool = False  # off until calibrated (BUILD_NOTES "Version 11")
    # m: unknown frontier cells this close to the robot are what the look is for (a frontier
    # candidate snaps to a reachable cell up to ValueMapParams.frontier_snap = 1.0 m away, plus
    # the reach radius 0.5 m).
    radius: float = 1.5
    # m: cells closer than this are under or beside the robot's own body (the camera never sees
    # them; the value map likewise drops frontiers on the footprint).
    min_range: float = 0.45
    # rad: the window the camera sees (models/go2 camera hfov 69 deg = 1.20 rad).
    fov: float = 1.20
    # rad: no look when the best window's centre is this close to the current heading (it is
    # then already in view, up to a margin).
    min_angle: float = 0.60
    min_cells: int = 8  # fewer unknown frontier cells in the best window: nothing worth a turn
    bins: int = 72  # angular resolution of the search (5 deg)


def frontier_unknown_cells(occ: OccupancyMap, robot_xy, radius: float, min_range: float) -> np.ndarray:
    """World xy (K, 2) of UNKNOWN cells with a FREE 4-neighbour within [min_range, radius] of the
    robot."""
    cells = np.asarray(occ.cells)
    if cells.size == 0:
        return np.zeros((0, 2))
    r0, c0 = occ.world_to_cell(np.asarray(robot_xy, float) - radius)
    r1, c1 = occ.world_to_cell(np.asarray(robot_xy, float) + radius)
    r0, c0 = max(int(r0) - 1, 0), max(int(c0) - 1, 0)
    r1, c1 = min(int(r1) + 2, cells.shape[0]), min(int(c1) + 2, cells.shape[1])
    if r1 <= r0 or c1 <= c0:
        return np.zeros((0, 2))
    win = cells[r0:r1, c0:c1]
    rr, cc = np.nonzero((win == UNKNOWN) & has_4_neighbour(win == FREE))
    xy = occ.cell_to_world(rr + r0, cc + c0)
    d = np.hypot(xy[:, 0] - robot_xy[0], xy[:, 1] - robot_xy[1]) if len(xy) else np.zeros(0)
    return xy[(d >= min_range) & (d <= radius)]


def look_turn(occ: OccupancyMap | None, robot_xy, robot_yaw: float, params: LookParams) -> float:
    """Signed yaw change (rad, in (-pi, pi]) towards the window of ``params.fov`` holding the most
    unknown frontier cells; 0.0 when there is nothing worth a turn (disabled, no map, fewer than
    ``min_cells`` cells, or the window already within ``min_angle`` of the heading)."""
    if not params.enabled or occ is None or not math.isfinite(robot_yaw):
        return 0.0
    robot_xy = np.asarray(robot_xy, float)
    if not np.all(np.isfinite(robot_xy)):
        return 0.0
    xy = frontier_unknown_cells(occ, robot_xy, params.radius, params.min_range)
    if len(xy) < params.min_cells:
        return 0.0
    ang = np.arctan2(xy[:, 1] - robot_xy[1], xy[:, 0] - robot_xy[0])
    n = int(params.bins)
    width = 2.0 * math.pi / n
    hist = np.bincount(np.floor((ang + math.pi) / width).astype(int) % n, minlength=n).astype(float)
    half = max(int(round(0.5 * params.fov / width)), 0)
    kernel = np.ones(2 * half + 1)
    # Circular sum of each window of fov centred on every bin.
    window = np.convolve(np.concatenate([hist[-half:], hist, hist[:half]]) if half else hist, kernel, "valid")
    k = int(np.argmax(window))  # ties: the first bin (deterministic)
    if window[k] < params.min_cells:
        return 0.0
    # Aim at the circular mean of the cells in that window (a plateau of equal windows is common
    # when the cells span less than the field of view).
    c = -math.pi + (k + 0.5) * width
    inside = np.abs(np.remainder(ang - c + math.pi, 2.0 * math.pi) - math.pi) <= (half + 0.5) * width
    centre = math.atan2(float(np.sin(ang[inside]).sum()), float(np.cos(ang[inside]).sum()))
    dyaw = math.remainder(centre - robot_yaw, 2.0 * math.pi)
    return dyaw if abs(dyaw) > params.min_angle else 0.0
