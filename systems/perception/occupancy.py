"""The 2D occupancy grid: log-odds per cell (``GridState``) -> the ``OccupancyMap`` port value.

See ``update_occupancy`` for the evidence a frame contributes.
"""

import dataclasses
import math

import cv2
import numpy as np

from systems.perception.mapper_config import BELOW, FLOOR, OBST, MapperConfig, ro
from systems.perception.observation import FrameObservation
from systems.types import FREE, NEGATIVE, OCCUPIED, UNKNOWN, OccupancyMap

LOGODDS_UNIT = 0.05  # log-odds quantum of the int8 grids


@dataclasses.dataclass(frozen=True, kw_only=True)
class GridState:
    """Log-odds occupancy (int8 in units of LOGODDS_UNIT, read-only arrays). ``cells`` is derived:
    OCCUPIED if logodds_occ > 0, else NEGATIVE if logodds_neg > 0, else FREE if the cell was ever
    observed, else UNKNOWN (so explored == cells != UNKNOWN)."""

    origin: tuple = (0.0, 0.0)  # world xy of cell (0, 0)'s lower-left corner
    resolution: float = 0.05  # m
    logodds_occ: np.ndarray = dataclasses.field(default_factory=lambda: ro(np.zeros((0, 0), np.int8)))
    logodds_neg: np.ndarray = dataclasses.field(default_factory=lambda: ro(np.zeros((0, 0), np.int8)))
    cells: np.ndarray = dataclasses.field(default_factory=lambda: ro(np.zeros((0, 0), np.uint8)))
    bbox: tuple = ()  # (row0, row1, col0, col1) inclusive extent of explored cells; () = none
    timestamp: float = -1.0

    @property
    def shape(self) -> tuple:
        return self.cells.shape

    @property
    def explored(self) -> np.ndarray:
        return self.cells != UNKNOWN


def new_grid(center_xy, config: MapperConfig) -> GridState:
    res = float(config.grid_resolution)
    rows = max(1, int(round(config.grid_size_y / res)))
    cols = max(1, int(round(config.grid_size_x / res)))
    cx = math.floor(float(center_xy[0]) / res + 0.5) * res
    cy = math.floor(float(center_xy[1]) / res + 0.5) * res
    origin = (cx - cols // 2 * res, cy - rows // 2 * res)
    return GridState(origin=origin, resolution=res,
                     logodds_occ=ro(np.zeros((rows, cols), np.int8)),
                     logodds_neg=ro(np.zeros((rows, cols), np.int8)),
                     cells=ro(np.zeros((rows, cols), np.uint8)))


def _cells_of(grid: GridState, xy: np.ndarray):
    """(row, col) of the in-bounds cells for xy (N, 2), and the number out of bounds."""
    if xy.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), 0
    rows, cols = grid.cells.shape
    col = np.floor((xy[:, 0] - grid.origin[0]) / grid.resolution).astype(np.int64)
    row = np.floor((xy[:, 1] - grid.origin[1]) / grid.resolution).astype(np.int64)
    ok = (row >= 0) & (row < rows) & (col >= 0) & (col < cols)
    return row[ok], col[ok], int(len(ok) - np.count_nonzero(ok))


_CV_SHIFT = 4  # sub-pixel bits for cv2 drawing


def _neighbour_fill(cls: np.ndarray, xy: np.ndarray, klass: int, max_gap: float, min_gap: float,
                    step: float, lateral: bool = True, z: np.ndarray | None = None,
                    max_dz: float = np.inf) -> np.ndarray:
    """Points every ``step`` m along the segments joining 4-neighbour strided pixels that are both
    of ``klass``, apart by (min_gap, max_gap] in xy and (if ``z`` is given) by <= max_dz in z
    (interior points only: endpoints are points already). ``lateral`` adds row neighbours."""
    h, w = cls.shape
    is_k = cls == klass
    flat_xy = xy.reshape(-1, 2)
    ia = [np.flatnonzero((is_k[:-1] & is_k[1:]).ravel())]  # column neighbours (i, i + w)
    ib = [ia[0] + w]
    if lateral:
        r, c_ = np.nonzero(is_k[:, :-1] & is_k[:, 1:])  # row neighbours (i, i + 1)
        ia.append(r * w + c_)
        ib.append(r * w + c_ + 1)
    ia, ib = np.concatenate(ia), np.concatenate(ib)
    if ia.size == 0:
        return np.zeros((0, 2))
    pa = flat_xy[ia]
    d = flat_xy[ib] - pa
    gap = np.hypot(d[:, 0], d[:, 1])
    m = (gap <= max_gap) & (gap > min_gap)
    if z is not None:
        zf = z.ravel()
        m &= np.abs(zf[ib] - zf[ia]) <= max_dz
    sel = np.flatnonzero(m)
    if sel.size == 0:
        return np.zeros((0, 2))
    nk = np.ceil(gap[sel] / step).astype(np.int64)  # nk - 1 interior points
    reps = nk - 1
    seg = np.repeat(sel, reps)
    k = np.arange(len(seg)) - np.repeat(np.cumsum(reps) - reps, reps) + 1
    f = k / np.repeat(nk, reps)
    return pa[seg] + f[:, None] * d[seg]


def update_occupancy(grid: GridState, obs: FrameObservation, config: MapperConfig, t: float) -> tuple[GridState, int]:
    """Integrates one frame's evidence into the log-odds grid (returns a new grid, #points outside).

    Evidence per cell and frame (binary, whatever the number of points):
      occupied  - obstacle-band points (obstacle_min_z <= h <= obstacle_max_z), plus points
                  joining upward-facing 4-neighbours of that class on one horizontal surface
                  (xy gap <= obstacle_fill_max_gap, height difference <= obstacle_fill_max_dz);
      floor     - floor points, plus points along the segments joining 4-neighbour strided
                  pixels that are both floor and closer than fill_max_gap (seen floor between
                  samples);
      carve     - the ground projection of the view: per strided image column, from the camera
                  up to min(first obstacle, farthest floor return), as a triangle fan, so space
                  the rays crossed counts as free (never beyond the seen floor: a pit's cells);
      negative  - where a ray crossed the floor plane and returned from well below it (a hole),
                  joined between neighbours like floor;
      no-return - where a ray with no return (0 / +inf) would have hit the floor plane within
                  negative_invalid_max_range (negative_from_invalid_rays; a deep drop).
    Log-odds L_occ: +logodds_occupied if occupied, else -logodds_free_floor if floor, else
    -logodds_free_carve if carve / negative / no-return; clamped to [logodds_min, logodds_max].
    L_neg: +logodds_negative if negative, else -logodds_negative_clear if floor, else
    +logodds_negative_noreturn if no-return. Same clamp.
    Occupied wins within a frame; because logodds_min > -logodds_occupied, one frame of obstacle
    evidence flips any free cell, while a confirmed obstacle needs several frames of floor
    sightings to clear (stale evidence is revisable both ways).
    Cell code: OCCUPIED if L_occ > 0, else NEGATIVE if L_neg > 0, else FREE (explored), else UNKNOWN.
    """
    c = config
    rows, cols = grid.cells.shape
    if rows == 0 or cols == 0:
        return grid, 0
    res = grid.resolution
    cam = obs.p_WC[:2]
    cls, gxy = obs.grid_class, obs.grid_xy
    is_f, is_o, is_p = cls == FLOOR, cls == OBST, cls == BELOW
    floor_xy, obst_xy, neg_xy = gxy[is_f], gxy[is_o], gxy[is_p]
    # Row neighbours are only far enough apart to leave holes at long range / coarse strides.
    lateral = c.depth_max * obs.pixel_pitch > res
    floor_fill = _neighbour_fill(cls, gxy, FLOOR, c.fill_max_gap, res, 0.5 * res, lateral)
    if len(neg_xy) > 1:
        neg_xy = np.concatenate([neg_xy, _neighbour_fill(cls, gxy, BELOW, c.fill_max_gap, res, 0.5 * res, lateral)])
    if len(obst_xy) > 1 and c.obstacle_fill_max_gap > res:  # one horizontal surface (a low box top, a seat)
        top = np.where(obs.grid_up & is_o, OBST, -1).astype(np.int8)
        obst_xy = np.concatenate([obst_xy, _neighbour_fill(top, gxy, OBST, c.obstacle_fill_max_gap, res, 0.5 * res,
                                                           lateral, obs.grid_height, c.obstacle_fill_max_dz)])
    # Carving extent per image column.
    rng = np.hypot(gxy[..., 0] - cam[0], gxy[..., 1] - cam[1])
    r_obs = np.where(is_o, rng, np.inf).min(0)
    # Carve only as far as the floor itself was seen in the column: carving up to a farther
    # return (a wall beyond a pit) would mark the pit's cells FREE, since its rays cross the
    # floor plane and go on down without a return within range.
    r_far = np.where(is_f, rng, 0.0).max(0)
    r_free = np.minimum(r_obs - 0.5 * res, r_far)
    # Each column's wedge is bounded by the directions half-way to its neighbours.
    cd = obs.column_dir
    if len(cd) > 1:
        mid = cd[:-1] + cd[1:]
        mid /= np.maximum(np.linalg.norm(mid, axis=1, keepdims=True), 1e-12)
        edges = np.concatenate([2 * cd[:1] - mid[:1], mid, 2 * cd[-1:] - mid[-1:]])  # outer edges mirrored
    else:
        edges = np.concatenate([cd, cd])
    edges /= np.maximum(np.linalg.norm(edges, axis=1, keepdims=True), 1e-12)
    fan = np.flatnonzero(r_free > res)
    ends_a = cam + r_free[fan, None] * edges[fan]
    ends_b = cam + r_free[fan, None] * edges[fan + 1]
    ends = np.concatenate([ends_a, ends_b])

    rc = [_cells_of(grid, xy_) for xy_ in (floor_xy, obst_xy, neg_xy, obs.noreturn_floor_xy, floor_fill)]
    outside = rc[0][2] + rc[1][2]
    if c.obstacle_min_points > 1 and rc[1][0].size:
        u, cnt = np.unique(rc[1][0] * cols + rc[1][1], return_counts=True)
        u = u[cnt >= c.obstacle_min_points]
        rc[1] = (u // cols, u % cols, rc[1][2])
    # The window of the grid this frame can touch: within max_range of the camera.
    lo = np.floor((cam - obs.max_range - grid.origin) / res).astype(np.int64) - 1
    hi = np.floor((cam + obs.max_range - grid.origin) / res).astype(np.int64) + 1
    c0, r0 = max(0, int(lo[0])), max(0, int(lo[1]))
    c1, r1 = min(cols - 1, int(hi[0])), min(rows - 1, int(hi[1]))
    if c1 < c0 or r1 < r0:
        return dataclasses.replace(grid, timestamp=t), outside
    wr, wc = r1 - r0 + 1, c1 - c0 + 1
    origin_w = np.array([grid.origin[0] + c0 * res, grid.origin[1] + r0 * res])

    def to_cv(xy):  # world xy -> cv2 fixed-point (x = col, y = row) in the window
        return np.round(((xy - origin_w) / res - 0.5) * (1 << _CV_SHIFT)).astype(np.int32)

    carve = np.zeros((wr, wc), np.uint8)
    if fan.size:
        tris = np.stack([np.broadcast_to(cam, (fan.size, 2)), ends_a, ends_b], 1)
        cv2.fillPoly(carve, list(to_cv(tris)), 1, cv2.LINE_8, _CV_SHIFT)
    ev = carve
    for (rr_, cc_, _), bit in zip(rc, (2, 4, 8, 16, 2)):
        inw = (rr_ >= r0) & (rr_ <= r1) & (cc_ >= c0) & (cc_ <= c1)
        ev[rr_[inw] - r0, cc_[inw] - c0] |= bit
    local = np.flatnonzero(ev)
    if local.size == 0:
        return dataclasses.replace(grid, timestamp=t), outside
    bits = ev.ravel()[local]
    lr, lc = np.divmod(local, wc)
    touched = (lr + r0) * cols + (lc + c0)
    occ = (bits & 4) != 0
    flo = (bits & 2) != 0
    crv = (bits & 1) != 0
    neg = (bits & 8) != 0
    nor = (bits & 16) != 0
    q = lambda x: int(round(x / LOGODDS_UNIT))  # noqa: E731
    lo_q, hi_q = max(-128, q(c.logodds_min)), min(127, q(c.logodds_max))
    d_occ = np.where(occ, q(c.logodds_occupied),
                     np.where(flo, -q(c.logodds_free_floor), np.where(crv | neg | nor, -q(c.logodds_free_carve), 0)))
    d_neg = np.where(neg, q(c.logodds_negative), np.where(
        flo, -q(c.logodds_negative_clear), np.where(nor, q(c.logodds_negative_noreturn), 0)))
    L = grid.logodds_occ.ravel().copy()
    N = grid.logodds_neg.ravel().copy()
    Lt = np.clip(L[touched].astype(np.int16) + d_occ, lo_q, hi_q).astype(np.int8)
    Nt = np.clip(N[touched].astype(np.int16) + d_neg, lo_q, hi_q).astype(np.int8)
    L[touched] = Lt
    N[touched] = Nt
    cells = grid.cells.ravel().copy()
    cells[touched] = np.where(Lt > 0, OCCUPIED, np.where(Nt > 0, NEGATIVE, FREE)).astype(np.uint8)
    bbox = (int(lr.min()) + r0, int(lr.max()) + r0, int(lc.min()) + c0, int(lc.max()) + c0)
    if grid.bbox:
        bbox = (min(bbox[0], grid.bbox[0]), max(bbox[1], grid.bbox[1]),
                min(bbox[2], grid.bbox[2]), max(bbox[3], grid.bbox[3]))
    shape = (rows, cols)
    return GridState(origin=grid.origin, resolution=res, logodds_occ=ro(L.reshape(shape)),
                     logodds_neg=ro(N.reshape(shape)),
                     cells=ro(cells.reshape(shape)), bbox=bbox, timestamp=t), outside


def occupancy_map(grid: GridState) -> OccupancyMap:
    """The OccupancyMap port value (``cells`` a read-only view of the grid's, ``explored`` new)."""
    return OccupancyMap(origin=tuple(grid.origin), resolution=grid.resolution, cells=grid.cells,
                        explored=grid.explored, timestamp=grid.timestamp)
