"""Observation-based value map over candidate waypoints (paper Appendix D, "Observation-based map").

    m̄_t(p) = N( m_act(p) + m_sem(p) + m_traj(p) + m_heu(p) ),   p ∈ P_t

with N(x)(p) = (x(p) − min_q x(q)) / (max_q x(q) − min_q x(q) + ε) over the candidates P_t.
Each component is normalised with N(·) before the (weighted) sum, as the issue specifies.

The paper leaves the components' exact form open ("m_act encodes the next high-level action
sector or frontier preference, m_traj discourages revisits, m_sem favours proximity to observed
landmarks, m_heu projects the multimodal planner's predicted direction"). Our choices, each with
its radius/weight in :class:`ValueMapParams` (BUILD_NOTES.md, "Observation value map"):

- m_act(p)  = Σ_f log(1 + |f|) · exp(−‖p − c_f‖² / 2σ_act²) · exp(−‖p − x_t‖ / ℓ_travel)
              (frontier preference with a travel discount; |f| = frontier size in cells)
- m_sem(p)  = Σ_g rel(y*, ℓ_g) · exp(−‖p − μ_g‖² / 2 r_sem²) over observed landmark cells g
              (rel = the language prior; landmarks named in the instruction get rel = 1)
- m_traj(p) = −Σ_h exp(−‖p − x_h‖² / 2σ_traj²) over the trajectory history
- m_heu(p)  = max(0, cos∠(p − x_t, d_t)) with d_t the predicted direction: a direction hint if
              one is given (e.g. the optional LLM adapter), otherwise the direction of the most
              relevant landmark seen so far, otherwise the robot's heading. The GPT-4o planner of
              the paper is not available offline; this is a stand-in and is named as such.

Everything is a pure function on numpy arrays; the LeafSystem lives in navigator_system.py.
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np

from systems.types import FREE, NEGATIVE, OCCUPIED, UNKNOWN, OccupancyMap

EPS = 1e-6


def normalize(x: np.ndarray, eps: float = EPS) -> np.ndarray:
    """The paper's N(·) over the candidate set. All-equal input maps to 0 (never NaN)."""
    x = np.asarray(x, float)
    if x.size == 0:
        return x.copy()
    finite = np.isfinite(x)
    if not finite.all():  # a non-finite score counts as the worst finite one
        x = np.where(finite, x, x[finite].min() if finite.any() else 0.0)
    lo, hi = float(x.min()), float(x.max())
    return (x - lo) / (hi - lo + eps)


@dataclasses.dataclass(kw_only=True)
class ValueMapParams:
    lattice_spacing: float = 0.5  # m, spacing of the lattice of candidate waypoints
    candidate_radius: float = 6.0  # m, candidates within this distance of the robot
    max_candidates: int = 600  # cap (nearest first) to bound the cost of one decision
    # m, clearance (cell centre to obstacle cell centre) for "navigable"; the navigator diagram
    # sets it to grid_search.reachable_clearance from the Go2 footprint (0.468 m: circumscribed
    # radius 0.383 m + the planner's margins): what the planner reaches. The default is for
    # standalone use (tests, tools) only.
    robot_radius: float = 0.35
    # m, clearance that *connects* navigable cells (None: robot_radius). The navigator diagram sets
    # it from the planner's passage radius (the box moving lengthwise, 0.350 m with the margins):
    # a candidate must have robot_radius of room (the robot turns there) but may lie beyond a
    # passage only the box fits through lengthwise (issue 14: rooms behind narrow doorways were
    # no candidates at all).
    passage_radius: float | None = None
    frontier_snap: float = 1.0  # m, frontier centroids snap to a reachable cell this close
    w_act: float = 1.0  # weight of N(m_act) in the sum
    w_sem: float = 1.0  # weight of N(m_sem)
    w_traj: float = 1.0  # weight of N(m_traj)
    w_heu: float = 1.0  # weight of N(m_heu)
    # d_t when there is neither a direction hint nor a relevant landmark: "heading" (the robot's
    # own heading: a momentum prior) or "none" (no information: m_heu = 0 on every candidate).
    heuristic_fallback: str = "heading"
    sigma_act: float = 1.0  # m, frontier kernel width (the paper's r = 1.0 m)
    travel_length: float = 4.0  # m, ℓ_travel: travel discount length of m_act
    r_sem: float = 1.0  # m, landmark kernel width (DESIGN.md r_sem)
    landmark_cell: float = 0.25  # m, observed landmarks are binned to cells of this size
    sigma_traj: float = 0.75  # m, revisit kernel width
    history_stride: float = 0.25  # m, history points closer than this are merged
    # How far a candidate is from the robot, for m_act's travel discount and the frontier policy's
    # "nearest" (Candidates.distance): "euclidean" (the straight line) or "geodesic" (the shortest
    # 8-connected path through the reachable cells, passages included: a frontier 1 m away behind
    # a wall is as far as the walk round it; see geodesic_distances).
    distance: str = "euclidean"
    instruction_landmark_rel: float = 1.0  # relevance given to landmarks named in the instruction
    # Imagined candidates (used only when an imagined future is connected, i.e. the FAVM
    # variants). The paper evaluates m_aff on g in G_nav of the *fused* map, so P_t also holds
    # lattice points in UNKNOWN space that the imagined future says are navigable floor: a
    # waypoint behind an occluder can be chosen before it is seen (never on an observed
    # occupied or hazard cell; the planner only executes motion through observed free space).
    imagined_candidates: bool = True
    imagined_support_radius: float = 0.3  # m, imagined floor primitives counted around a lattice point
    imagined_min_support: int = 3  # that many (confident) imagined floor primitives make it navigable
    imagined_min_confidence: float = 0.3  # c_g below this does not count as support
    imagined_link_radius: float = 2.0  # m, must lie this close to a reachable observed cell
    imagined_floor_z: float = 0.06  # m, |z| below this: imagined floor (FavmParams.floor_z_max)
    imagined_obstacle_z: tuple = (0.06, 0.45)  # m, imagined primitives in this band block a point
    imagined_max_candidates: int = 150  # nearest first; bounds the FAVM's cost
    imagined_max_age_s: float = 30.0  # s, an older future adds no candidates (FavmSystemParams.max_age_s)

    def __post_init__(self):
        if self.distance not in ("euclidean", "geodesic"):
            raise ValueError(f"ValueMapParams.distance must be 'euclidean' or 'geodesic', not {self.distance!r}")


@dataclasses.dataclass(kw_only=True)
class Candidates:
    xy: np.ndarray  # (P, 2) world xy
    is_frontier: np.ndarray  # (P,) bool
    distance: np.ndarray  # (P,) straight-line distance from the robot (m)
    # (P,) bool: a lattice point on imagined navigable floor in UNKNOWN space (see
    # imagined_candidates); None = none of them (observation-only P_t).
    is_imagined: np.ndarray | None = None

    def imagined_mask(self) -> np.ndarray:
        return np.zeros(len(self.xy), bool) if self.is_imagined is None else np.asarray(self.is_imagined, bool)


def _bbox(mask: np.ndarray, pad: int) -> tuple[slice, slice] | None:
    """Row and column slices of the bounding box of ``mask``, grown by ``pad`` cells (clipped);
    None if the mask is empty."""
    rows = np.flatnonzero(mask.any(1))
    if len(rows) == 0:
        return None
    cols = np.flatnonzero(mask.any(0))
    return (slice(max(0, rows[0] - pad), min(mask.shape[0], rows[-1] + pad + 1)),
            slice(max(0, cols[0] - pad), min(mask.shape[1], cols[-1] + pad + 1)))


def traversable_mask(occ: OccupancyMap, robot_radius: float, visited_xy: np.ndarray | None = None,
                     visited_radius: float = 0.35) -> np.ndarray:
    """Cells where the base centre may be: observed FREE (or driven over), clear of obstacles by
    the robot radius. Unknown space is never traversable here.

    Computed on the bounding box of the observed and driven-over cells only (everything outside
    is UNKNOWN: never traversable, and no obstacle): the same mask as on the whole grid at a
    fraction of the cost (the grid is 40 m x 40 m, the observed part a few rooms).
    """
    shape = occ.cells.shape
    stamp = None
    if visited_xy is not None and len(visited_xy):
        # The robot's own footprint was free wherever it has stood (the camera never sees it).
        r, c = occ.world_to_cell(np.asarray(visited_xy, float).reshape(-1, 2))
        ok = occ.in_bounds(r, c)
        stamp = np.zeros(shape, np.uint8)
        rad = max(1, int(round(visited_radius / occ.resolution)))
        for rr, cc in zip(r[ok], c[ok]):
            cv2.circle(stamp, (int(cc), int(rr)), rad, 1, thickness=-1)
    known = occ.cells != UNKNOWN
    box = _bbox(known if stamp is None else known | (stamp > 0), 2)
    out = np.zeros(shape, bool)
    if box is None:
        return out
    cells = occ.cells[box]
    free = cells == FREE
    if stamp is not None:
        free |= (stamp[box] > 0) & (cells != OCCUPIED) & (cells != NEGATIVE)
    obstacle = ((cells == OCCUPIED) | (cells == NEGATIVE)).astype(np.uint8)
    if obstacle.any():
        # Outside the box there are no obstacles; the padding keeps the box edge exact.
        dist = cv2.distanceTransform(1 - obstacle, cv2.DIST_L2, 5) * occ.resolution
        free &= dist > robot_radius
    out[box] = free
    return out


def reachable_mask(trav: np.ndarray, occ: OccupancyMap, robot_xy) -> np.ndarray:
    """The connected component of traversable cells that contains (or is nearest to) the robot."""
    r, c = occ.world_to_cell(np.asarray(robot_xy, float))
    out = np.zeros_like(trav, dtype=bool)
    if not occ.in_bounds(r, c):
        return out
    box = _bbox(trav, 1)
    if box is None:
        return out
    n, lab = cv2.connectedComponents(trav[box].astype(np.uint8), connectivity=8)
    r0, c0 = box[0].start, box[1].start
    rb, cb = r - r0, c - c0
    inside = 0 <= rb < lab.shape[0] and 0 <= cb < lab.shape[1]
    if not inside or lab[rb, cb] == 0:
        # Robot cell not traversable (e.g. hugging an obstacle): take the nearest component.
        w = int(round(1.0 / occ.resolution))
        lo_r, hi_r = max(0, rb - w), min(lab.shape[0], rb + w + 1)
        lo_c, hi_c = max(0, cb - w), min(lab.shape[1], cb + w + 1)
        win = lab[lo_r:hi_r, lo_c:hi_c] if lo_r < hi_r and lo_c < hi_c else np.zeros((0, 0), lab.dtype)
        if not (win > 0).any():
            return out
        rr, cc = np.nonzero(win > 0)
        k = np.argmin((rr + lo_r - rb) ** 2 + (cc + lo_c - cb) ** 2)
        out[box] = lab == win[rr[k], cc[k]]
        return out
    out[box] = lab == lab[rb, cb]
    return out


def _snap_to_mask(mask: np.ndarray, occ: OccupancyMap, xy: np.ndarray, radius: float) -> np.ndarray | None:
    r, c = occ.world_to_cell(xy)
    w = int(math.ceil(radius / occ.resolution))
    r0, r1 = max(0, r - w), min(mask.shape[0], r + w + 1)
    c0, c1 = max(0, c - w), min(mask.shape[1], c + w + 1)
    if r0 >= r1 or c0 >= c1:
        return None
    rr, cc = np.nonzero(mask[r0:r1, c0:c1])
    if len(rr) == 0:
        return None
    d2 = (rr + r0 - r) ** 2 + (cc + c0 - c) ** 2
    k = int(np.argmin(d2))
    if d2[k] > w * w:
        return None
    return occ.cell_to_world(rr[k] + r0, cc[k] + c0)


def _lattice(occ: OccupancyMap, robot_xy: np.ndarray, params: ValueMapParams):
    """The world-aligned lattice (lattice_spacing) within candidate_radius of the robot, inside the
    grid: (points (K, 2), rows (K,), cols (K,))."""
    s, R = params.lattice_spacing, params.candidate_radius
    gx = np.arange(math.floor((robot_xy[0] - R) / s), math.ceil((robot_xy[0] + R) / s) + 1) * s
    gy = np.arange(math.floor((robot_xy[1] - R) / s), math.ceil((robot_xy[1] + R) / s) + 1) * s
    X, Y = np.meshgrid(gx, gy)
    pts = np.stack([X.ravel(), Y.ravel()], -1)
    pts = pts[np.linalg.norm(pts - robot_xy, axis=1) <= R]
    r, c = occ.world_to_cell(pts)
    ok = occ.in_bounds(r, c)
    return pts[ok], r[ok], c[ok]


def make_candidates(occ: OccupancyMap, reachable: np.ndarray, robot_xy, frontier_xy: np.ndarray,
                    params: ValueMapParams) -> Candidates:
    """P_t: reachable cells on a lattice within candidate_radius, plus snapped frontier centroids."""
    robot_xy = np.asarray(robot_xy, float)
    pts, r, c = _lattice(occ, robot_xy, params)
    pts = pts[reachable[r, c]]
    flags = [np.zeros(len(pts), bool)]
    out = [pts]
    snapped = []
    for f in np.asarray(frontier_xy, float).reshape(-1, 2):
        p = _snap_to_mask(reachable, occ, f, params.frontier_snap)
        if p is not None:
            snapped.append(p)
    if snapped:
        out.append(np.asarray(snapped))
        flags.append(np.ones(len(snapped), bool))
    xy = np.concatenate(out) if out else np.zeros((0, 2))
    is_f = np.concatenate(flags)
    dist = np.linalg.norm(xy - robot_xy, axis=1) if len(xy) else np.zeros(0)
    if len(xy) > params.max_candidates:  # keep all frontiers, then the nearest lattice points
        order = np.lexsort((dist, ~is_f))[:params.max_candidates]
        xy, is_f, dist = xy[order], is_f[order], dist[order]
    return Candidates(xy=xy, is_frontier=is_f, distance=dist)


def imagined_candidates(occ: OccupancyMap, reachable: np.ndarray, robot_xy, img_means: np.ndarray,
                        img_labels: np.ndarray, img_conf: np.ndarray, params: ValueMapParams,
                        hazard_categories=()) -> np.ndarray:
    """Lattice points (same lattice as make_candidates, within candidate_radius) that the imagined
    future makes navigable: the cell is UNKNOWN (observed cells are the observation map's), at
    least ``imagined_min_support`` imagined floor primitives (|z| <= imagined_floor_z, confidence
    >= imagined_min_confidence, not a hazard category) lie within imagined_support_radius, no
    imagined obstacle (z in imagined_obstacle_z, or a hazard category) lies within robot_radius,
    no observed OCCUPIED / NEGATIVE cell lies within robot_radius, and a reachable observed cell
    lies within imagined_link_radius. Returns (K, 2), nearest first, K <= imagined_max_candidates.
    """
    from scipy.spatial import cKDTree  # noqa: PLC0415 - only the FAVM variants need it

    robot_xy = np.asarray(robot_xy, float)
    means = np.asarray(img_means, float).reshape(-1, 3)
    if len(means) == 0 or not reachable.any():
        return np.zeros((0, 2))
    labels = np.asarray(img_labels).reshape(-1)
    conf = np.asarray(img_conf, float).reshape(-1)
    hazard = np.isin(labels, np.asarray(hazard_categories, int))
    z = means[:, 2]
    floor = (np.abs(z) <= params.imagined_floor_z) & (conf >= params.imagined_min_confidence) & ~hazard
    blocked = ((z > params.imagined_obstacle_z[0]) & (z < params.imagined_obstacle_z[1])) | hazard
    if not floor.any():
        return np.zeros((0, 2))
    pts, r, c = _lattice(occ, robot_xy, params)
    unknown = occ.cells[r, c] == UNKNOWN
    pts, r, c = pts[unknown], r[unknown], c[unknown]
    if len(pts) == 0:
        return np.zeros((0, 2))
    support = cKDTree(means[floor, :2]).query_ball_point(pts, params.imagined_support_radius, return_length=True)
    keep = np.asarray(support) >= params.imagined_min_support
    if blocked.any() and keep.any():
        near_obstacle = cKDTree(means[blocked, :2]).query_ball_point(pts[keep], params.robot_radius,
                                                                      return_length=True)
        idx = np.flatnonzero(keep)
        keep[idx[np.asarray(near_obstacle) > 0]] = False
    pts, r, c = pts[keep], r[keep], c[keep]
    out = []
    w_obs = int(math.ceil(params.robot_radius / occ.resolution))
    w_link = int(math.ceil(params.imagined_link_radius / occ.resolution))
    H, W = occ.cells.shape
    for p, rr, cc in zip(pts, r, c):
        win = occ.cells[max(0, rr - w_obs):rr + w_obs + 1, max(0, cc - w_obs):cc + w_obs + 1]
        if np.any((win == OCCUPIED) | (win == NEGATIVE)):
            continue
        if not reachable[max(0, rr - w_link):min(H, rr + w_link + 1), max(0, cc - w_link):min(W, cc + w_link + 1)].any():
            continue
        out.append(p)
    if not out:
        return np.zeros((0, 2))
    out = np.asarray(out)
    order = np.argsort(np.linalg.norm(out - robot_xy, axis=1), kind="stable")
    return out[order[:params.imagined_max_candidates]]


def geodesic_distances(mask: np.ndarray, occ: OccupancyMap, robot_xy, points_xy: np.ndarray,
                       link_radius: float = 2.0) -> np.ndarray:
    """Shortest-path length (m) from the robot to each point through ``mask`` (8-connected, no
    corner cutting, cell centre to cell centre): the geodesic distance on the robot's own map.

    The robot's cell, when not in the mask (hugging an obstacle), is replaced by the nearest mask
    cell within 1 m, the straight line to it added. A point off the mask (imagined floor in
    unknown space) gets the best path to a mask cell within ``link_radius`` plus the straight line
    from there. A point with no such path gets its straight-line distance (never inf: the value
    map's travel discount must stay finite), so this is never below the Euclidean distance minus
    the cell rounding."""
    from scipy.sparse.csgraph import dijkstra  # noqa: PLC0415 - only the geodesic option needs it

    from systems.control.grid_search import grid_graph  # noqa: PLC0415 - decision may import control

    robot_xy = np.asarray(robot_xy, float)
    pts = np.asarray(points_xy, float).reshape(-1, 2)
    euclid = np.linalg.norm(pts - robot_xy, axis=1) if len(pts) else np.zeros(0)
    box = _bbox(mask, 1)
    if box is None or len(pts) == 0:
        return euclid
    sub = mask[box]
    r0, c0 = box[0].start, box[1].start
    res = occ.resolution
    graph, rr, cc, ids = grid_graph(sub, np.ones((1, 1)), res)
    if len(rr) == 0:
        return euclid
    r, c = occ.world_to_cell(robot_xy)
    d_start = np.hypot(rr + r0 - r, cc + c0 - c) * res
    k = int(np.argmin(d_start))
    if d_start[k] > 1.0 + res:
        return euclid
    field = dijkstra(graph, directed=True, indices=k) + d_start[k]
    pr, pc = occ.world_to_cell(pts)
    lr, lc = pr - r0, pc - c0
    out = euclid.copy()
    inside = (lr >= 0) & (lc >= 0) & (lr < sub.shape[0]) & (lc < sub.shape[1])
    node = np.full(len(pts), -1)
    node[inside] = ids[lr[inside], lc[inside]]
    on = node >= 0
    out[on] = np.where(np.isfinite(field[node[on]]), field[node[on]], euclid[on])
    off = np.flatnonzero(~on)
    if len(off):
        cells = occ.cell_to_world(rr + r0, cc + c0)
        fin = np.isfinite(field)
        cells, f = cells[fin], field[fin]
        for i in off:
            d = np.linalg.norm(cells - pts[i], axis=1)
            near = d <= link_radius
            if near.any():
                out[i] = float(np.min(f[near] + d[near]))
    return np.maximum(out, euclid - res)


def with_imagined(cand: Candidates, imagined_xy: np.ndarray, robot_xy) -> Candidates:
    """P_t extended by imagined candidates (flagged is_imagined)."""
    imagined_xy = np.asarray(imagined_xy, float).reshape(-1, 2)
    if len(imagined_xy) == 0:
        return cand
    xy = np.concatenate([cand.xy, imagined_xy])
    return Candidates(xy=xy, is_frontier=np.r_[cand.is_frontier, np.zeros(len(imagined_xy), bool)],
                      distance=np.linalg.norm(xy - np.asarray(robot_xy, float), axis=1),
                      is_imagined=np.r_[cand.imagined_mask(), np.ones(len(imagined_xy), bool)])


def _gauss_sum(p: np.ndarray, q: np.ndarray, w: np.ndarray, sigma: float) -> np.ndarray:
    """sum_k w_k exp(-|p_i - q_k|^2 / (2 sigma^2)) for every p_i.

    The Gaussian is separable, exp(-dx^2 / 2s^2) exp(-dy^2 / 2s^2), so when the q share few
    distinct x and y values (landmark cells from :func:`bin_landmarks` lie on a lattice) the sum
    is Ex @ W * Ey, with W the weight grid over the distinct (x, y) pairs: exact, and for 500
    candidates x 1500 landmark cells ~20x cheaper than the P x M exponentials of the dense form.
    """
    if len(q) == 0 or len(p) == 0:
        return np.zeros(len(p))
    s2 = 2.0 * sigma * sigma
    ux, ix = np.unique(q[:, 0], return_inverse=True)
    uy, iy = np.unique(q[:, 1], return_inverse=True)
    nx, ny = len(ux), len(uy)
    # Cost model in units of one exp: separable P (nx + ny) exps + P nx ny multiply-adds
    # (~1/10 of an exp each); dense P M exps.
    if 10 * (nx + ny) + nx * ny < 10 * len(q):
        W = np.bincount(ix * ny + iy, weights=np.asarray(w, float), minlength=nx * ny).reshape(nx, ny)
        Ex = np.exp(-np.square(p[:, 0:1] - ux[None, :]) / s2)
        Ey = np.exp(-np.square(p[:, 1:2] - uy[None, :]) / s2)
        return np.einsum("ij,ij->i", Ex @ W, Ey)
    return np.exp(-pairwise_sq_dist(p, q) / s2) @ w


def pairwise_sq_dist(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """(P, M) squared distances via |p|² + |q|² − 2 p·q (no (P, M, 2) temporaries)."""
    d2 = (p * p).sum(1)[:, None] + (q * q).sum(1)[None, :] - 2.0 * (p @ q.T)
    return np.maximum(d2, 0.0)


def bin_landmarks(xy: np.ndarray, labels: np.ndarray, rel_by_label: np.ndarray, cell: float):
    """Bins landmark points to 2D cells; each cell keeps its most relevant label's relevance.

    Returns (cell centres (M, 2), weights (M,), labels (M,)). Binning makes m_sem independent of
    how densely a landmark was observed (voxel counts)."""
    xy = np.asarray(xy, float).reshape(-1, 2)
    labels = np.asarray(labels, int).reshape(-1)
    if len(xy) == 0:
        return np.zeros((0, 2)), np.zeros(0), np.zeros(0, int)
    w = rel_by_label[np.clip(labels, 0, len(rel_by_label) - 1)]
    keep = w > 0
    xy, labels, w = xy[keep], labels[keep], w[keep]
    if len(xy) == 0:
        return np.zeros((0, 2)), np.zeros(0), np.zeros(0, int)
    key = np.floor(xy / cell).astype(np.int64)
    k = key[:, 0] * 1_000_003 + key[:, 1]
    order = np.lexsort((-w, k))  # per cell, most relevant first
    k_sorted = k[order]
    first = np.r_[True, k_sorted[1:] != k_sorted[:-1]]
    idx = order[first]
    centres = (key[idx] + 0.5) * cell
    return centres, w[idx], labels[idx]


@dataclasses.dataclass(kw_only=True)
class ObservationValueMap:
    candidates: Candidates
    m_act: np.ndarray
    m_sem: np.ndarray
    m_traj: np.ndarray
    m_heu: np.ndarray
    m_bar: np.ndarray  # N(weighted sum of the normalised components)
    heuristic_direction: np.ndarray  # (2,) unit vector used by m_heu
    heuristic_source: str  # "hint" | "landmark" | "heading"


def observation_value_map(*, candidates: Candidates, robot_xy, robot_yaw: float,
                          frontier_xy: np.ndarray, frontier_size: np.ndarray,
                          landmark_xy: np.ndarray, landmark_w: np.ndarray,
                          history_xy: np.ndarray, direction_hint: np.ndarray | None,
                          params: ValueMapParams) -> ObservationValueMap:
    p = candidates.xy
    robot_xy = np.asarray(robot_xy, float)
    frontier_xy = np.asarray(frontier_xy, float).reshape(-1, 2)
    fw = np.log1p(np.asarray(frontier_size, float).reshape(-1))
    travel = np.exp(-candidates.distance / params.travel_length)
    m_act = _gauss_sum(p, frontier_xy, fw, params.sigma_act) * travel
    m_sem = _gauss_sum(p, np.asarray(landmark_xy).reshape(-1, 2), np.asarray(landmark_w), params.r_sem)
    m_traj = -_gauss_sum(p, np.asarray(history_xy, float).reshape(-1, 2),
                         np.ones(len(np.asarray(history_xy).reshape(-1, 2))), params.sigma_traj)
    # Predicted direction d_t.
    if direction_hint is not None and np.all(np.isfinite(direction_hint)) and np.linalg.norm(direction_hint) > 0:
        d, src = np.asarray(direction_hint, float) / np.linalg.norm(direction_hint), "hint"
    elif len(landmark_w) and float(np.max(landmark_w)) > 0:
        k = int(np.argmax(landmark_w))
        v = np.asarray(landmark_xy)[k] - robot_xy
        n = np.linalg.norm(v)
        d, src = (v / n, "landmark") if n > 1e-6 else (np.array([math.cos(robot_yaw), math.sin(robot_yaw)]), "heading")
    else:
        d, src = np.array([math.cos(robot_yaw), math.sin(robot_yaw)]), "heading"
    v = p - robot_xy
    n = np.linalg.norm(v, axis=1)
    cos = np.where(n > 1e-6, (v @ d) / np.maximum(n, 1e-6), 0.0)
    m_heu = np.maximum(0.0, cos)
    if src == "heading" and params.heuristic_fallback == "none":
        m_heu = np.zeros(len(p))
    total = (params.w_act * normalize(m_act) + params.w_sem * normalize(m_sem)
             + params.w_traj * normalize(m_traj) + params.w_heu * normalize(m_heu))
    return ObservationValueMap(candidates=candidates, m_act=m_act, m_sem=m_sem, m_traj=m_traj, m_heu=m_heu,
                               m_bar=normalize(total), heuristic_direction=d, heuristic_source=src)


def thin_history(history_xy: np.ndarray, stride: float) -> np.ndarray:
    """Keeps history points at least `stride` apart (bounded cost of m_traj)."""
    h = np.asarray(history_xy, float).reshape(-1, 2)
    if len(h) == 0:
        return h
    key = np.floor(h / stride).astype(np.int64)
    _, idx = np.unique(key, axis=0, return_index=True)
    return h[np.sort(idx)]
