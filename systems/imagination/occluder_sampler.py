"""Occluder-aware camera-trajectory sampling (paper Sec. 3.1 and Appendix B), pure-numpy core.

Pipeline (one call of :func:`sample_trajectories`):

1. Back-projection, x(p) = D(p) K⁻¹ [u, v, 1]ᵀ on every ``pixel_stride``-th pixel, pixel centres
   at (j + 0.5, i + 0.5) (the convention of systems/perception/rgbd_sensor.py and scenes/mesh.py), then to
   world with X_WC. Depth 0, negative or non-finite is invalid (DESIGN.md §4).
2. Ground removal by height: points with z < ``ground_z_max`` (the floor is z = 0 in W, the pose
   comes from the base state). Points above ``max_point_z`` and, when a label image is given,
   points labelled as structure (wall / floor / door) are dropped as well.
3. Clustering: the remaining points are projected onto a 2D grid of ``cluster_cell`` cells and the
   8-connected components of occupied cells are the clusters C_j. Clusters that are tiny, low, or
   longer than ``max_occluder_extent`` (walls seen without labels) are not candidates.
4. Forward candidates |wrap(∠(x̄_j − x_t) − ψ_t)| ≤ θ_fwd, ranked by
   ρ_j = Ā_j + (1 − d̄_j) + h̄_j, h_j = max{0, cos(∠(x̄_j − x_t) − ψ_t)}; O_t = argmax ρ_j.
5. B_t = convex hull of O_t's ground projection; c_t = mean of B_t, r_t = max ‖b − c_t‖,
   d_c = max(r_t + r_robot + δ, d_c^min); θ(b) = atan2(b_y − c_y, b_x − c_x) over the part of B_t
   that faces the camera, unwrapped around θ_0 (the camera's azimuth about c_t) -> [θ_min, θ_max].
6. Lateral targets, arc lengths d_v = clamp(d_c |wrap(θ_v − θ_0)|, d_v^min, d_v^max), terminal
   angles θ̄_v = θ_0 + sgn(wrap(θ_v − θ_0)) d_v / d_c, poses on the orbit of radius d_c looking
   at c_t; the over-the-top path U at θ_U = (θ_min + θ_max)/2 with z_k = z_cam + h_max sin(π η_k).
7. Filtering: lateral paths must keep r_robot clear of OCCUPIED / NEGATIVE cells (truncated to
   their longest clear prefix, or dropped); U checks its anchor and viewing direction.

Choices the paper leaves open are listed on :class:`SamplerParams` and in the function docs
(BUILD_NOTES.md collects them). Angles are radians in the code, degrees in YAML.
"""

import dataclasses
import math
import time

import cv2
import numpy as np
from scipy import ndimage

from systems.types import NEGATIVE, OCCUPIED, OccupancyMap, RgbdFrame

# ----------------------------------------------------------------------------------------------
# Configuration and result types
# ----------------------------------------------------------------------------------------------


@dataclasses.dataclass(kw_only=True)
class SamplerParams:
    # ---- paper Table 3 (DESIGN.md §7) ----
    # The ensemble V (N = len(kinds)); any subset / order of "L", "R", "U".
    kinds: list[str] = dataclasses.field(default_factory=lambda: ["L", "R", "U"])
    n_pose: int = 24  # N_pose: camera poses per trajectory
    safety_margin: float = 0.20  # δ, m: buffer added to the occluder radius
    d_c_min: float = 1.0  # d_c^min, m: minimum orbital distance
    delta_theta_deg: float = 20.0  # Δθ: angular expansion beyond the visible occluder span
    d_v_min: float = 1.0  # d_v^min, m: minimum lateral arc length
    d_v_max: float = 3.0  # d_v^max, m: maximum lateral arc length
    theta_fwd_deg: float = 45.0  # θ_fwd: forward cone half-angle for candidates (open in paper)
    h_max: float = 1.2  # m, over-the-top lift at η = 0.5 (open in paper)
    # r_robot of d_c = r + r_robot + δ, m (DESIGN §5: 0.35). The orbit is a camera path for imagination,
    # never driven, so it keeps the design value rather than the footprint's 0.383 m circumscribed radius.
    robot_radius: float = 0.35
    # ---- point cloud (open in paper) ----
    pixel_stride: int = 4  # back-project every n-th pixel in u and v (4: 160x120 points at 640x480)
    pixel_offset: float = 0.5  # pixel (i, j) has its centre at (u, v) = (j + off, i + off)
    min_depth: float = 0.1  # m, shorter depths are invalid
    max_depth: float = 5.0  # m, longer depths are ignored (the "local" point cloud)
    ground_z_max: float = 0.06  # m, points below this world height are ground (and pits)
    max_point_z: float = 2.0  # m, points above this (ceilings, lamps) are ignored
    # Category ids dropped before clustering when a label image exists (wall, floor, door).
    structure_labels: list[int] = dataclasses.field(default_factory=lambda: [30, 31, 32])
    # ---- clustering (open in paper) ----
    cluster_cell: float = 0.10  # m, ground-grid cell for connected-component clustering
    min_points_per_cell: int = 1  # a grid cell needs this many points to be occupied
    min_cluster_pixels: int = 200  # drop clusters covering fewer full-resolution pixels
    min_occluder_top_z: float = 0.20  # m, a cluster must reach this height to occlude anything
    max_occluder_extent: float = 3.0  # m, clusters longer than this are structure (walls), not occluders
    # ---- ranking ----
    # Projected area A_j: "ground" (occupied cells x cell², the ground projection) | "image"
    # (fraction of the image the cluster covers).
    area_mode: str = "ground"
    rank_normalization: str = "max"  # "max": x / max over candidates | "minmax": the paper's N(·)
    normalization_eps: float = 1e-6  # ε of the min-max normalisation N(·)
    # ---- boundary ----
    hull_collinear_tol: float = 0.005  # m, hull vertices this close to their neighbours' chord are dropped
    # ---- trajectory naming / filtering ----
    # "robot_side": L = θ_min − Δθ ends on the robot's left in W (z up) | "paper_literal":
    # θ_L = θ_max + Δθ as printed (the robot's right in a right-handed frame).
    lateral_naming: str = "robot_side"
    # Occupancy codes that block a lateral pose within r_robot (OCCUPIED, NEGATIVE).
    blocking_cells: list[int] = dataclasses.field(default_factory=lambda: [2, 3])
    truncate_min_fraction: float = 1.0  # a truncated lateral path is kept if its arc >= this x d_v^min
    u_anchor_radius: float = 0.0  # m, clearance required around the U anchor (0: its own cell)
    u_apex_margin: float = 0.05  # m, the U apex must be this far above the occluder's top
    # ---- beyond the paper (defaults = the paper) ----
    max_occluders: int = 1  # sample around the top-k ranked occluders
    max_trajectories: int = 3  # budget of valid trajectories over all occluders


@dataclasses.dataclass(kw_only=True)
class CameraTrajectory:
    """One virtual camera path for the world model."""

    kind: str = ""  # "L" | "R" | "U"
    # (N_pose, 4, 4) camera poses X_WC in Drake camera axes (x right, y down, z forward).
    poses: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 4, 4)))
    valid: bool = False
    reason: str = ""
    occluder_id: int = -1  # Occluder.id this path orbits
    theta_target: float = math.nan  # θ_v (θ_U for U), rad
    theta_terminal: float = math.nan  # θ̄_v actually reached (after truncation), rad
    arc_length: float = 0.0  # m, horizontal arc length d_c |θ̄ − θ_0| (0 for U)
    truncated: bool = False


@dataclasses.dataclass(kw_only=True)
class Occluder:
    id: int = -1  # cluster id (index into SamplerResult.candidates' ids)
    points: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 3)))  # (M, 3) world points
    centroid: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(2))  # x̄_j, mean of the points' xy
    boundary: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 2)))  # (B, 2) B_t, CCW hull vertices
    visible: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, bool))  # (B,) faces the camera
    center: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(2))  # c_t
    radius: float = 0.0  # r_t, m
    d_c: float = 0.0  # m
    theta_min: float = 0.0  # rad, unwrapped around theta_0
    theta_max: float = 0.0
    theta_0: float = 0.0  # rad, camera azimuth about c_t
    top_z: float = 0.0  # m, highest point
    category: int = 0  # majority label of the points (0 = unknown / no labels)
    rho: float = 0.0  # ranking score ρ_j
    rank: int = -1  # 0 = the primary occluder O_t


@dataclasses.dataclass(kw_only=True)
class Candidate:
    """One row of the ranking table (every cluster that survived the size filter)."""

    id: int
    centroid: np.ndarray  # x̄_j (2,)
    n_points: int
    area: float  # A_j (ground m² or image fraction, SamplerParams.area_mode)
    distance: float  # d_j = ‖x̄_j − x_t‖, m
    bearing: float  # wrap(∠(x̄_j − x_t) − ψ_t), rad
    h: float  # max{0, cos(bearing)}
    top_z: float  # m, highest point (NaN unless the cluster was sampled around)
    forward: bool = False
    A_bar: float = math.nan
    d_bar: float = math.nan
    h_bar: float = math.nan
    rho: float = math.nan
    rank: int = -1  # order by ρ among forward candidates
    note: str = ""  # why it is not a candidate / not used


@dataclasses.dataclass(kw_only=True)
class SamplerResult:
    occluder: Occluder | None = None  # O_t (the primary occluder) or None
    occluders: list = dataclasses.field(default_factory=list)  # all occluders sampled (max_occluders)
    trajectories: list = dataclasses.field(default_factory=list)  # CameraTrajectory, valid or not
    reason: str = "no frame"  # "ok: ..." or why there are no trajectories
    candidates: list = dataclasses.field(default_factory=list)  # Candidate table
    stats: dict = dataclasses.field(default_factory=dict)  # counts and per-stage timings (ms)

    @property
    def valid_trajectories(self) -> list:
        return [t for t in self.trajectories if t.valid]


# ----------------------------------------------------------------------------------------------
# Small helpers
# ----------------------------------------------------------------------------------------------


def wrap_angle(a):
    """wrap(·) to [−π, π)."""
    return (np.asarray(a, float) + np.pi) % (2 * np.pi) - np.pi


def _wrap(a: float) -> float:
    return float((a + math.pi) % (2 * math.pi) - math.pi)


def yaw_of(X: np.ndarray) -> float:
    """Heading ψ of a body whose x axis is forward: the world-xy angle of its x axis."""
    return math.atan2(X[1, 0], X[0, 0])


def _in_set(a: np.ndarray, values) -> np.ndarray:
    """np.isin for a handful of values (faster than np.isin's sort for small sets)."""
    a = np.asarray(a)
    out = np.zeros(a.shape, bool)
    for v in values:
        out |= a == v
    return out


def normalize_scores(x: np.ndarray, mode: str = "max", eps: float = 1e-6) -> np.ndarray:
    """Candidate-score normalisation for the ranking.

    ``max``: x / max(x) (x ≥ 0; a single candidate maps to 1, all-zero maps to 0).
    ``minmax``: the paper's N(x) = (x − min) / (max − min + ε) (a single candidate maps to 0).
    """
    x = np.asarray(x, float)
    if x.size == 0:
        return x.copy()
    if mode == "max":
        m = float(np.max(x))
        return x / m if m > 0 else np.zeros_like(x)
    if mode == "minmax":
        lo, hi = float(np.min(x)), float(np.max(x))
        return (x - lo) / (hi - lo + eps)
    raise ValueError(f"rank_normalization must be 'max' or 'minmax', got {mode!r}")


# ----------------------------------------------------------------------------------------------
# 1-3: point cloud, ground removal, clustering
# ----------------------------------------------------------------------------------------------


def back_project(depth: np.ndarray, K: np.ndarray, X_WC: np.ndarray, *, stride: int = 1,
                 pixel_offset: float = 0.5, min_depth: float = 0.0, max_depth: float = np.inf,
                 z_min: float = -np.inf, z_max: float = np.inf):
    """x(p) = D(p) K⁻¹ [u, v, 1]ᵀ for valid pixels, expressed in W: p_W = R_WC x(p) + p_WC.

    Every `stride`-th pixel in u and v is used; pixel (i, j) is at (u, v) = (j + off, i + off).
    Depth that is non-finite, <= min_depth (and <= 0) or > max_depth is invalid. Points whose
    world z is outside [z_min, z_max] (ground removal) are dropped; the world z is computed
    first, so dropped points cost little.

    Returns (p_W (N, 3) float64, flat pixel indices (N,) into the full image, number of
    non-finite depth pixels sampled, number of valid points below z_min). Raises ValueError for
    malformed shapes or a singular / non-finite K or X_WC.
    """
    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise ValueError(f"depth must be a 2D image, got shape {depth.shape}")
    K = np.asarray(K, float)
    X_WC = np.asarray(X_WC, float)
    if K.shape != (3, 3) or X_WC.shape != (4, 4):
        raise ValueError(f"K must be 3x3 and X_WC 4x4, got {K.shape} and {X_WC.shape}")
    if not np.all(np.isfinite(K)) or not np.all(np.isfinite(X_WC)):
        raise ValueError("K or X_WC is not finite")
    if abs(np.linalg.det(K)) < 1e-12 or np.linalg.cond(K) > 1e12:
        raise ValueError("K is singular")
    s = max(1, int(stride))
    H, W = depth.shape
    sub = depth[::s, ::s].astype(np.float64)
    h, w = sub.shape
    with np.errstate(invalid="ignore"):
        valid = (sub > max(min_depth, 0.0)) & (sub <= max_depth)  # NaN compares False
    n_nonfinite = int(np.count_nonzero(~np.isfinite(sub)))
    u = np.arange(w) * s + pixel_offset
    v = np.arange(h) * s + pixel_offset
    M = X_WC[:3, :3] @ np.linalg.inv(K)  # R_WC K⁻¹: world direction per unit depth
    t = X_WC[:3, 3]
    # World z of every sampled pixel from outer sums (no (N, 3) pixel matrix), then the band.
    rz = (M[2, 0] * u)[None, :] + (M[2, 1] * v + M[2, 2])[:, None]
    z = sub * rz
    z += t[2]
    with np.errstate(invalid="ignore"):
        below = valid & (z < z_min)
        keep = valid & (z >= z_min) & (z <= z_max)
    ii, jj = np.nonzero(keep)
    d = sub[ii, jj]
    uu, vv = u[jj], v[ii]
    p_W = np.empty((len(d), 3))
    p_W[:, 0] = d * (M[0, 0] * uu + M[0, 1] * vv + M[0, 2]) + t[0]
    p_W[:, 1] = d * (M[1, 0] * uu + M[1, 1] * vv + M[1, 2]) + t[1]
    p_W[:, 2] = z[ii, jj]
    return p_W, ii * s * W + jj * s, n_nonfinite, int(np.count_nonzero(below))


@dataclasses.dataclass(kw_only=True)
class Clusters:
    point_cluster: np.ndarray  # (N,) int, 0 = not clustered, 1..M cluster id
    n_clusters: int
    cell_labels: np.ndarray  # (nx, ny) int grid of component ids
    origin: np.ndarray  # xy of grid cell (0, 0)'s lower-left corner
    cell: float


def cluster_points(xy: np.ndarray, cell: float, min_points_per_cell: int = 1) -> Clusters:
    """Connected components (8-neighbourhood) of the occupied cells of a ground grid."""
    xy = np.asarray(xy, float).reshape(-1, 2)
    if len(xy) == 0:
        return Clusters(point_cluster=np.zeros(0, int), n_clusters=0,
                        cell_labels=np.zeros((0, 0), np.int32), origin=np.zeros(2), cell=cell)
    origin = xy.min(0)
    idx = np.floor((xy - origin) / cell).astype(np.int64)
    nx, ny = int(idx[:, 0].max()) + 1, int(idx[:, 1].max()) + 1
    flat = idx[:, 0] * ny + idx[:, 1]
    counts = np.bincount(flat, minlength=nx * ny).reshape(nx, ny)
    occupied = counts >= max(1, min_points_per_cell)
    labels, n = ndimage.label(occupied, structure=np.ones((3, 3), bool))
    return Clusters(point_cluster=labels.ravel()[flat], n_clusters=int(n), cell_labels=labels,
                    origin=origin, cell=cell)


# ----------------------------------------------------------------------------------------------
# 4: forward candidates and ranking
# ----------------------------------------------------------------------------------------------


def rank_candidates(centroids: np.ndarray, areas: np.ndarray, robot_xy, robot_yaw: float,
                    theta_fwd: float, mode: str = "max", eps: float = 1e-6) -> dict:
    """Forward test and ρ_j = Ā_j + (1 − d̄_j) + h̄_j over the forward candidates.

    Returns arrays (one entry per input cluster): bearing, h, distance, forward, A_bar, d_bar,
    h_bar, rho (NaN where not forward) and order (indices of forward clusters, best first; ties
    go to the nearer cluster).
    """
    centroids = np.asarray(centroids, float).reshape(-1, 2)
    areas = np.asarray(areas, float).reshape(-1)
    delta = centroids - np.asarray(robot_xy, float)[:2]
    bearing = wrap_angle(np.arctan2(delta[:, 1], delta[:, 0]) - robot_yaw)
    distance = np.hypot(delta[:, 0], delta[:, 1])
    h = np.maximum(0.0, np.cos(bearing))
    forward = np.abs(bearing) <= theta_fwd + 1e-12
    n = len(centroids)
    A_bar = np.full(n, np.nan)
    d_bar = np.full(n, np.nan)
    h_bar = np.full(n, np.nan)
    rho = np.full(n, np.nan)
    f = np.nonzero(forward)[0]
    if len(f):
        A_bar[f] = normalize_scores(areas[f], mode, eps)
        d_bar[f] = normalize_scores(distance[f], mode, eps)
        h_bar[f] = normalize_scores(h[f], mode, eps)
        rho[f] = A_bar[f] + (1.0 - d_bar[f]) + h_bar[f]
        # Best first: larger ρ, then smaller distance.
        order = f[np.lexsort((distance[f], -rho[f]))]
    else:
        order = np.zeros(0, int)
    return dict(bearing=bearing, h=h, distance=distance, forward=forward, A_bar=A_bar,
                d_bar=d_bar, h_bar=h_bar, rho=rho, order=order)


# ----------------------------------------------------------------------------------------------
# 5: boundary, orbit centre, angular span
# ----------------------------------------------------------------------------------------------


def _prune_collinear(V: np.ndarray, tol: float) -> np.ndarray:
    """Drops convex-polygon vertices so that every dropped vertex is within `tol` of the chord
    between the kept vertices around it (greedy sweeps, at least 3 vertices stay)."""

    def dist(p, a, c):
        ex, ey = c[0] - a[0], c[1] - a[1]
        L = math.hypot(ex, ey)
        if L == 0:
            return math.hypot(p[0] - a[0], p[1] - a[1])
        return abs(ex * (p[1] - a[1]) - ey * (p[0] - a[0])) / L

    pts = [(float(x), float(y)) for x, y in V]
    for _ in range(2):  # the second sweep revisits the wrap-around vertices
        n = len(pts)
        if n <= 3:
            break
        out, skipped = [pts[0]], []
        for i in range(1, n):
            c = pts[i + 1] if i + 1 < n else out[0]
            if len(out) + (n - i) > 3 and all(dist(p, out[-1], c) <= tol for p in skipped + [pts[i]]):
                skipped.append(pts[i])
            else:
                out.append(pts[i])
                skipped = []
        pts = out[1:] + out[:1]  # rotate so the old first vertex is tested in the next sweep
    return np.array(pts, float).reshape(-1, 2)


_PREFILTER_DIRS = np.stack([np.cos(np.arange(16) * np.pi / 8), np.sin(np.arange(16) * np.pi / 8)], 0)
_PREFILTER_TOL = 1e-3  # m: points this close to the inner polygon may be dropped (hull error <= this)


def _hull_prefilter(xy: np.ndarray) -> np.ndarray:
    """Indices of the points that can be hull vertices (Akl–Toussaint): points inside the polygon
    of the extreme points in 16 directions, or within _PREFILTER_TOL outside it, are dropped, so
    the hull of the rest is the exact hull up to _PREFILTER_TOL (a sliver of points on one plane
    would otherwise survive the test by rounding)."""
    xt = np.ascontiguousarray(xy.T)  # (2, N): row-wise reductions are contiguous
    ext = np.argmax(_PREFILTER_DIRS.T @ xt, axis=1)  # CCW order of directions -> CCW polygon
    _, first = np.unique(ext, return_index=True)
    ext = ext[np.sort(first)]
    if len(ext) < 3:
        return np.arange(len(xy))
    Q = xy[ext]
    E = np.roll(Q, -1, axis=0) - Q
    L = np.hypot(E[:, 0], E[:, 1])
    if np.any(L == 0):
        return np.arange(len(xy))
    # Signed distance (m, > 0 on the inner side) of every point to every edge's line: (m, N).
    nx, ny = (-E[:, 1] / L)[:, None], (E[:, 0] / L)[:, None]
    dist = nx * (xt[0] - Q[:, 0:1]) + ny * (xt[1] - Q[:, 1:2])
    keep = np.any(dist < -_PREFILTER_TOL, axis=0)
    keep[ext] = True
    return np.nonzero(keep)[0]


def convex_boundary(xy: np.ndarray, collinear_tol: float = 0.0) -> np.ndarray:
    """B_t: convex hull vertices (CCW, float64 coordinates of the input points) of a 2D point set.

    cv2.convexHull (Sklansky) finds the hull on float32 copies; the returned vertices are the
    original float64 points, with duplicates and (near-)collinear vertices removed. A point set
    with no area gives its two extreme points (a segment) or a single point.
    """
    xy = np.asarray(xy, float).reshape(-1, 2)
    if len(xy) == 0:
        return np.zeros((0, 2))
    if len(xy) >= 3:
        sub = _hull_prefilter(xy) if len(xy) > 256 else np.arange(len(xy))
        idx = cv2.convexHull(xy[sub].astype(np.float32), returnPoints=False).ravel()
        V = xy[sub[idx]]
    else:
        V = xy.copy()
    # Remove exact duplicates, keep order.
    _, first = np.unique(V, axis=0, return_index=True)
    V = V[np.sort(first)]
    if len(V) >= 3:
        x, y = V[:, 0], V[:, 1]
        area2 = float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))
        if area2 < 0:
            V = V[::-1]
        V = _prune_collinear(V, max(collinear_tol, 1e-12))
        if len(V) == 3:  # the prune stops at 3; a flat triangle is a segment
            a, b, c = V
            if abs((b - a)[0] * (c - a)[1] - (b - a)[1] * (c - a)[0]) <= 1e-12:
                V = np.array([V[np.argmin(V @ (c - a))], V[np.argmax(V @ (c - a))]])
    if len(V) == 2 and np.all(V[0] == V[1]):
        V = V[:1]
    return V


def visible_vertices(boundary: np.ndarray, eye_xy) -> np.ndarray:
    """(B,) mask of the CCW hull vertices that face the point `eye_xy` (the camera).

    A vertex faces the camera if it ends an edge whose outer side the camera is on, so the two
    silhouette vertices are included. A segment (B = 2) is seen from both sides unless the eye is
    on its line. Empty mask: the eye is inside the hull (or on an edge's line for B = 2).
    """
    V = np.asarray(boundary, float).reshape(-1, 2)
    e = np.asarray(eye_xy, float)[:2]
    B = len(V)
    if B < 2:
        return np.zeros(B, bool)
    if B == 2:
        a, b = V
        cr = (b - a)[0] * (e - a)[1] - (b - a)[1] * (e - a)[0]
        return np.full(2, abs(cr) > 1e-12)
    Vn = np.roll(V, -1, axis=0)
    edge = Vn - V
    rel = e - V
    cross = edge[:, 0] * rel[:, 1] - edge[:, 1] * rel[:, 0]
    facing = cross < -1e-12  # the eye is right of a CCW edge -> outside it
    return facing | np.roll(facing, 1)


@dataclasses.dataclass(kw_only=True)
class OrbitGeometry:
    center: np.ndarray  # c_t
    radius: float  # r_t
    d_c: float
    theta_0: float  # camera azimuth about c_t, in [−π, π)
    theta_min: float  # unwrapped around theta_0: theta_0 − π <= theta_min <= theta_0 <= theta_max
    theta_max: float
    visible: np.ndarray  # (B,) bool
    thetas: np.ndarray  # (B,) θ(b) unwrapped around theta_0 (all vertices)


def orbit_geometry(boundary: np.ndarray, camera_xy, *, robot_radius: float, safety_margin: float,
                   d_c_min: float) -> OrbitGeometry:
    """c_t, r_t, d_c (paper Eq. B.4), θ_0 and the occluder span [θ_min, θ_max].

    θ(b) = atan2(b_y − c_y, b_x − c_x) is taken over the boundary vertices that face the camera
    (the hull is closed around c_t, so over all of B_t the span would be the full circle) and
    unwrapped to (θ_0 − π, θ_0 + π], which makes the span contiguous and contain θ_0.
    Raises ValueError for a degenerate boundary or a camera inside the hull.
    """
    B = np.asarray(boundary, float).reshape(-1, 2)
    if len(B) < 2:
        raise ValueError("degenerate boundary (fewer than 2 distinct points)")
    c = B.mean(axis=0)
    r = float(np.max(np.linalg.norm(B - c, axis=1)))
    d_c = max(r + robot_radius + safety_margin, d_c_min)
    cam = np.asarray(camera_xy, float)[:2]
    theta_0 = _wrap(math.atan2(cam[1] - c[1], cam[0] - c[0]))
    vis = visible_vertices(B, cam)
    if not vis.any():
        raise ValueError("camera inside the occluder hull (no boundary faces the camera)")
    th = theta_0 + wrap_angle(np.arctan2(B[:, 1] - c[1], B[:, 0] - c[0]) - theta_0)
    return OrbitGeometry(center=c, radius=r, d_c=float(d_c), theta_0=theta_0,
                         theta_min=float(th[vis].min()), theta_max=float(th[vis].max()),
                         visible=vis, thetas=th)


# ----------------------------------------------------------------------------------------------
# 6: trajectory parameterisation
# ----------------------------------------------------------------------------------------------


def lateral_targets(theta_min: float, theta_max: float, delta_theta: float,
                    naming: str = "robot_side") -> dict:
    """θ_L, θ_R. The paper: θ_L = θ_max + Δθ, θ_R = θ_min − Δθ.

    In W (z up, right-handed) θ grows counter-clockwise seen from above, so from the camera's
    side of the occluder θ_max + Δθ lies on the robot's *right*. ``robot_side`` (default) names
    by side: L = θ_min − Δθ (the path ends on the robot's left), R = θ_max + Δθ — the paper's
    left/right bypass in a left-handed ground frame such as Habitat's (x, z). ``paper_literal``
    uses the symbols as printed.
    """
    ccw, cw = theta_max + delta_theta, theta_min - delta_theta
    if naming == "robot_side":
        return {"L": cw, "R": ccw}
    if naming == "paper_literal":
        return {"L": ccw, "R": cw}
    raise ValueError(f"lateral_naming must be 'robot_side' or 'paper_literal', got {naming!r}")


def lateral_arc(theta_v: float, theta_0: float, d_c: float, d_v_min: float, d_v_max: float):
    """d_v = clamp(d_c |wrap(θ_v − θ_0)|, d_v^min, d_v^max), θ̄_v = θ_0 + sgn(wrap(θ_v − θ_0)) d_v / d_c."""
    w = _wrap(theta_v - theta_0)
    d_v = min(max(d_c * abs(w), d_v_min), d_v_max)
    theta_bar = theta_0 + float(np.sign(w)) * d_v / d_c
    return d_v, theta_bar


def etas(n_pose: int) -> np.ndarray:
    """η_k = k / (N_pose − 1), k = 0..N_pose − 1 (a single pose has η = 0)."""
    if n_pose < 1:
        raise ValueError("n_pose must be >= 1")
    return np.arange(n_pose) / max(n_pose - 1, 1)


def look_at_poses(positions: np.ndarray, target) -> np.ndarray:
    """X_WC (N, 4, 4) in Drake camera axes at `positions`, z_C towards `target`, x_C horizontal.

    Yaw ψ_k = atan2(t_y − p_y, t_x − p_x) (the paper's heading); pitch down by
    atan2(p_z − t_z, ‖t − p‖_xy); no roll. Positions straight above the target keep ψ = 0's axes.
    """
    P = np.asarray(positions, float).reshape(-1, 3)
    t = np.asarray(target, float).reshape(3)
    d = t - P
    psi = np.arctan2(d[:, 1], d[:, 0])
    horiz = np.hypot(d[:, 0], d[:, 1])
    pitch = np.arctan2(-d[:, 2], horiz)  # > 0 looks down
    cps, sps, cpt, spt = np.cos(psi), np.sin(psi), np.cos(pitch), np.sin(pitch)
    z_C = np.stack([cps * cpt, sps * cpt, -spt], axis=1)
    x_C = np.stack([sps, -cps, np.zeros_like(psi)], axis=1)  # right of the heading
    y_C = np.cross(z_C, x_C)
    X = np.tile(np.eye(4), (len(P), 1, 1))
    X[:, :3, 0], X[:, :3, 1], X[:, :3, 2], X[:, :3, 3] = x_C, y_C, z_C, P
    return X


def orbit_positions(center, d_c: float, theta_0: float, theta_end: float, z: np.ndarray | float,
                    n_pose: int) -> np.ndarray:
    """p_k = [c_x + d_c cos φ_k, c_y + d_c sin φ_k, z_k], φ_k = (1 − η_k) θ_0 + η_k θ_end."""
    eta = etas(n_pose)
    phi = (1.0 - eta) * theta_0 + eta * theta_end
    c = np.asarray(center, float)
    z = np.broadcast_to(np.asarray(z, float), eta.shape)
    return np.stack([c[0] + d_c * np.cos(phi), c[1] + d_c * np.sin(phi), z], axis=1)


def lateral_poses(geom: OrbitGeometry, theta_end: float, z_cam: float, n_pose: int) -> np.ndarray:
    """Lateral camera poses on the orbit, level, each looking at c_t (at the camera's height)."""
    P = orbit_positions(geom.center, geom.d_c, geom.theta_0, theta_end, z_cam, n_pose)
    return look_at_poses(P, [geom.center[0], geom.center[1], z_cam])


def u_heights(z_cam: float, h_max: float, n_pose: int) -> np.ndarray:
    """z_k^(U) = z_cam + h_max sin(π η_k)."""
    return z_cam + h_max * np.sin(np.pi * etas(n_pose))


def u_poses(geom: OrbitGeometry, z_cam: float, h_max: float, n_pose: int) -> np.ndarray:
    """Over-the-top path: a fixed horizontal anchor on the orbit at θ_U = (θ_min + θ_max)/2
    (the paper gives only θ_U and z_k; "its horizontal anchor" is one xy), rising to
    z_cam + h_max at η = 0.5 and back, always looking at c_t at the camera's height (level at
    η = 0 and 1, pitched down over the occluder in between)."""
    theta_u = 0.5 * (geom.theta_min + geom.theta_max)
    P = orbit_positions(geom.center, geom.d_c, theta_u, theta_u, u_heights(z_cam, h_max, n_pose), n_pose)
    return look_at_poses(P, [geom.center[0], geom.center[1], z_cam])


# ----------------------------------------------------------------------------------------------
# 7: traversability and clearance
# ----------------------------------------------------------------------------------------------


def blocked_positions(occ: OccupancyMap | None, xy: np.ndarray, radius: float,
                      blocking=(OCCUPIED, NEGATIVE)) -> np.ndarray:
    """(N,) True where a blocking cell (default OCCUPIED or NEGATIVE) has any part closer than
    `radius` to the point. UNKNOWN, FREE and out-of-map cells do not block (what lies behind an
    occluder is unknown by definition). radius 0 checks the cell containing the point."""
    xy = np.asarray(xy, float).reshape(-1, 2)
    if occ is None or occ.cells.size == 0 or len(xy) == 0:
        return np.zeros(len(xy), bool)
    res = float(occ.resolution)
    radius = max(float(radius), 1e-9)
    m = int(math.ceil(radius / res)) + 1
    r0, c0 = occ.world_to_cell(xy)
    dr, dc = np.mgrid[-m:m + 1, -m:m + 1]
    rr = r0[:, None] + dr.ravel()[None, :]
    cc = c0[:, None] + dc.ravel()[None, :]
    x0 = occ.origin[0] + cc * res
    y0 = occ.origin[1] + rr * res
    px, py = xy[:, 0:1], xy[:, 1:2]
    dx = np.maximum(np.maximum(x0 - px, px - (x0 + res)), 0.0)
    dy = np.maximum(np.maximum(y0 - py, py - (y0 + res)), 0.0)
    near = dx * dx + dy * dy < radius * radius
    inb = occ.in_bounds(rr, cc)
    vals = occ.cells[np.clip(rr, 0, occ.cells.shape[0] - 1), np.clip(cc, 0, occ.cells.shape[1] - 1)]
    return np.any(near & inb & _in_set(vals, blocking), axis=1)


def filter_lateral(geom: OrbitGeometry, theta_bar: float, z_cam: float, occ: OccupancyMap | None,
                   params: SamplerParams):
    """Clearance check of a lateral path, truncation to its longest clear prefix.

    Returns (theta_end, valid, truncated, reason). A path whose first blocked pose is k > 0 is cut
    at pose k − 1 and re-sampled to N_pose poses between θ_0 and that angle (and re-checked, since
    the re-sampled poses are denser); it is kept if its arc is ≥ truncate_min_fraction · d_v^min.
    """
    n = params.n_pose
    theta_end = theta_bar
    truncated = False
    if occ is None or occ.cells.size == 0:
        return theta_end, True, False, "clearance unchecked (no occupancy map)"
    for _ in range(8):
        P = orbit_positions(geom.center, geom.d_c, geom.theta_0, theta_end, z_cam, n)
        blocked = blocked_positions(occ, P[:, :2], params.robot_radius, params.blocking_cells)
        if not blocked.any():
            arc = geom.d_c * abs(theta_end - geom.theta_0)
            if truncated:
                return theta_end, True, True, f"truncated to a clear prefix of {arc:.2f} m"
            return theta_end, True, False, "clear"
        k = int(np.argmax(blocked))
        if k == 0:
            return theta_end, False, truncated, "start pose blocked (obstacle within r_robot)"
        prefix_end = float((1 - etas(n)[k - 1]) * geom.theta_0 + etas(n)[k - 1] * theta_end)
        arc = geom.d_c * abs(prefix_end - geom.theta_0)
        need = params.truncate_min_fraction * params.d_v_min
        if arc < need - 1e-12:
            return theta_end, False, truncated, (
                f"blocked at pose {k}/{n}: clear prefix {arc:.2f} m < {need:.2f} m")
        theta_end = prefix_end
        truncated = True
    return theta_end, False, truncated, "no clear prefix found"


# ----------------------------------------------------------------------------------------------
# The sampler
# ----------------------------------------------------------------------------------------------


def trajectories_for_occluder(occl: Occluder, geom: OrbitGeometry, z_cam: float,
                              occ: OccupancyMap | None, params: SamplerParams) -> list:
    out = []
    targets = lateral_targets(geom.theta_min, geom.theta_max, math.radians(params.delta_theta_deg),
                              params.lateral_naming)
    n = params.n_pose
    for kind in params.kinds:
        if kind in ("L", "R"):
            theta_v = targets[kind]
            _, theta_bar = lateral_arc(theta_v, geom.theta_0, geom.d_c, params.d_v_min, params.d_v_max)
            theta_end, valid, truncated, why = filter_lateral(geom, theta_bar, z_cam, occ, params)
            poses = lateral_poses(geom, theta_end if valid else theta_bar, z_cam, n)
            out.append(CameraTrajectory(
                # An invalid path keeps its untruncated poses (for display), valid=False.
                kind=kind, poses=poses, valid=valid, reason=why, occluder_id=occl.id,
                theta_target=float(theta_v), theta_terminal=float(theta_end if valid else theta_bar),
                arc_length=float(geom.d_c * abs((theta_end if valid else theta_bar) - geom.theta_0)),
                truncated=truncated and valid))
        elif kind == "U":
            poses = u_poses(geom, z_cam, params.h_max, n)
            theta_u = 0.5 * (geom.theta_min + geom.theta_max)
            anchor = poses[0, :2, 3]
            to_c = geom.center - poses[:, :2, 3]
            facing = np.einsum("ij,ij->i", poses[:, :2, 2], to_c) > 0
            apex = float(z_cam + params.h_max)
            if blocked_positions(occ, anchor[None], params.u_anchor_radius, params.blocking_cells)[0]:
                valid, why = False, "anchor blocked"
            elif not (np.all(np.isfinite(poses)) and facing.all()):
                valid, why = False, "viewing direction does not face the occluder"
            elif apex < occl.top_z + params.u_apex_margin:
                valid, why = False, (f"apex {apex:.2f} m not above the occluder top "
                                     f"{occl.top_z:.2f} m + {params.u_apex_margin:.2f} m")
            else:
                valid, why = True, "anchor clear, looks over the occluder"
            out.append(CameraTrajectory(kind="U", poses=poses, valid=valid, reason=why,
                                        occluder_id=occl.id, theta_target=float(theta_u),
                                        theta_terminal=float(theta_u), arc_length=0.0))
        else:
            raise ValueError(f"unknown trajectory kind {kind!r} (L, R, U)")
    return out


def check_params(params: SamplerParams) -> None:
    """Raises ValueError for a configuration the sampler cannot run with."""
    bad = [k for k in params.kinds if k not in ("L", "R", "U")]
    if bad:
        raise ValueError(f"unknown trajectory kinds {bad} (use L, R, U)")
    if params.n_pose < 1 or params.pixel_stride < 1:
        raise ValueError("n_pose and pixel_stride must be >= 1")
    if not (params.cluster_cell > 0 and params.d_c_min > 0 and 0 < params.d_v_min <= params.d_v_max):
        raise ValueError("cluster_cell, d_c_min must be > 0 and 0 < d_v_min <= d_v_max")
    if params.area_mode not in ("ground", "image"):
        raise ValueError(f"area_mode must be 'ground' or 'image', got {params.area_mode!r}")
    if params.rank_normalization not in ("max", "minmax"):
        raise ValueError(f"rank_normalization must be 'max' or 'minmax', got {params.rank_normalization!r}")
    if params.lateral_naming not in ("robot_side", "paper_literal"):
        raise ValueError(f"lateral_naming must be 'robot_side' or 'paper_literal', got {params.lateral_naming!r}")


def _no_result(reason: str, stats: dict, candidates=None) -> SamplerResult:
    return SamplerResult(reason=reason, stats=stats, candidates=candidates or [])


def sample_from_points(points_W: np.ndarray, X_WC: np.ndarray, X_WB: np.ndarray,
                       occupancy: OccupancyMap | None, params: SamplerParams, *,
                       labels: np.ndarray | None = None, pixels_per_point: float = 1.0,
                       image_pixels: float | None = None, stats: dict | None = None) -> SamplerResult:
    """Steps 2-7 on a world point cloud (N, 3) (optionally with per-point labels).

    `pixels_per_point`: full-resolution pixels one point stands for (stride²), used by
    min_cluster_pixels and area_mode "image"; `image_pixels` (H W) turns the image area into a
    fraction of the image (else it is a pixel count).
    """
    stats = {} if stats is None else stats
    timings = stats.setdefault("timings_ms", {})
    t0 = time.perf_counter()
    P = np.asarray(points_W, float).reshape(-1, 3)
    X_WC = np.asarray(X_WC, float)
    X_WB = np.asarray(X_WB, float)
    if X_WC.shape != (4, 4) or X_WB.shape != (4, 4):
        raise ValueError("X_WC and X_WB must be 4x4")
    if not (np.all(np.isfinite(X_WC)) and np.all(np.isfinite(X_WB))):
        return _no_result("bad input: pose is not finite", stats)
    # 2. ground removal and height band; structure labels.
    keep = np.isfinite(P).all(axis=1) & (P[:, 2] >= params.ground_z_max) & (P[:, 2] <= params.max_point_z)
    stats["n_ground"] = stats.get("n_ground", 0) + int(
        np.count_nonzero(np.isfinite(P[:, 2]) & (P[:, 2] < params.ground_z_max)))
    if labels is not None and len(params.structure_labels):
        keep &= ~_in_set(labels, params.structure_labels)
    P_all, P = P, P[keep]
    lab = labels[keep] if labels is not None else None
    stats["n_nonground"] = int(len(P))
    if len(P) == 0:
        n_struct = int(np.count_nonzero(np.isfinite(P_all[:, 2]) & (P_all[:, 2] >= params.ground_z_max)))
        return _no_result("no non-ground points" + (
            f" ({n_struct} structure-labelled points removed)" if n_struct else ""), stats)
    # 3. clustering.
    cl = cluster_points(P[:, :2], params.cluster_cell, params.min_points_per_cell)
    timings["cluster"] = 1e3 * (time.perf_counter() - t0)
    ids = cl.point_cluster
    M = cl.n_clusters + 1
    count = np.bincount(ids, minlength=M)
    sx = np.bincount(ids, weights=P[:, 0], minlength=M)
    sy = np.bincount(ids, weights=P[:, 1], minlength=M)
    high = np.bincount(ids, weights=(P[:, 2] >= params.min_occluder_top_z).astype(float), minlength=M)
    cells = np.bincount(cl.cell_labels.ravel(), minlength=M)
    slices = ndimage.find_objects(cl.cell_labels)
    stats["n_clusters"] = cl.n_clusters
    robot_xy = X_WB[:2, 3]
    robot_yaw = yaw_of(X_WB)
    cand_ids, cand_notes = [], []
    big = count * pixels_per_point >= params.min_cluster_pixels
    big[0] = False
    n_tiny = int(np.count_nonzero(count[1:] > 0)) - int(np.count_nonzero(big))
    for j in np.nonzero(big)[0]:
        note = ""
        sl = slices[j - 1]
        ext = params.cluster_cell * math.hypot(sl[0].stop - sl[0].start, sl[1].stop - sl[1].start)
        if high[j] == 0:
            note = "low (below min_occluder_top_z)"
        elif ext > params.max_occluder_extent:
            # The bounding-box diagonal is an upper bound; confirm with the hull diameter of the cells.
            ii, jj = np.nonzero(cl.cell_labels[sl] == j)
            pts = (np.stack([ii + sl[0].start, jj + sl[1].start], 1) + 0.5) * params.cluster_cell
            hull = convex_boundary(pts)
            diam = float(np.max(np.linalg.norm(hull[:, None] - hull[None], axis=2))) + params.cluster_cell
            if diam > params.max_occluder_extent:
                note = f"structure (extent {diam:.1f} m > {params.max_occluder_extent:.1f} m)"
        cand_ids.append(j)
        cand_notes.append(note)
    stats["n_tiny_clusters"] = n_tiny
    cand_ids = np.asarray(cand_ids, int)
    if len(cand_ids) == 0:
        return _no_result("no clusters after size filtering", stats)
    centroids = np.stack([sx[cand_ids] / count[cand_ids], sy[cand_ids] / count[cand_ids]], axis=1)
    if params.area_mode == "ground":
        areas = cells[cand_ids] * params.cluster_cell ** 2
    elif params.area_mode == "image":
        areas = count[cand_ids] * pixels_per_point / (image_pixels or 1.0)
    else:
        raise ValueError(f"area_mode must be 'ground' or 'image', got {params.area_mode!r}")
    usable = np.array([n == "" for n in cand_notes])
    # 4. forward candidates and ranking (over usable clusters only).
    rk = rank_candidates(centroids[usable], areas[usable], robot_xy, robot_yaw,
                         math.radians(params.theta_fwd_deg), params.rank_normalization,
                         params.normalization_eps)
    full = {k: np.full(len(cand_ids), np.nan) for k in ("bearing", "h", "distance", "A_bar", "d_bar", "h_bar", "rho")}
    fwd = np.zeros(len(cand_ids), bool)
    u_idx = np.nonzero(usable)[0]
    for k in full:
        full[k][u_idx] = rk[k]
    fwd[u_idx] = rk["forward"]
    # Bearing / distance also for the unusable rows (for the table).
    dlt = centroids - robot_xy
    full["distance"] = np.hypot(dlt[:, 0], dlt[:, 1])
    full["bearing"] = wrap_angle(np.arctan2(dlt[:, 1], dlt[:, 0]) - robot_yaw)
    full["h"] = np.maximum(0.0, np.cos(full["bearing"]))
    rank_of = np.full(len(cand_ids), -1)
    rank_of[u_idx[rk["order"]]] = np.arange(len(rk["order"]))
    table = []
    for i, j in enumerate(cand_ids):
        note = cand_notes[i] or ("" if fwd[i] else "outside the forward cone")
        table.append(Candidate(
            id=int(j), centroid=centroids[i], n_points=int(count[j]), area=float(areas[i]),
            distance=float(full["distance"][i]), bearing=float(full["bearing"][i]),
            h=float(full["h"][i]), top_z=math.nan, forward=bool(fwd[i]),
            A_bar=float(full["A_bar"][i]), d_bar=float(full["d_bar"][i]), h_bar=float(full["h_bar"][i]),
            rho=float(full["rho"][i]), rank=int(rank_of[i]), note=note))
    timings["rank"] = 1e3 * (time.perf_counter() - t0) - timings["cluster"]
    order = u_idx[rk["order"]]
    if not usable.any():
        return _no_result("no occluder candidates (every cluster is structure or low)", stats, table)
    if len(order) == 0:
        return _no_result("no forward candidates", stats, table)
    # 5-7. boundary, geometry and trajectories for the best valid occluders.
    cam_xy, z_cam = X_WC[:2, 3], float(X_WC[2, 3])
    occluders, trajs, n_valid = [], [], 0
    for i in order:
        if len(occluders) >= max(1, params.max_occluders) or n_valid >= params.max_trajectories:
            break
        j = int(cand_ids[i])
        sel = np.nonzero(ids == j)[0]
        pts = P[sel]
        boundary = convex_boundary(pts[:, :2], params.hull_collinear_tol)
        try:
            geom = orbit_geometry(boundary, cam_xy, robot_radius=params.robot_radius,
                                  safety_margin=params.safety_margin, d_c_min=params.d_c_min)
        except ValueError as e:
            table[i].note = f"skipped: {e}"
            continue
        category = 0
        if lab is not None:
            lj = lab[sel]
            lj = lj[lj > 0]
            if len(lj):
                category = int(np.bincount(lj).argmax())
        occl = Occluder(id=j, points=pts, centroid=centroids[i], boundary=boundary,
                        visible=geom.visible, center=geom.center, radius=geom.radius, d_c=geom.d_c,
                        theta_min=geom.theta_min, theta_max=geom.theta_max, theta_0=geom.theta_0,
                        top_z=float(pts[:, 2].max()), category=category, rho=float(full["rho"][i]),
                        rank=len(occluders))
        table[i].top_z = occl.top_z
        occluders.append(occl)
        for tr in trajectories_for_occluder(occl, geom, z_cam, occupancy, params):
            if tr.valid and n_valid >= params.max_trajectories:
                break
            trajs.append(tr)
            n_valid += int(tr.valid)
    timings["trajectories"] = 1e3 * (time.perf_counter() - t0) - timings["cluster"] - timings["rank"]
    if not occluders:
        return _no_result("no valid occluder (" + "; ".join(
            t.note for t in table if t.note.startswith("skipped")) + ")", stats, table)
    o = occluders[0]
    summary = ", ".join(f"{t.kind} {'valid' if t.valid else 'invalid'} ({t.reason})" for t in trajs)
    reason = (f"ok: occluder {o.id} (category {o.category}, rho {o.rho:.2f}); {summary}"
              if n_valid else f"no valid trajectory around occluder {o.id}: {summary}")
    return SamplerResult(occluder=o, occluders=occluders, trajectories=trajs, reason=reason,
                         candidates=table, stats=stats)


def sample_trajectories(frame: RgbdFrame, X_WB: np.ndarray, occupancy: OccupancyMap | None,
                        params: SamplerParams) -> SamplerResult:
    """The whole sampler on one RGB-D frame. X_WB: 4x4 robot base pose (x_t, ψ_t).

    Bad data (no frame, no valid depth, non-finite pose, singular K) gives a SamplerResult with no
    trajectories and a reason; malformed shapes raise ValueError.
    """
    t0 = time.perf_counter()
    check_params(params)
    stats: dict = {"stride": int(params.pixel_stride), "timings_ms": {}}
    if frame is None or frame.depth.size == 0:
        return _no_result("no frame (empty depth)", stats)
    depth = np.asarray(frame.depth)
    if depth.ndim != 2:
        raise ValueError(f"depth must be a 2D image, got shape {depth.shape}")
    X_WB = np.asarray(X_WB, float)
    if X_WB.shape != (4, 4):
        raise ValueError(f"X_WB must be 4x4, got {X_WB.shape}")
    K = np.asarray(frame.K, float)
    X_WC = np.asarray(frame.X_WC, float)
    if K.shape != (3, 3) or X_WC.shape != (4, 4):
        raise ValueError(f"K must be 3x3 and X_WC 4x4, got {K.shape} and {X_WC.shape}")
    if not np.all(np.isfinite(X_WC)) or not np.all(np.isfinite(X_WB)):
        return _no_result("bad input: pose is not finite", stats)
    if not np.all(np.isfinite(K)):
        return _no_result("bad input: K is not finite", stats)
    if abs(np.linalg.det(K)) < 1e-12 or np.linalg.cond(K) > 1e12:
        return _no_result("bad input: K is singular", stats)
    # Back-projection with the ground removal fused in (z in [ground_z_max, max_point_z]).
    p_W, pix, n_nonfinite, n_ground = back_project(
        depth, K, X_WC, stride=params.pixel_stride, pixel_offset=params.pixel_offset,
        min_depth=params.min_depth, max_depth=params.max_depth, z_min=params.ground_z_max,
        z_max=params.max_point_z)
    H, W = depth.shape
    s = max(1, int(params.pixel_stride))
    stats.update(n_nonfinite_depth=n_nonfinite, n_ground=n_ground)
    stats["timings_ms"]["back_project"] = 1e3 * (time.perf_counter() - t0)
    if len(p_W) == 0 and n_ground == 0:
        return _no_result("no valid depth" + (f" ({n_nonfinite} non-finite pixels)" if n_nonfinite else ""),
                          stats)
    labels = None
    if frame.labels is not None and np.shape(frame.labels) == depth.shape:
        labels = np.asarray(frame.labels).ravel()[pix].astype(np.int64)
    res = sample_from_points(p_W, X_WC, X_WB, occupancy, params, labels=labels,
                             pixels_per_point=float(s * s), image_pixels=float(H * W), stats=stats)
    stats["timings_ms"]["total"] = 1e3 * (time.perf_counter() - t0)
    return res


# ----------------------------------------------------------------------------------------------
# Benchmark
# ----------------------------------------------------------------------------------------------

_BENCH_SCENE = """
format: 1
name: bench_sofa
target: cat
start: {xy: [4.0, 0.8], yaw_deg: 90}
floor: {min: [0.0, 0.0], max: [8.0, 6.0]}
walls:
  - {start: [0, 0], end: [8, 0]}
  - {start: [8, 0], end: [8, 6]}
  - {start: [8, 6], end: [0, 6]}
  - {start: [0, 6], end: [0, 0]}
objects:
  - {category: sofa, center: [4.0, 3.0], size: [2.0, 0.9, 0.8], yaw_deg: 180}
  - {category: cat, center: [4.0, 3.9], size: [0.45, 0.20, 0.30]}
  - {category: table, center: [2.0, 4.5], size: [1.2, 0.8, 0.75]}
  - {category: plant, center: [5.6, 3.6], size: [0.4, 0.4, 1.1]}
"""


def bench_sampler(repeats: int = 30, strides=(1, 2, 4)) -> list[dict]:
    """Times sample_trajectories on a rendered 640x480 frame (sofa, cat, table, plant, walls).

    Rows {name, median_s, p90_s, notes}; run on one core (callers set OMP/BLAS threads).
    """
    from models.go2.params import CameraMount
    from scenes.mesh import SceneRaycaster, scenario_mesh
    from scenes.scenario import parse_scenario
    from systems.types import FREE

    sc = parse_scenario(_BENCH_SCENE)
    cam = CameraMount()
    K = cam.intrinsics(640, 480)
    X_WB = np.eye(4)
    yaw = math.pi / 2
    X_WB[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
    X_WB[:2, 3] = sc.start.xy
    X_WC = X_WB @ cam.X_BC()
    depth, labels, rgb, _ = SceneRaycaster(scenario_mesh(sc)).render(K, X_WC, 640, 480, 0.2, 5.0)
    occ = OccupancyMap(origin=(0.0, 0.0), resolution=0.05, cells=np.full((120, 160), FREE, np.uint8),
                       explored=np.ones((120, 160), bool), timestamp=0.0)
    rows = []
    for with_labels in (True, False):
        frame = RgbdFrame(rgb=rgb, depth=depth, labels=labels if with_labels else np.zeros((0, 0), np.int32),
                          K=K, X_WC=X_WC, timestamp=0.0, source="replay")
        for s in strides:
            params = SamplerParams(pixel_stride=s)
            res = sample_trajectories(frame, X_WB, occ, params)  # warm-up
            ts, cpu = [], []
            for _ in range(repeats):
                t, c = time.perf_counter(), time.thread_time()
                sample_trajectories(frame, X_WB, occ, params)
                ts.append(time.perf_counter() - t)
                cpu.append(time.thread_time() - c)
            o = res.occluder
            rows.append(dict(
                name=f"sample_trajectories 640x480 stride {s}{' labels' if with_labels else ' no labels'}",
                median_s=float(np.median(ts)), p90_s=float(np.percentile(ts, 90)),
                notes=(f"thread CPU median {1e3 * np.median(cpu):.2f} ms; "
                       f"{res.stats.get('n_nonground', 0)} non-ground points, "
                       f"{res.stats.get('n_clusters', 0)} clusters, "
                       f"occluder category {o.category if o else None}, "
                       f"{len(res.valid_trajectories)} valid trajectories")))
    return rows
