"""Ground truth of a scene for metrics and simulation-only tools: the success region (distance
to the target's footprints), geodesic fields on the navigability grid, and ``GroundTruth``.

Everything here reads the ground-truth scene: the evaluation metrics, the generator's
solvability checks and the scripted ground-truth demo use it; the navigator never does.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from scenes.grid import NavGrid
from scenes.scenario import Scenario

_SQRT2 = math.sqrt(2.0)


def distance_to_footprint(xy: np.ndarray, center, size_xy, yaw_deg: float) -> np.ndarray:
    """Horizontal distance from points (..., 2) to a rotated rectangle (0 inside)."""
    xy = np.asarray(xy, float)
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    d = xy - np.asarray(center, float)
    lx = c * d[..., 0] + s * d[..., 1]
    ly = -s * d[..., 0] + c * d[..., 1]
    ex = np.maximum(np.abs(lx) - size_xy[0] / 2, 0.0)
    ey = np.maximum(np.abs(ly) - size_xy[1] / 2, 0.0)
    return np.hypot(ex, ey)


def distance_to_target(sc: Scenario, xy) -> np.ndarray:
    """Horizontal distance to the footprint of the nearest instance of the target category."""
    targets = sc.target_objects()
    return np.min([distance_to_footprint(xy, o.center, o.size[:2], o.yaw_deg) for o in targets], axis=0)


def in_success_region(sc: Scenario, xy) -> np.ndarray:
    return distance_to_target(sc, xy) <= sc.success_distance


def success_mask(sc: Scenario, grid: NavGrid) -> np.ndarray:
    """Navigable cells whose centre lies within success_distance of a target footprint."""
    centers = grid.spec.cell_centers()
    return grid.navigable & in_success_region(sc, centers)


def _grid_graph(navigable: np.ndarray):
    rows, cols = navigable.shape
    idx = np.arange(rows * cols).reshape(rows, cols)
    src, dst, w = [], [], []
    for dr, dc, cost in ((0, 1, 1.0), (1, 0, 1.0), (1, 1, _SQRT2), (1, -1, _SQRT2)):
        r0, r1 = max(0, -dr), rows - max(0, dr)
        c0, c1 = max(0, -dc), cols - max(0, dc)
        a = navigable[r0:r1, c0:c1]
        b = navigable[r0 + dr:r1 + dr, c0 + dc:c1 + dc]
        ok = a & b
        if dr and dc:  # no corner cutting through blocked cells
            ok &= navigable[r0 + dr:r1 + dr, c0:c1] & navigable[r0:r1, c0 + dc:c1 + dc]
        src.append(idx[r0:r1, c0:c1][ok])
        dst.append(idx[r0 + dr:r1 + dr, c0 + dc:c1 + dc][ok])
        w.append(np.full(int(ok.sum()), cost))
    src, dst, w = np.concatenate(src), np.concatenate(dst), np.concatenate(w)
    n = rows * cols
    return coo_matrix((w, (src, dst)), shape=(n, n)).tocsr()


def geodesic_field(navigable: np.ndarray, sources: np.ndarray, resolution: float) -> np.ndarray:
    """Geodesic distance (m) from every cell to the nearest source cell over navigable cells
    (8-connected, no corner cutting). Unreachable or non-navigable cells get inf."""
    sources = sources & navigable
    out = np.full(navigable.shape, np.inf)
    if not sources.any():
        return out
    g = _grid_graph(navigable)
    src_idx = np.flatnonzero(sources.ravel())
    d = dijkstra(g, directed=False, indices=src_idx, min_only=True)
    return (d * resolution).reshape(navigable.shape)


@dataclasses.dataclass(kw_only=True)
class GroundTruth:
    """Precomputed per-scenario ground truth for metrics."""

    scenario: Scenario
    grid: NavGrid
    success: np.ndarray  # bool cells
    dist_to_success: np.ndarray  # geodesic metres to the success region (inf = unreachable)

    @classmethod
    def build(cls, sc: Scenario, grid: NavGrid) -> "GroundTruth":
        succ = success_mask(sc, grid)
        return cls(scenario=sc, grid=grid, success=succ,
                   dist_to_success=geodesic_field(grid.navigable, succ, grid.spec.resolution))

    def geodesic_to_success(self, xy) -> float:
        """Geodesic distance from xy to the success region; 0 inside it.

        A point that is not itself on a navigable cell (e.g. hugging a wall after a collision)
        is snapped to the nearest navigable cell within 0.5 m, adding the straight-line offset.
        """
        xy = np.asarray(xy, float)
        if bool(in_success_region(self.scenario, xy)):
            return 0.0
        spec = self.grid.spec
        row, col = spec.world_to_cell(xy)
        r = int(math.ceil(0.5 / spec.resolution))
        ii = np.arange(int(row) - r, int(row) + r + 1)
        jj = np.arange(int(col) - r, int(col) + r + 1)
        ii = ii[(ii >= 0) & (ii < spec.shape[0])]
        jj = jj[(jj >= 0) & (jj < spec.shape[1])]
        if len(ii) == 0 or len(jj) == 0:
            return math.inf
        I, J = np.meshgrid(ii, jj, indexing="ij")
        d = self.dist_to_success[I, J]
        ok = np.isfinite(d)
        if not ok.any():
            return math.inf
        off = np.linalg.norm(spec.cell_to_world(I[ok], J[ok]) - xy, axis=1)
        near = off <= 0.5
        return float(np.min(d[ok][near] + off[near])) if near.any() else math.inf

    def solvable(self) -> bool:
        return math.isfinite(self.geodesic_to_success(self.scenario.start.xy))
