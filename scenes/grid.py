"""Ground-truth navigability grid (0.05 m cells, robot radius inflated).

Built from the same primitives as the rendered scene. A cell is *blocked* if any primitive whose
z-range overlaps the robot's body height band covers it (so the space under a table top is free
but its legs are not). Pits and clutter are *hazards*. A cell is *navigable* if it lies on the
floor and is farther than the robot radius from every blocked or hazard cell.

Grid indexing: ``cells[i, j]`` is the cell whose centre is
``(origin[0] + (j + 0.5) * res, origin[1] + (i + 0.5) * res)``: rows follow y, columns follow x.
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
from scipy import ndimage

from scenes import categories
from scenes.geometry import Primitive, scene_primitives
from scenes.scenario import BLOCKING_HEIGHT, Scenario

GROUND_CLEARANCE = 0.02  # geometry entirely below this height does not block (floor slabs)


@dataclasses.dataclass(kw_only=True)
class GridSpec:
    origin: tuple[float, float]  # world xy of the grid's lower-left corner
    resolution: float
    shape: tuple[int, int]  # (rows (y), cols (x))

    def world_to_cell(self, xy) -> tuple[np.ndarray, np.ndarray]:
        """Returns (row, col) integer indices (may be out of range)."""
        xy = np.asarray(xy, float)
        col = np.floor((xy[..., 0] - self.origin[0]) / self.resolution).astype(int)
        row = np.floor((xy[..., 1] - self.origin[1]) / self.resolution).astype(int)
        return row, col

    def cell_to_world(self, row, col) -> np.ndarray:
        row = np.asarray(row, float)
        col = np.asarray(col, float)
        return np.stack([self.origin[0] + (col + 0.5) * self.resolution,
                         self.origin[1] + (row + 0.5) * self.resolution], axis=-1)

    def in_bounds(self, row, col) -> np.ndarray:
        return (row >= 0) & (row < self.shape[0]) & (col >= 0) & (col < self.shape[1])

    def cell_centers(self) -> np.ndarray:
        rows, cols = np.mgrid[0:self.shape[0], 0:self.shape[1]]
        return self.cell_to_world(rows, cols)


@dataclasses.dataclass(kw_only=True)
class NavGrid:
    spec: GridSpec
    floor: np.ndarray  # bool: cell centre is on the floor (not a pit, inside the floor rect)
    blocked: np.ndarray  # bool: static geometry in the robot's height band
    hazard: np.ndarray  # bool: pit or clutter footprint
    hazard_kind: np.ndarray  # int: category id of the hazard (0 = none)
    navigable: np.ndarray  # bool: base centre may be here
    robot_radius: float

    def is_navigable(self, xy) -> np.ndarray:
        row, col = self.spec.world_to_cell(xy)
        ok = self.spec.in_bounds(row, col)
        out = np.zeros(np.shape(row), bool)
        out[ok] = self.navigable[row[ok], col[ok]]
        return out


def _fill_footprint(mask: np.ndarray, spec: GridSpec, corners_xy: np.ndarray) -> None:
    """Rasterises a convex polygon (world xy corners) into mask (any overlap marks a cell)."""
    pts = (corners_xy - np.asarray(spec.origin)) / spec.resolution - 0.5  # continuous (col, row)
    poly = np.round(pts * 16).astype(np.int32)  # 4 fractional bits for cv2's shift
    cv2.fillConvexPoly(mask, poly.reshape(-1, 1, 2), 1, lineType=cv2.LINE_8, shift=4)


def primitive_footprint_corners(p: Primitive, n_circle: int = 16) -> np.ndarray:
    R = p.X_WG[:2, :2]
    c = p.X_WG[:2, 3]
    if p.shape in ("box", "mesh"):
        hx, hy = p.size[0] / 2, p.size[1] / 2
        local = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
        return local @ R.T + c
    r = p.size[0]
    ang = np.linspace(0, 2 * math.pi, n_circle, endpoint=False)
    return np.stack([c[0] + r * np.cos(ang), c[1] + r * np.sin(ang)], -1)


def make_spec(sc: Scenario, resolution: float = 0.05, margin: float = 0.5) -> GridSpec:
    (x0, y0), (x1, y1) = sc.floor_rect()
    ox, oy = x0 - margin, y0 - margin
    cols = int(math.ceil((x1 - x0 + 2 * margin) / resolution))
    rows = int(math.ceil((y1 - y0 + 2 * margin) / resolution))
    return GridSpec(origin=(ox, oy), resolution=resolution, shape=(rows, cols))


def build_nav_grid(sc: Scenario, robot_radius: float = 0.35, resolution: float = 0.05,
                   prims: list[Primitive] | None = None, body_height: float = BLOCKING_HEIGHT) -> NavGrid:
    spec = make_spec(sc, resolution)
    prims = scene_primitives(sc) if prims is None else prims
    blocked = np.zeros(spec.shape, np.uint8)
    hazard_kind = np.zeros(spec.shape, np.int32)
    for p in prims:
        if p.category_id in (categories.FLOOR, categories.PIT):
            continue
        zlo, zhi = p.z_range()
        if zhi < GROUND_CLEARANCE or zlo > body_height:
            continue
        m = np.zeros(spec.shape, np.uint8)
        _fill_footprint(m, spec, primitive_footprint_corners(p))
        if p.category_id == categories.CLUTTER:
            hazard_kind[m > 0] = categories.CLUTTER
        else:
            blocked |= m
    centers = spec.cell_centers()
    (fx0, fy0), (fx1, fy1) = sc.floor_rect()
    floor = ((centers[..., 0] >= fx0) & (centers[..., 0] <= fx1)
             & (centers[..., 1] >= fy0) & (centers[..., 1] <= fy1))
    for h in sc.hazards:
        if h.kind != "pit":
            continue
        m = np.zeros(spec.shape, np.uint8)
        hx, hy = h.size[0] / 2, h.size[1] / 2
        cx, cy = h.center
        _fill_footprint(m, spec, np.array([[cx - hx, cy - hy], [cx + hx, cy - hy],
                                           [cx + hx, cy + hy], [cx - hx, cy + hy]]))
        hazard_kind[m > 0] = categories.PIT
        inside = ((np.abs(centers[..., 0] - cx) < hx) & (np.abs(centers[..., 1] - cy) < hy))
        floor &= ~inside
    blocked_b = blocked.astype(bool)
    hazard = hazard_kind > 0
    obstacle = blocked_b | hazard | ~floor
    # Distance (m) from each cell centre to the nearest obstacle cell centre.
    dist = ndimage.distance_transform_edt(~obstacle) * resolution
    navigable = (dist > robot_radius) & floor
    return NavGrid(spec=spec, floor=floor, blocked=blocked_b, hazard=hazard, hazard_kind=hazard_kind,
                   navigable=navigable, robot_radius=robot_radius)
