"""The request's observed map (base.ObservedMap): a crop of the navigator's OWN maps around the
robot — its OccupancyMap (occupancy / free / unknown / negative) and its observed Gaussians
G_obs (voted categories, heights) — resampled into an egocentric, gravity-aligned grid.

Built only from what the robot observed: the occupancy map, G_obs and the camera pose (its
position and the horizontal direction it looks in define the frame E). Never from a scenario.
Pure functions on arrays (issue 16, item 1).
"""

import dataclasses
import math

import numpy as np

from systems.gaussians import SOURCE_OBS, Gaussians
from systems.imagination.world_models.base import ObservedMap
from systems.types import FREE, NEGATIVE, OCCUPIED, UNKNOWN, OccupancyMap


@dataclasses.dataclass(kw_only=True)
class ObservedMapSpec:
    resolution: float = 0.1  # m per cell of the crop
    rows: int = 64  # cells along E-y (left)
    cols: int = 64  # cells along E-x (the viewing direction)
    x_min: float = -1.2  # m, E-x of the crop's back edge (the crop reaches x_min + cols * resolution ahead)
    subsamples: int = 2  # occupancy samples per crop cell and axis (2 x 2 at 0.1 m over the mapper's 0.05 m cells)
    floor_band: float = 0.05  # m, observed Gaussians below this height are floor (no category / height vote)
    max_height: float = 2.5  # m, observed Gaussians above this are ignored (ceiling, noise)

    @property
    def y_min(self) -> float:
        return -0.5 * self.rows * self.resolution


def egocentric_frame(X_WC: np.ndarray) -> np.ndarray:
    """X_WE: origin at the camera centre's foot on z = 0, x = the camera's viewing direction
    (Drake camera z) projected on the floor (the camera's x axis turned left if it looks straight
    down or up), z up."""
    X_WC = np.asarray(X_WC, float)
    f = X_WC[:3, 2].copy()
    f[2] = 0.0
    if np.linalg.norm(f) < 1e-6:
        r = X_WC[:3, 0]
        f = np.array([-r[1], r[0], 0.0])
    yaw = math.atan2(f[1], f[0])
    c, s = math.cos(yaw), math.sin(yaw)
    X = np.eye(4)
    X[:2, :2] = [[c, -s], [s, c]]
    X[0, 3], X[1, 3] = X_WC[0, 3], X_WC[1, 3]
    return X


def cell_centres_E(spec: ObservedMapSpec) -> np.ndarray:
    """(rows, cols, 2) E-xy of the crop's cell centres."""
    x = spec.x_min + (np.arange(spec.cols) + 0.5) * spec.resolution
    y = spec.y_min + (np.arange(spec.rows) + 0.5) * spec.resolution
    return np.stack(np.broadcast_arrays(x[None, :], y[:, None]), axis=-1)


def _vote_cells(cell: np.ndarray, labels: np.ndarray, n_cells: int) -> np.ndarray:
    """Per cell the most frequent label (ties: the smaller id), 0 where no label."""
    out = np.zeros(n_cells, np.int32)
    if len(cell) == 0:
        return out
    code = cell.astype(np.int64) * 65536 + labels.astype(np.int64)
    u, cnt = np.unique(code, return_counts=True)
    uc, ul = u // 65536, u % 65536
    order = np.lexsort((ul, -cnt, uc))  # by cell, then count descending, then label
    uc, ul = uc[order], ul[order]
    first = np.ones(len(uc), bool)
    first[1:] = uc[1:] != uc[:-1]
    out[uc[first]] = ul[first]
    return out


def build_observed_map(occ: OccupancyMap, g_obs: Gaussians | None, X_WC: np.ndarray,
                       spec: ObservedMapSpec | None = None) -> ObservedMap:
    """The ObservedMap of base.py around the camera of pose X_WC (module doc)."""
    spec = ObservedMapSpec() if spec is None else spec
    X_WE = egocentric_frame(X_WC)
    R, t = X_WE[:2, :2], X_WE[:2, 3]
    rows, cols, res = spec.rows, spec.cols, spec.resolution
    # Occupancy: spec.subsamples² samples per crop cell, nearest mapper cell.
    k = max(1, int(spec.subsamples))
    off = ((np.arange(k) + 0.5) / k - 0.5) * res
    ctr = cell_centres_E(spec)
    sub = ctr[:, :, None, None, :] + np.stack(np.broadcast_arrays(off[None, :], off[:, None]), -1)[None, None]
    xy_W = sub.reshape(-1, 2) @ R.T + t
    codes = np.full(len(xy_W), UNKNOWN, np.uint8)
    cells = np.asarray(occ.cells)
    if cells.ndim == 2 and cells.size:
        r, c = occ.world_to_cell(xy_W)
        ok = occ.in_bounds(r, c)
        codes[ok] = cells[r[ok], c[ok]]
    codes = codes.reshape(rows, cols, k * k)
    known = (codes != UNKNOWN).any(-1)
    occupied = (codes == OCCUPIED).any(-1)
    hazard = (codes == NEGATIVE).any(-1) & ~occupied
    free = known & ~occupied & ~hazard & (codes == FREE).any(-1)
    # Categories and heights from the observed Gaussians above the floor band.
    category = np.zeros(rows * cols, np.int32)
    height = np.zeros(rows * cols, np.float32)
    if g_obs is not None and len(g_obs):
        m = np.asarray(g_obs.means)
        z = m[:, 2]
        sel = (z >= spec.floor_band) & (z <= spec.max_height)
        if g_obs.source is not None and len(g_obs.source) == len(m):
            sel &= np.asarray(g_obs.source) == SOURCE_OBS
        idx = np.nonzero(sel)[0]
        e = (m[idx, :2] - t) @ R  # E-xy = Rᵀ (xy − t)
        j = np.floor((e[:, 0] - spec.x_min) / res).astype(np.int64)
        i = np.floor((e[:, 1] - spec.y_min) / res).astype(np.int64)
        inside = (i >= 0) & (i < rows) & (j >= 0) & (j < cols)
        cell = i[inside] * cols + j[inside]
        np.maximum.at(height, cell, z[idx[inside]].astype(np.float32))
        lab = np.asarray(g_obs.labels)[idx[inside]]
        keep = lab > 0
        category = _vote_cells(cell[keep], lab[keep], rows * cols)
    return ObservedMap(resolution=res, x_min=spec.x_min, y_min=spec.y_min, X_WE=X_WE, known=known, free=free,
                       occupied=occupied, hazard=hazard, category=category.reshape(rows, cols),
                       height=height.reshape(rows, cols))
