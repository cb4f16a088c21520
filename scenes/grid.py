"""Ground-truth navigability grid (0.05 m cells, robot radius inflated).

Built from the same primitives as the rendered scene. A cell is *blocked* if any primitive whose
z-range overlaps the robot's body height band covers it (so the space under a table top is free
but its legs are not). Pits and clutter are *hazards*. A cell is *navigable* if its centre lies on
the floor and its exact distance to every blocking footprint, hazard and the floor's edge is more
than the robot radius (by default :func:`ground_truth_radius`: the Go2 footprint's circumscribed
radius, so the 0.70 x 0.31 m box may turn in place on every navigable cell). The distance is
computed analytically per primitive footprint (rectangle or disc), not from the rasterised
layers: a distance transform between cell centres misjudged clearance by up to ~4 cm (issue 13).

Grid indexing: ``cells[i, j]`` is the cell whose centre is
``(origin[0] + (j + 0.5) * res, origin[1] + (i + 0.5) * res)``: rows follow y, columns follow x.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import cv2
import numpy as np

from models.go2.params import Footprint, load_go2_params
from scenes import categories
from scenes.geometry import Primitive, scene_primitives
from scenes.scenario import BLOCKING_HEIGHT, Scenario

GROUND_CLEARANCE = 0.02  # geometry entirely below this height does not block (floor slabs)
# m, added to the Go2 footprint's circumscribed radius (models/go2 Footprint) for the ground-truth
# grid. 0: a navigable cell centre has exact clearance > the half-diagonal, i.e. the box may turn
# in place there, which is what the robot can traverse turning anywhere. (The 8-connected moves
# between two such centres dip below it by at most s^2 / 8r < 2 mm, s = 7 cm.)
GT_FOOTPRINT_MARGIN = 0.0


def ground_truth_radius(footprint: Footprint | None = None) -> float:
    """Robot radius (m) of the ground-truth grid: the footprint's circumscribed radius plus
    GT_FOOTPRINT_MARGIN (default footprint: models/go2/go2.yaml)."""
    fp = footprint if footprint is not None else _default_footprint()
    return float(fp.circumscribed_radius + GT_FOOTPRINT_MARGIN)


@functools.lru_cache(maxsize=1)
def _default_footprint() -> Footprint:
    return load_go2_params().footprint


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


def _footprint_shape(p: Primitive) -> tuple:
    """("rect", cx, cy, hx, hy, yaw) or ("disc", cx, cy, r) of a primitive's horizontal footprint."""
    c = p.X_WG[:2, 3]
    if p.shape in ("box", "mesh"):
        yaw = math.atan2(p.X_WG[1, 0], p.X_WG[0, 0])
        return ("rect", float(c[0]), float(c[1]), p.size[0] / 2, p.size[1] / 2, yaw)
    return ("disc", float(c[0]), float(c[1]), float(p.size[0]))


def _clearance(spec: GridSpec, shapes: list[tuple], cap: float) -> np.ndarray:
    """Exact distance (m) from every cell centre to the nearest shape, capped at ``cap``."""
    out = np.full(spec.shape, float(cap))
    res, (ox, oy) = spec.resolution, spec.origin
    rows, cols = spec.shape
    for sh in shapes:
        ext = (math.hypot(sh[3], sh[4]) if sh[0] == "rect" else sh[3]) + cap
        c0, c1 = max(int((sh[1] - ext - ox) / res), 0), min(int((sh[1] + ext - ox) / res) + 2, cols)
        r0, r1 = max(int((sh[2] - ext - oy) / res), 0), min(int((sh[2] + ext - oy) / res) + 2, rows)
        if c1 <= c0 or r1 <= r0:
            continue
        dx = (ox + (np.arange(c0, c1) + 0.5) * res - sh[1])[None, :]
        dy = (oy + (np.arange(r0, r1) + 0.5) * res - sh[2])[:, None]
        if sh[0] == "rect":
            ca, sa = math.cos(sh[5]), math.sin(sh[5])
            ex = np.maximum(np.abs(ca * dx + sa * dy) - sh[3], 0.0)
            ey = np.maximum(np.abs(-sa * dx + ca * dy) - sh[4], 0.0)
            d = np.hypot(ex, ey)
        else:
            d = np.maximum(np.hypot(dx, dy) - sh[3], 0.0)
        np.minimum(out[r0:r1, c0:c1], d, out=out[r0:r1, c0:c1])
    return out


def build_nav_grid(sc: Scenario, robot_radius: float | None = None, resolution: float = 0.05,
                   prims: list[Primitive] | None = None, body_height: float = BLOCKING_HEIGHT) -> NavGrid:
    """The ground-truth grid of a scenario; ``robot_radius`` None = :func:`ground_truth_radius`."""
    robot_radius = ground_truth_radius() if robot_radius is None else float(robot_radius)
    spec = make_spec(sc, resolution)
    prims = scene_primitives(sc) if prims is None else prims
    blocked = np.zeros(spec.shape, np.uint8)
    hazard_kind = np.zeros(spec.shape, np.int32)
    shapes = []  # footprints of everything the robot's disc must not overlap
    for p in prims:
        if p.category_id in (categories.FLOOR, categories.PIT):
            continue
        zlo, zhi = p.z_range()
        if zhi < GROUND_CLEARANCE or zlo > body_height:
            continue
        shapes.append(_footprint_shape(p))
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
        shapes.append(("rect", float(cx), float(cy), hx, hy, 0.0))
    blocked_b = blocked.astype(bool)
    hazard = hazard_kind > 0
    # Exact clearance (m) of each cell centre: to every footprint and to the floor's edge.
    dist = _clearance(spec, shapes, robot_radius + resolution)
    edge = np.minimum(np.minimum(centers[..., 0] - fx0, fx1 - centers[..., 0]),
                      np.minimum(centers[..., 1] - fy0, fy1 - centers[..., 1]))
    navigable = (np.minimum(dist, edge) > robot_radius) & floor
    return NavGrid(spec=spec, floor=floor, blocked=blocked_b, hazard=hazard, hazard_kind=hazard_kind,
                   navigable=navigable, robot_radius=robot_radius)
