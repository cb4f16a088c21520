"""`layout` world-model backend: a geometric LAYOUT PRIOR, not a generative model (DESIGN.md §8).

The paper's Φ is FlashWorld, a trajectory-conditioned generative 3DGS model. It is not available
here; this backend is the project's default, training-free, CPU stand-in and says so in its name
("layout"), its docs and its output (``ImaginedScene.info["what"]``). It imagines *plausible
structure* consistent with what is seen, never ground truth:

1. Back-project the observed RGB-D (subsampled) into Ŵ (= the current camera frame C_t).
2. Fit the floor plane: gravity-constrained RANSAC. The IMU's gravity direction (the only part of
   ``X_WC`` used) fixes the normal, so the hypothesis space is one-dimensional (the height) and is
   enumerated exhaustively by a height-histogram vote over points with near-vertical normals;
   the winning plane is refined by least squares (tilt ≤ ``floor_max_tilt_deg``).
3. Fit dominant walls: vertical planes from points well above the floor with horizontal normals,
   by a 2D Hough vote (normal azimuth, then offset) on their ground projection, refined by PCA.
4. Select the occluder like the paper's sampler (App. B): ground-grid clusters of the remaining
   points at least ``occluder_min_height`` tall, forward cone, score = normalised area
   + (1 − normalised distance) + heading alignment.
5. For each sample of the ensemble draw a thickness (``thickness_min``..``thickness_max``), wall
   extensions (``wall_extend_min``..``wall_extend_max`` at each end) and, with probability
   ``hypothesis_rate`` · rel(target, occluder category), an object hypothesis (a target-sized
   blob on the floor behind the drawn back, hidden by the occluder); extrude the occluder's
   observed front surface backwards (horizontally, along each pixel's viewing azimuth, i.e.
   inside its shadow) so that its hidden back, sides and top exist as points; stop the extrusion
   before observed free space and before the fitted walls.
6. For each virtual pose: forward-project observed + imagined points into a
   ``virtual_width`` × ``virtual_height`` z-buffer (default 80 × 60; a 3×3 min-filter closes
   splat holes); disoccluded pixels (no point) are ray-cast analytically against the floor plane
   and the (extent-limited) wall planes, nearest valid hit within ``max_range``. A candidate hit
   that lies in observed free space (in front of the observed depth) is rejected, so the ray
   continues to the next surface. Hits are accumulated on a ``cell`` surface grid (one Gaussian
   per visible cell, so 24 poses do not produce 24 copies); imagined floor stays on the camera's
   side of the fitted walls (``floor_inside_walls``) and within ``max_support_distance`` of
   observed floor.
7. Merge the ensemble: voxel occupancy agreement across samples multiplies the confidence.

Output (``ImaginedScene``): Gaussians in Ŵ at scale 1 (the layout is metric: the pipeline's
median alignment finds s ≈ 1), ``source = SOURCE_IMG``, ``traj_id = request.traj_id``, radius =
half the diagonal of the sample footprint, opacity = confidence. It contains the observed surface
points (thinned to ``reproject_stride``) that are visible from the trajectory's views, the
current view counting as its first view by default (``include_current_view``), with their
observed colours and labels (what FlashWorld would reproduce; the alignment needs the overlap),
and the imagined floor / wall / occluder-back / object-hypothesis primitives (colours drawn from
the observed floor / wall / occluder pixels, labels FLOOR / WALL / the occluder's majority label
/ the target) with confidence below observed ones (``*_confidence``), decaying as
exp(−distance from observed support / ``support_decay``) and multiplied by the ensemble's voxel
agreement. ``info["kind"]`` names the origin of every primitive (``KIND_NAMES``).

Randomness: one numpy Generator seeded with ``request.seed`` only (not ``traj_id``), so the L / R /
U requests of one trigger imagine the same ensemble of worlds (thicknesses, wall extents, draws of
the hypothesis) seen along different paths; the same request gives the same output.

Invariant: no imagined primitive lies in observed free space (between the camera and an observed
depth hit, beyond ``carve_tol_abs + carve_tol_rel · depth``); this includes floor primitives, so
a floor is never imagined over a pit the camera saw into (nor where it looked at the floor plane
within range and got no return: a drop, a hole), and wall columns that observed free
space cuts (doors, openings) are not walled over. Pixels without a depth return are unknown,
not free.
"""

import dataclasses
import math
import time

import cv2
import numpy as np
import scipy.ndimage

from scenes import categories
from systems.gaussians import SOURCE_IMG, make_gaussians
from systems.imagination.world_models.base import ImaginationRequest, ImaginedScene, WorldModelError
from systems.nputil import column_max, column_min

WHAT = "layout: geometric layout prior (floor/wall planes, extruded occluder), not a generative model"

# Radius of a primitive = half the diagonal of its sample spacing (the footprint of one sample
# pixel / cell), so that neighbouring discs tile a surface without holes.
HALF_DIAG = 0.5 * math.sqrt(2.0)
MAX_TRAJECTORY_EXTENT = 25.0  # m, a trajectory pose farther from the camera is a bad request

KIND_REPROJECTED = 0  # an observed surface point, visible from a virtual view
KIND_FLOOR = 1  # imagined floor (ray-cast on the fitted floor plane)
KIND_WALL = 2  # imagined wall (ray-cast on an extended fitted wall plane)
KIND_OCCLUDER = 3  # imagined hidden side of the occluder (extrusion of its front surface)
KIND_HYPOTHESIS = 4  # language-prior object hypothesis behind the occluder
KIND_NAMES = ("reprojected", "floor", "wall", "occluder_back", "hypothesis")

# Typical real-world footprint length, width and height (m) of goal categories, used only to
# size object hypotheses: common furniture dimensions (a dining chair ~0.45 x 0.50 x 0.85 m, a
# double bed ~1.9 x 1.4 m, a domestic cat ~0.46 m long and ~0.25 m tall, ...). Deliberately NOT
# taken from scenes/generator/: the navigator must not learn the generator's rules.
TYPICAL_SIZE = {
    "chair": (0.45, 0.50, 0.85), "bed": (1.90, 1.40, 0.50), "plant": (0.40, 0.40, 0.80),
    "toilet": (0.70, 0.38, 0.75), "tv_monitor": (0.90, 0.25, 0.60), "sofa": (2.00, 0.90, 0.85),
    "cat": (0.46, 0.20, 0.25), "trash_can": (0.30, 0.30, 0.60), "backpack": (0.30, 0.20, 0.45),
}


@dataclasses.dataclass(kw_only=True)
class LayoutConfig:
    """Parameters of the layout prior (all lengths in metres, angles in degrees)."""

    # Virtual-view resolution (px); the source camera's field of view is kept.
    virtual_width: int = 80
    virtual_height: int = 60
    # Subsampling stride of the observed depth used for fitting and carving (640x480 -> 160x120).
    obs_stride: int = 4
    # Stride of the observed points drawn into the virtual views (a multiple of obs_stride;
    # 8 -> 80x60, about one point per virtual pixel).
    reproject_stride: int = 8
    # Observed depth outside [min_range, max_range] is ignored; nothing is imagined beyond
    # max_range from a virtual camera (the D435i-like sensor range).
    min_range: float = 0.2
    max_range: float = 5.0
    # The current view counts as the trajectory's first view (FlashWorld starts from the input
    # image): every observed point at reproject_stride is output, so the alignment's
    # current-view render overlaps the observation fully. False: only points visible from the
    # trajectory's poses.
    include_current_view: bool = True
    # Ensemble members per request (the "superposition"); each draws its own thickness,
    # wall extensions and object hypothesis.
    samples: int = 3
    # Floor: maximum tilt of the fitted floor normal from gravity.
    floor_max_tilt_deg: float = 10.0
    # Floor: histogram bin of the height vote and inlier tolerance of the plane.
    floor_bin: float = 0.02
    floor_inlier_tol: float = 0.04
    # Floor: fewest supporting points for a fitted floor.
    floor_min_points: int = 50
    # Floor: camera height assumed when no floor is seen (the Go2 head camera).
    camera_height_prior: float = 0.45
    # Walls: points used for wall fitting must be at least this high above the floor.
    wall_min_height: float = 1.0
    # Walls: at most this many walls are fitted.
    max_walls: int = 4
    # Walls: fewest inlier points and shortest observed length of a wall.
    wall_min_points: int = 40
    wall_min_length: float = 0.5
    # Walls: inlier distance to the wall plane.
    wall_inlier_tol: float = 0.06
    # Walls: imagined height (the observed top is used when higher).
    wall_height: float = 2.5
    # Walls: each observed end is extended by a length drawn from [min, max] per sample.
    wall_extend_min: float = 0.3
    wall_extend_max: float = 2.0
    # Occluder: ground-grid cell of the clustering, smallest footprint, forward half-cone.
    occluder_cell: float = 0.1
    occluder_min_area: float = 0.1
    occluder_fwd_deg: float = 45.0
    # Occluder: points above this height are not part of an occluder.
    occluder_max_height: float = 2.0
    # Occluder: a cluster lower than this does not hide much (floor clutter, rugs).
    occluder_min_height: float = 0.3
    # Occluder: hidden-side thickness prior, drawn uniformly per sample.
    thickness_min: float = 0.3
    thickness_max: float = 1.0
    # Occluder: step of the backwards extrusion of the silhouette (sides and top).
    extrude_step: float = 0.05
    # Imagined floor only on the camera's side of every fitted wall's (infinite) line: no floor
    # is imagined through the gaps left by the drawn wall extents (or through doors).
    floor_inside_walls: bool = True
    # Imagined floor/wall surface grid cell (one Gaussian per visible cell).
    cell: float = 0.1
    # Imagined floor farther than this from observed floor is not imagined.
    max_support_distance: float = 3.0
    # Confidence decays as exp(-distance from observed support / support_decay).
    support_decay: float = 2.0
    # Observed free space: points this much in front of the observed depth are carved.
    carve_tol_abs: float = 0.05
    carve_tol_rel: float = 0.02
    # Confidence (and opacity) of re-projected observed points and imagined kinds.
    reprojected_confidence: float = 0.8
    floor_confidence: float = 0.5
    wall_confidence: float = 0.4
    occluder_confidence: float = 0.3
    # Object hypotheses from the language prior (target parsed from text_prompt).
    object_hypotheses: bool = True
    # P(hypothesis in a sample) = hypothesis_rate * rel(target, occluder category).
    hypothesis_rate: float = 0.8
    # Confidence of a hypothesis primitive (≤ 0.2 by design), before the agreement factor.
    hypothesis_confidence: float = 0.2
    # rel() used when the occluder's category is unknown (no labels) or not an object.
    unknown_occluder_relevance: float = 0.3
    # Points on the surface of a hypothesis blob.
    hypothesis_points: int = 80
    # Voxel of the ensemble agreement / merge.
    agreement_voxel: float = 0.1
    # Fewest valid observed points (after subsampling) for a request to be usable.
    min_valid_points: int = 50


# ------------------------------------------------------------------------------------------
# Fitted layout (pure data).
# ------------------------------------------------------------------------------------------
@dataclasses.dataclass(kw_only=True)
class FloorPlane:
    up: np.ndarray  # (3,) unit normal in Ŵ, pointing up (away from the floor)
    offset: float  # up · p = offset on the floor (negative: the floor is below the camera)
    inliers: int  # supporting observed points (0 for the prior)
    source: str  # "fit" | "gravity prior (no floor seen)"


@dataclasses.dataclass(kw_only=True)
class Wall:
    n2: np.ndarray  # (2,) unit ground-plane normal, pointing to the camera's side
    rho: float  # n2 · (a, b) = rho on the wall (rho < 0: the camera is on the + side)
    w2: np.ndarray  # (2,) unit direction along the wall
    s_min: float  # observed extent along w2
    s_max: float
    top: float  # height above the floor of the imagined top
    inliers: int


@dataclasses.dataclass(kw_only=True)
class OccluderFit:
    index: np.ndarray  # (M,) indices into the observed point arrays
    label: int  # majority category id of its points, 0 if unknown
    area: float  # m², ground footprint
    distance: float  # m, horizontal distance of its centroid
    heading_deg: float  # azimuth of its centroid from the forward direction


@dataclasses.dataclass(kw_only=True)
class Observation:
    P: np.ndarray  # (Hs, Ws, 3) back-projected points in Ŵ (0 where invalid)
    valid: np.ndarray  # (Hs, Ws) bool, depth within [min_range, max_range]
    depth_carve: np.ndarray  # (Hs, Ws) depth for free-space carving (any finite > 0; 0 = unknown)
    rgb: np.ndarray  # (Hs, Ws, 3) float32 in [0, 1]
    labels: np.ndarray  # (Hs, Ws) int32 (0 when the request has none)
    normals: np.ndarray  # (Hs, Ws, 3) unit normals facing the camera
    normal_ok: np.ndarray  # (Hs, Ws) bool
    K: np.ndarray  # (3, 3) source intrinsics (full resolution)
    stride: int  # subsampling stride of the grid
    PT: np.ndarray  # (3, N) the valid points (grid order), for vectorised maths
    NT: np.ndarray  # (3, N) their normals


# ------------------------------------------------------------------------------------------
# Small helpers.
# ------------------------------------------------------------------------------------------
def _unit(v):
    return v / np.linalg.norm(v)


def _is_rotation(R: np.ndarray, tol: float = 1e-3) -> np.ndarray:
    """(..., 3, 3) -> (...) bool: orthonormal with det +1."""
    RtR = np.einsum("...ji,...jk->...ik", R, R)
    ortho = np.max(np.abs(RtR - np.eye(3)), axis=(-2, -1)) < tol
    return ortho & (np.linalg.det(R) > 0.5)


def check_request(request: ImaginationRequest) -> None:
    """Raises WorldModelError naming every problem of the request (NaN depth pixels are allowed:
    they are invalid pixels)."""
    try:
        problems = request.problems()
    except Exception as e:  # noqa: BLE001 - wrong types / shapes
        raise WorldModelError(f"layout: malformed request: {e}") from None
    if not problems:
        if not _is_rotation(request.X_WC[:3, :3]):
            problems.append("X_WC rotation is not a rotation matrix (gravity direction unknown)")
        bad = np.flatnonzero(~_is_rotation(request.X_WhatC[:, :3, :3])
                             | np.any(np.abs(request.X_WhatC[:, 3] - [0, 0, 0, 1]) > 1e-6, axis=1))
        if bad.size:
            problems.append(f"trajectory poses {bad[:5].tolist()}{'...' if bad.size > 5 else ''} "
                            "are not rigid transforms (zero / degenerate rotation)")
        far = np.linalg.norm(request.X_WhatC[:, :3, 3], axis=1)
        if far.size and far.max() > MAX_TRAJECTORY_EXTENT:
            problems.append(f"trajectory pose {int(far.argmax())} is {far.max():.1f} m from the camera "
                            f"(> {MAX_TRAJECTORY_EXTENT} m: wrong units or frame?)")
    if problems:
        raise WorldModelError("layout: bad request: " + "; ".join(problems))


def observe(request: ImaginationRequest, cfg: LayoutConfig) -> Observation:
    """Back-projects the subsampled depth into Ŵ and estimates per-point normals."""
    s = int(cfg.obs_stride)
    o = s // 2
    d = np.asarray(request.depth)[o::s, o::s].astype(np.float64)
    with np.errstate(invalid="ignore"):
        finite = np.isfinite(d) & (d > 0)
        depth_carve = np.where(finite, d, 0.0)
        valid = finite & (depth_carve >= cfg.min_range) & (depth_carve <= cfg.max_range)
    d = np.where(valid, depth_carve, 0.0)
    Hs, Ws = d.shape
    K = np.asarray(request.K, np.float64)
    u = np.arange(Ws) * s + o + 0.5
    v = np.arange(Hs) * s + o + 0.5
    P3 = np.empty((3, Hs, Ws))
    P3[0] = d * ((u[None, :] - K[0, 2]) / K[0, 0])
    P3[1] = d * ((v[:, None] - K[1, 2]) / K[1, 1])
    P3[2] = d
    rgb = np.asarray(request.rgb)[o::s, o::s, :3].astype(np.float32) / 255.0
    labels = (np.zeros((Hs, Ws), np.int32) if request.labels is None
              else np.asarray(request.labels, np.int32)[o::s, o::s])
    N3, ok = _grid_normals(P3, valid)
    return Observation(P=np.moveaxis(P3, 0, -1), valid=valid, depth_carve=depth_carve, rgb=rgb,
                       labels=labels, normals=np.moveaxis(N3, 0, -1), normal_ok=ok, K=K, stride=s,
                       PT=P3[:, valid], NT=N3[:, valid])


def _grid_normals(P3: np.ndarray, valid: np.ndarray, jump_rel: float = 0.15):
    """Central-difference normals (3, Hs, Ws) on the point grid, facing the camera; ok = False
    at the border and at depth discontinuities."""
    _, Hs, Ws = P3.shape
    n = np.zeros_like(P3)
    ok = np.zeros(valid.shape, bool)
    if Hs < 3 or Ws < 3:
        return n, ok
    z = P3[2, 1:-1, 1:-1]
    good = (valid[1:-1, 1:-1] & valid[1:-1, :-2] & valid[1:-1, 2:] & valid[:-2, 1:-1]
            & valid[2:, 1:-1])
    lim = jump_rel * z
    for q in (P3[2, 1:-1, :-2], P3[2, 1:-1, 2:], P3[2, :-2, 1:-1], P3[2, 2:, 1:-1]):
        good &= np.abs(q - z) < lim
    ax, ay, az = P3[:, 1:-1, 2:] - P3[:, 1:-1, :-2]
    bx, by, bz = P3[:, 2:, 1:-1] - P3[:, :-2, 1:-1]
    nx, ny, nz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
    norm = np.sqrt(nx * nx + ny * ny + nz * nz)
    good &= norm > 1e-12
    # Unit length, facing the camera (n · p < 0).
    sgn = np.where(nx * P3[0, 1:-1, 1:-1] + ny * P3[1, 1:-1, 1:-1] + nz * z > 0, -1.0, 1.0)
    scale = sgn / np.where(norm > 0, norm, 1.0)
    n[0, 1:-1, 1:-1] = nx * scale
    n[1, 1:-1, 1:-1] = ny * scale
    n[2, 1:-1, 1:-1] = nz * scale
    ok[1:-1, 1:-1] = good
    return n, ok


def fit_floor(obs: Observation, up_gravity: np.ndarray, cfg: LayoutConfig) -> FloorPlane:
    """Gravity-constrained floor plane (height vote + least-squares refinement)."""
    P = obs.PT.T
    h = up_gravity @ obs.PT
    cos_tilt = math.cos(math.radians(cfg.floor_max_tilt_deg))
    vert = (up_gravity @ obs.NT) > cos_tilt
    below = h < -0.1  # the camera is above the floor
    cand = below & vert & obs.normal_ok[obs.valid]
    if np.count_nonzero(cand) < cfg.floor_min_points:
        cand = below  # no usable normals (noisy depth): vote with all low points
    if np.count_nonzero(cand) >= cfg.floor_min_points:
        hc = h[cand]
        lo = hc.min()
        nb = int((hc.max() - lo) / cfg.floor_bin) + 1
        hist = np.bincount(((hc - lo) / cfg.floor_bin).astype(int), minlength=nb).astype(float)
        hist = np.convolve(hist, [1.0, 2.0, 1.0], mode="same")
        h0 = lo + (np.argmax(hist) + 0.5) * cfg.floor_bin
        inl = np.abs(h - h0) < cfg.floor_inlier_tol
        if np.count_nonzero(inl & cand) >= cfg.floor_min_points:
            inl &= cand  # horizontal points only: wall and furniture bottoms would tilt the fit
            Q = P[inl]
            m = Q.mean(axis=0)
            _, _, Vt = np.linalg.svd(Q - m, full_matrices=False)
            n = Vt[2] * np.sign(Vt[2] @ up_gravity)
            if n @ up_gravity > cos_tilt:  # a horizontal plane, not a strip of a wall
                up = n
                off = float(np.median(Q @ up))
                inliers = int(np.count_nonzero(np.abs(up @ obs.PT - off) < cfg.floor_inlier_tol))
                return FloorPlane(up=up, offset=off, inliers=inliers, source="fit")
    return FloorPlane(up=up_gravity.copy(), offset=-cfg.camera_height_prior, inliers=0,
                      source="gravity prior (no floor seen)")


def ground_basis(up: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(e1 forward, e2 left) spanning the floor plane; (e1, e2, up) is right-handed."""
    f = np.array([0.0, 0.0, 1.0]) - up[2] * up
    if np.linalg.norm(f) < 1e-3:  # looking straight down: forward := image up
        f = np.array([0.0, -1.0, 0.0]) - up[1] * up
    e1 = _unit(f)
    return e1, np.cross(up, e1)


def fit_walls(ab: np.ndarray, hh: np.ndarray, n_ab: np.ndarray, n_up: np.ndarray,
              normal_ok: np.ndarray, cfg: LayoutConfig) -> list[Wall]:
    """Vertical wall planes by a 2D Hough vote on tall points with horizontal normals.

    ab: (N, 2) ground coordinates; hh: (N,) height above floor; n_ab: (N, 2) ground components of
    the normals; n_up: (N,) vertical component; normal_ok: (N,) bool.
    """
    cand = normal_ok & (np.abs(n_up) < 0.3) & (hh > cfg.wall_min_height) & (hh < cfg.wall_height + 0.5)
    walls: list[Wall] = []
    if np.count_nonzero(cand) < cfg.wall_min_points:
        return walls
    idx = np.flatnonzero(cand)
    xy = ab[idx]
    th = np.mod(np.arctan2(n_ab[idx, 1], n_ab[idx, 0]), np.pi)
    remaining = np.ones(idx.size, bool)
    nbins = 36
    for _ in range(2 * cfg.max_walls):
        if len(walls) >= cfg.max_walls or np.count_nonzero(remaining) < cfg.wall_min_points:
            break
        hist = np.bincount((th[remaining] / np.pi * nbins).astype(int) % nbins, minlength=nbins)
        hist = hist + 0.5 * (np.roll(hist, 1) + np.roll(hist, -1))
        t0 = (np.argmax(hist) + 0.5) * np.pi / nbins
        dth = np.abs(np.angle(np.exp(2j * (th - t0)))) / 2
        sel = remaining & (dth < math.radians(12))
        d2 = np.array([math.cos(t0), math.sin(t0)])
        rho = xy @ d2
        rs = rho[sel]
        if rs.size < cfg.wall_min_points:
            remaining &= ~sel
            continue
        lo = rs.min()
        rh = np.bincount(((rs - lo) / 0.05).astype(int)).astype(float)
        rh = np.convolve(rh, [1.0, 1.0, 1.0], mode="same")
        r0 = lo + (np.argmax(rh) + 0.5) * 0.05
        inl = sel & (np.abs(rho - r0) < cfg.wall_inlier_tol * 1.5)
        if np.count_nonzero(inl) < cfg.wall_min_points:
            remaining &= ~sel
            continue
        Q = xy[inl]
        m = Q.mean(axis=0)
        _, _, Vt = np.linalg.svd(Q - m, full_matrices=False)
        w2 = Vt[0]
        n2 = np.array([-w2[1], w2[0]])
        rho_w = float(n2 @ m)
        if rho_w > 0:
            n2, rho_w = -n2, -rho_w
        inl = remaining & (np.abs(xy @ n2 - rho_w) < cfg.wall_inlier_tol) & (dth < math.radians(20))
        s = xy[inl] @ w2
        if s.size < cfg.wall_min_points:
            remaining &= ~sel
            continue
        s_min, s_max = np.percentile(s, [1, 99])
        remaining &= ~inl
        if s_max - s_min < cfg.wall_min_length:
            continue
        walls.append(Wall(n2=n2, rho=rho_w, w2=w2, s_min=float(s_min), s_max=float(s_max),
                          top=float(max(cfg.wall_height, np.max(hh[idx[inl]]))),
                          inliers=int(s.size)))
    return walls


def select_occluder(ab: np.ndarray, hh: np.ndarray, labels: np.ndarray, cand: np.ndarray,
                    cfg: LayoutConfig) -> OccluderFit | None:
    """Paper App. B ranking of ground-grid clusters: normalised area + (1 − distance) + heading."""
    idx = np.flatnonzero(cand)
    if idx.size < 10:
        return None
    c = cfg.occluder_cell
    ij = np.floor(ab[idx] / c).astype(np.int64)
    ij -= column_min(ij)
    shape = tuple(column_max(ij) + 1)
    flat = ij[:, 0] * shape[1] + ij[:, 1]
    counts = np.bincount(flat, minlength=shape[0] * shape[1]).reshape(shape)
    occ = counts >= 2
    comp, ncomp = scipy.ndimage.label(occ, structure=np.ones((3, 3)))
    if ncomp == 0:
        return None
    pc = comp.reshape(-1)[flat]  # component of each point (0 = sparse cell)
    area = np.bincount(comp.reshape(-1), minlength=ncomp + 1)[1:] * c * c
    npts = np.bincount(pc, minlength=ncomp + 1)[1:]
    sa = np.bincount(pc, weights=ab[idx, 0], minlength=ncomp + 1)[1:]
    sb = np.bincount(pc, weights=ab[idx, 1], minlength=ncomp + 1)[1:]
    with np.errstate(invalid="ignore", divide="ignore"):
        ca, cb = sa / npts, sb / npts
    dist = np.hypot(ca, cb)
    head = np.arctan2(cb, ca)
    top = np.zeros(ncomp + 1)
    np.maximum.at(top, pc, hh[idx])
    ok = ((npts > 0) & (area >= cfg.occluder_min_area) & (top[1:] >= cfg.occluder_min_height)
          & (np.abs(head) <= math.radians(cfg.occluder_fwd_deg)))
    if not np.any(ok):
        return None
    A = area / area[ok].max()
    D = dist / dist[ok].max()
    score = np.where(ok, A + (1 - D) + np.maximum(0.0, np.cos(head)), -np.inf)
    k = int(np.argmax(score))
    members = idx[pc == k + 1]
    lab = labels[members]
    lab = lab[(lab > 0) & (lab != categories.FLOOR) & (lab != categories.WALL)]
    if lab.size:
        vals, cnt = np.unique(lab, return_counts=True)
        label = int(vals[np.argmax(cnt)])
    else:
        label = 0
    return OccluderFit(index=members, label=label, area=float(area[k]), distance=float(dist[k]),
                    heading_deg=float(np.degrees(head[k])))


def carved(X: np.ndarray, obs: Observation, cfg: LayoutConfig) -> np.ndarray:
    """(M, 3) points in Ŵ -> (M,) bool: inside OBSERVED free space (in front of the observed
    depth at their source pixel, beyond the tolerance). Out-of-view / unknown-depth: False."""
    return _carved_T(np.asarray(X, float).reshape(-1, 3).T, obs, cfg)


def _source_pixel(XT: np.ndarray, obs: Observation):
    """(3, M) points in Ŵ -> (in view of the source camera, row, col) on the observation grid."""
    K, s = obs.K, obs.stride
    z = XT[2]
    front = z > 1e-3
    zs = np.where(front, z, 1.0)
    u = np.floor((K[0, 0] * XT[0] / zs + K[0, 2]) / s)
    v = np.floor((K[1, 1] * XT[1] / zs + K[1, 2]) / s)
    inside = front & (u >= 0) & (v >= 0) & (u < obs.valid.shape[1]) & (v < obs.valid.shape[0])
    return inside, np.where(inside, v, 0).astype(np.intp), np.where(inside, u, 0).astype(np.intp)


def _carved_T(XT: np.ndarray, obs: Observation, cfg: LayoutConfig) -> np.ndarray:
    """carved() on a (3, M) array."""
    inside, vi, ui = _source_pixel(XT, obs)
    D = obs.depth_carve[vi, ui]
    return inside & (XT[2] < D * (1.0 - cfg.carve_tol_rel) - cfg.carve_tol_abs)


def _fibonacci_sphere(n: int) -> np.ndarray:
    k = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * k / n)
    th = np.pi * (1 + 5 ** 0.5) * k
    return np.stack([np.cos(th) * np.sin(phi), np.sin(th) * np.sin(phi), np.cos(phi)], -1)


def _target_of(text: str) -> tuple[int, str] | None:
    if not text or not text.strip():
        return None
    from systems.decision.instruction import InstructionError, parse_instruction
    try:
        task = parse_instruction(None, text)
    except (InstructionError, KeyError, ValueError):
        return None
    return task.target_id, task.target_name


# ------------------------------------------------------------------------------------------
# The backend.
# ------------------------------------------------------------------------------------------
@dataclasses.dataclass(kw_only=True)
class _Sample:
    points: np.ndarray  # (M, 3) rasterised imagined points (occluder back, hypothesis)
    colors: np.ndarray  # (M, 3)
    labels: np.ndarray  # (M,)
    conf: np.ndarray  # (M,)
    radii: np.ndarray  # (M,)
    kind: np.ndarray  # (M,)
    wall_ext: np.ndarray  # (J, 2) extension of each wall at s_min / s_max
    thickness: float
    hypothesis: bool


def imagine_layout(request: ImaginationRequest, cfg: LayoutConfig, prior=None) -> ImaginedScene:
    """Pure function behind LayoutWorldModel.imagine (see the module docstring)."""
    t_start = time.perf_counter()
    check_request(request)
    timings = {}
    rng = np.random.default_rng(int(request.seed))
    S = max(1, int(cfg.samples))

    # ---- observation, floor, walls -------------------------------------------------------
    obs = observe(request, cfg)
    vmask = obs.valid
    if np.count_nonzero(vmask) < cfg.min_valid_points:
        raise WorldModelError(f"layout: only {np.count_nonzero(vmask)} valid depth points in "
                              f"[{cfg.min_range}, {cfg.max_range}] m (need {cfg.min_valid_points})")
    up_g = _unit(np.asarray(request.X_WC, float)[2, :3])  # gravity only: up in C = R_WC^T e_z
    floor = fit_floor(obs, up_g, cfg)
    up = floor.up
    e1, e2 = ground_basis(up)
    B = np.stack([e1, e2], axis=1)  # (3, 2)

    P = obs.PT.T  # (N, 3)
    col = obs.rgb[vmask]
    lab = obs.labels[vmask]
    nok = obs.normal_ok[vmask]
    depth_o = obs.PT[2]
    ab = (B.T @ obs.PT).T
    hh = up @ obs.PT - floor.offset
    is_floor = np.abs(hh) < cfg.floor_inlier_tol if floor.source == "fit" else np.zeros(len(P), bool)
    walls = fit_walls(ab, hh, (B.T @ obs.NT).T, up @ obs.NT, nok, cfg)
    J = len(walls)
    is_wall = np.zeros(len(P), bool)
    wall_of = np.full(len(P), -1)
    for j, w in enumerate(walls):
        s = ab @ w.w2
        m = ((np.abs(ab @ w.n2 - w.rho) < cfg.wall_inlier_tol) & (s > w.s_min - 0.2)
             & (s < w.s_max + 0.2) & (hh > 0.5 * cfg.floor_inlier_tol) & ~is_wall)
        is_wall |= m
        wall_of[m] = j
    timings["fit_s"] = time.perf_counter() - t_start

    # ---- occluder and its extrusion limits -------------------------------------------
    t0 = time.perf_counter()
    occ_cand = ~is_floor & ~is_wall & (hh > 0.05) & (hh < cfg.occluder_max_height)
    occluder = select_occluder(ab, hh, lab, occ_cand, cfg)
    step = cfg.extrude_step
    nsteps = max(1, int(math.ceil(cfg.thickness_max / step)))
    tj = step * np.arange(1, nsteps + 1)
    if occluder is not None:
        # Thin the front surface to about one point per extrusion step (the virtual views are
        # coarser than the observation), on a regular sub-grid of the image so that the
        # silhouette stays connected.
        grid_idx = np.flatnonzero(vmask.reshape(-1))[occluder.index]
        spacing = np.median(depth_o[occluder.index]) * obs.stride / obs.K[0, 0]
        sub = max(1, int(round(step / max(spacing, 1e-6))))
        rows, cols = np.divmod(grid_idx, vmask.shape[1])
        keep = (rows % sub == 0) & (cols % sub == 0)
        if np.count_nonzero(keep) < 10:
            keep[:] = True
            sub = 1
        occ_img = np.zeros(vmask.shape, bool)
        occ_img.reshape(-1)[grid_idx] = True
        F = occluder.index[keep]
        Pf = P[F]
        rh = Pf - np.outer(Pf @ up, up)
        rh /= np.maximum(np.linalg.norm(rh, axis=1, keepdims=True), 1e-9)
        # Sweep every front point through all steps; the limit is the last step before observed
        # free space, a wall plane (minus a margin) or the range limit.
        X = Pf[:, None, :] + tj[None, :, None] * rh[:, None, :]  # (M, T, 3)
        bad = carved(X.reshape(-1, 3), obs, cfg).reshape(X.shape[:2])
        bad |= X[..., 2] > cfg.max_range + cfg.thickness_max
        Xab = X @ B
        for w in walls:
            dist = Xab @ w.n2 - w.rho  # > 0 on the camera side
            sw = Xab @ w.w2
            bad |= (dist < 0.05) & (sw > w.s_min - cfg.wall_extend_max) & (sw < w.s_max + cfg.wall_extend_max)
        first_bad = np.where(bad.any(axis=1), bad.argmax(axis=1), nsteps)
        t_lim = step * first_bad  # (M,) metres of free extrusion
        # Silhouette of the (thinned) occluder mask: its sides and top get swept.
        ms = np.zeros((-(-vmask.shape[0] // sub), -(-vmask.shape[1] // sub)), np.uint8)
        ms[rows[keep] // sub, cols[keep] // sub] = 1
        inner = cv2.erode(ms, np.ones((3, 3), np.uint8), borderType=cv2.BORDER_CONSTANT,
                          borderValue=0)
        is_edge = (ms > inner)[rows[keep] // sub, cols[keep] // sub]
        front_spacing = depth_o[F] * obs.stride * sub / obs.K[0, 0]
        occ_label = occluder.label
    timings["occluder_s"] = time.perf_counter() - t0

    # ---- object hypothesis prior ----------------------------------------------------------
    hyp = None
    if cfg.object_hypotheses and occluder is not None:
        target = _target_of(request.text_prompt)
        if target is not None and target[0] != occluder.label:
            tid, tname = target
            rel = cfg.unknown_occluder_relevance
            try:
                is_object = categories.by_id(occluder.label).kind == "object"
            except KeyError:  # a label id outside the category table
                is_object = False
            if prior is not None and is_object:
                try:
                    rel = float(prior.relevance(tname, occluder.label))
                except Exception:  # noqa: BLE001 - a prior without this pair
                    rel = cfg.unknown_occluder_relevance
            hyp = dict(target_id=tid, target=tname, rel=rel,
                       p=float(min(1.0, cfg.hypothesis_rate * rel)),
                       size=TYPICAL_SIZE.get(tname, (0.4, 0.4, 0.4)),
                       color=np.asarray(categories.by_id(tid).color, np.float32))

    # ---- ensemble members: thickness, wall extensions, hypothesis -------------------------
    samples: list[_Sample] = []
    for _ in range(S):
        T = float(rng.uniform(cfg.thickness_min, cfg.thickness_max))
        ext = rng.uniform(cfg.wall_extend_min, cfg.wall_extend_max, size=(J, 2))
        pts, cols, labs, confs, rads, kinds = [], [], [], [], [], []
        placed = False
        if occluder is not None:
            Te = np.minimum(T, t_lim)
            back = Te > 0
            pts.append(Pf[back] + Te[back, None] * rh[back])
            cols.append(col[F][back])
            confs.append(cfg.occluder_confidence * np.exp(-Te[back] / cfg.support_decay))
            rads.append(HALF_DIAG * np.maximum(front_spacing[back], step))
            # Sides / hidden top: the silhouette swept through every step up to the thickness.
            e = np.flatnonzero(is_edge)
            keep = tj[None, :] <= Te[e, None]  # (E, T)
            ei, ti = np.nonzero(keep)
            pts.append(Pf[e[ei]] + tj[ti, None] * rh[e[ei]])
            cols.append(col[F][e[ei]])
            confs.append(cfg.occluder_confidence * np.exp(-tj[ti] / cfg.support_decay))
            rads.append(HALF_DIAG * np.maximum(front_spacing[e[ei]], step))
            n_occ = sum(len(p) for p in pts)
            labs.append(np.full(n_occ, occ_label, np.int32))
            kinds.append(np.full(n_occ, KIND_OCCLUDER, np.int8))
            draw = rng.random()
            cand_i = rng.integers(0, len(F), size=8)
            if hyp is not None and draw < hyp["p"]:
                blob = _place_hypothesis(Pf[cand_i], rh[cand_i], T, hyp["size"], up, floor, B,
                                         walls, obs, occ_img, cfg, rng)
                if blob is not None:
                    placed = True
                    pts.append(blob)
                    cols.append(np.broadcast_to(hyp["color"], blob.shape).astype(np.float32))
                    labs.append(np.full(len(blob), hyp["target_id"], np.int32))
                    confs.append(np.full(len(blob), min(cfg.hypothesis_confidence, 0.2)))
                    rads.append(np.full(len(blob), 0.25 * min(hyp["size"])))
                    kinds.append(np.full(len(blob), KIND_HYPOTHESIS, np.int8))
        if pts:
            samples.append(_Sample(points=np.concatenate(pts), colors=np.concatenate(cols),
                                   labels=np.concatenate(labs), conf=np.concatenate(confs),
                                   radii=np.concatenate(rads), kind=np.concatenate(kinds),
                                   wall_ext=ext, thickness=T, hypothesis=placed))
        else:
            samples.append(_Sample(points=np.zeros((0, 3)), colors=np.zeros((0, 3), np.float32),
                                   labels=np.zeros(0, np.int32), conf=np.zeros(0),
                                   radii=np.zeros(0), kind=np.zeros(0, np.int8), wall_ext=ext,
                                   thickness=T, hypothesis=False))

    # ---- surface grids for the imagined floor and walls ---------------------------------
    t0 = time.perf_counter()
    c = cfg.cell
    traj_ab = request.X_WhatC[:, :3, 3] @ B
    reach = cfg.max_range
    amin = np.minimum(traj_ab.min(axis=0), 0.0) - reach
    amax = np.maximum(traj_ab.max(axis=0), 0.0) + reach
    Ga, Gb = (np.ceil((amax - amin) / c).astype(int) + 1)
    nf = Ga * Gb
    f_obs = np.zeros((Ga, Gb), bool)
    fi = np.floor((ab[is_floor] - amin) / c).astype(int)
    f_obs[fi[:, 0], fi[:, 1]] = True
    f_support = (scipy.ndimage.distance_transform_edt(~f_obs) * c if f_obs.any()
                 else np.full((Ga, Gb), 0.5 * cfg.max_support_distance))
    f_allowed = ~f_obs & (f_support <= cfg.max_support_distance)
    ga, gb = np.meshgrid(amin[0] + (np.arange(Ga) + 0.5) * c, amin[1] + (np.arange(Gb) + 0.5) * c,
                         indexing="ij")
    if cfg.floor_inside_walls:  # the room is on the camera's side of every fitted wall
        for w in walls:
            f_allowed &= ga * w.n2[0] + gb * w.n2[1] - w.rho > -0.5 * c
    f_allowed = f_allowed.reshape(-1)
    cell_pos = [(ga.reshape(-1, 1) * e1 + gb.reshape(-1, 1) * e2 + floor.offset * up)]
    cell_conf = [cfg.floor_confidence * np.exp(-f_support.reshape(-1) / cfg.support_decay)]
    cell_allowed = [f_allowed]  # may be emitted as imagined (not observed, not too far)
    cell_solid = [np.ones(nf, bool)]  # stops a ray
    cell_label = [np.full(nf, categories.FLOOR, np.int32)]
    cell_kind = [np.full(nf, KIND_FLOOR, np.int8)]
    floor_palette = col[is_floor] if np.any(is_floor) else np.asarray(
        [categories.by_id(categories.FLOOR).color], np.float32)
    cell_palette = [np.zeros(nf, np.int8)]
    palettes = [floor_palette]
    wall_grid = []  # (cell offset, s0, Ns, Nh, n3, w3) per wall
    off = nf
    for j, w in enumerate(walls):
        s0 = w.s_min - cfg.wall_extend_max
        Ns = int(math.ceil((w.s_max - w.s_min + 2 * cfg.wall_extend_max) / c)) + 1
        Nh = int(math.ceil(w.top / c))
        wo = np.zeros((Ns, Nh), bool)
        m = wall_of == j
        si = np.clip(((ab[m] @ w.w2 - s0) / c).astype(int), 0, Ns - 1)
        hi = np.clip((hh[m] / c).astype(int), 0, Nh - 1)
        wo[si, hi] = True
        sup = (scipy.ndimage.distance_transform_edt(~wo) * c if wo.any()
               else np.full((Ns, Nh), cfg.max_support_distance))
        sc, hc = np.meshgrid(s0 + (np.arange(Ns) + 0.5) * c, (np.arange(Nh) + 0.5) * c, indexing="ij")
        n3 = w.n2[0] * e1 + w.n2[1] * e2
        w3 = w.w2[0] * e1 + w.w2[1] * e2
        pos = w.rho * n3 + sc.reshape(-1, 1) * w3 + (hc.reshape(-1, 1) + floor.offset) * up
        # A wall stands on the floor: a column that observed free space cuts anywhere (a door,
        # an opening) is no wall at all, so rays pass through it.
        open_col = carved(pos, obs, cfg).reshape(Ns, Nh).any(axis=1) & ~wo.any(axis=1)
        cell_pos.append(pos)
        cell_conf.append(cfg.wall_confidence * np.exp(-sup.reshape(-1) / cfg.support_decay))
        cell_allowed.append(~wo.reshape(-1) & np.repeat(~open_col, Nh))
        cell_solid.append(np.repeat(~open_col, Nh))
        cell_label.append(np.full(Ns * Nh, categories.WALL, np.int32))
        cell_kind.append(np.full(Ns * Nh, KIND_WALL, np.int8))
        palettes.append(col[m] if np.any(m) else np.asarray(
            [categories.by_id(categories.WALL).color], np.float32))
        cell_palette.append(np.full(Ns * Nh, len(palettes) - 1, np.int8))
        wall_grid.append((off, s0, Ns, Nh, n3, w3))
        off += Ns * Nh
    ncell = off
    cell_allowed = np.concatenate(cell_allowed)
    cell_solid = np.concatenate(cell_solid)
    seen_f = np.zeros(S * ncell, bool)
    seen_depth_f = np.full(S * ncell, np.inf)
    # Plane table for the batched ray cast: normal, offset, in-plane axes and surface grids.
    plane_n = np.stack([up] + [g[4] for g in wall_grid])  # (1 + J, 3)
    plane_off = np.array([floor.offset] + [w.rho for w in walls])
    plane_a = np.stack([e1] + [g[5] for g in wall_grid])  # floor: e1; wall: along-wall w3
    grid_a0 = np.array([amin[0]] + [g[1] for g in wall_grid])
    grid_b0 = np.array([amin[1]] + [0.0] * J)
    grid_na = np.array([Ga] + [g[2] for g in wall_grid])
    grid_nb = np.array([Gb] + [g[3] for g in wall_grid])
    grid_off = np.array([0] + [g[0] for g in wall_grid])
    wall_top = np.array([w.top for w in walls])
    wall_smin = np.array([w.s_min for w in walls])
    wall_smax = np.array([w.s_max for w in walls])
    ext_all = np.stack([sm.wall_ext for sm in samples])  # (S, J, 2)
    timings["grids_s"] = time.perf_counter() - t0

    # ---- virtual views ------------------------------------------------------------------
    t0 = time.perf_counter()
    Hv, Wv = int(cfg.virtual_height), int(cfg.virtual_width)
    H0, W0 = request.depth.shape
    Kv = obs.K.copy()
    Kv[0] *= Wv / W0
    Kv[1] *= Hv / H0
    uu, vv = np.meshgrid(np.arange(Wv) + 0.5, np.arange(Hv) + 0.5)
    rays_v = np.stack([(uu - Kv[0, 2]) / Kv[0, 0], (vv - Kv[1, 2]) / Kv[1, 1], np.ones_like(uu)],
                      -1).reshape(-1, 3)
    HW = Hv * Wv
    rays_vT = np.ascontiguousarray(rays_v.T)  # (3, HW)
    # Observed points drawn into the virtual views: the observation thinned to reproject_stride.
    rs = max(1, int(cfg.reproject_stride) // obs.stride)
    gi = np.flatnonzero(vmask.reshape(-1))
    grow, gcol = np.divmod(gi, vmask.shape[1])
    obs_draw = np.flatnonzero((grow % rs == rs // 2) & (gcol % rs == rs // 2))
    n_obs = len(obs_draw)
    sizes = [len(sm.points) for sm in samples]
    allPT = np.ascontiguousarray(np.concatenate([P[obs_draw]] + [sm.points for sm in samples]).T)
    layer = np.concatenate([np.zeros(n_obs, np.int64)]
                           + [np.full(n, s + 1, np.int64) for s, n in enumerate(sizes)])
    layer_off = layer * HW
    vis = np.zeros(allPT.shape[1], bool)
    tol_abs, tol_rel = 0.03, 0.02
    kernel = np.ones((3, 3), np.uint8)
    stack = np.full((S, Hv + 1, Wv), np.inf, np.float32)
    near = 0.05
    zfar = cfg.max_range + cfg.thickness_max
    up_off = floor.offset
    for k in range(len(request.X_WhatC)):
        R = request.X_WhatC[k, :3, :3]
        p = request.X_WhatC[k, :3, 3]
        Q = R.T @ allPT
        Q -= (R.T @ p)[:, None]  # Ŵ -> virtual camera
        z = Q[2]
        inside = (z > near) & (z < zfar)
        ii = np.flatnonzero(inside)
        zi = z[ii]
        u = np.floor(Kv[0, 0] * Q[0, ii] / zi + Kv[0, 2])
        v = np.floor(Kv[1, 1] * Q[1, ii] / zi + Kv[1, 2])
        inimg = (u >= 0) & (v >= 0) & (u < Wv) & (v < Hv)
        ii, zi, u, v = ii[inimg], zi[inimg], u[inimg], v[inimg]
        pix = (v * Wv + u).astype(np.int64)
        zb = np.full((S + 1) * HW, np.inf)
        np.minimum.at(zb, layer_off[ii] + pix, zi)
        zb = zb.reshape(S + 1, HW)
        zc = np.minimum(zb[0][None, :], zb[1:])  # (S, HW) combined per sample
        # Visibility of points (within tolerance of the nearest depth at their pixel); an observed
        # point counts if any sample sees it.
        li = layer[ii]
        ref = np.where(li == 0, zc.max(axis=0)[pix], zc[np.maximum(li - 1, 0), pix])
        vis[ii[zi <= ref * (1 + tol_rel) + tol_abs]] = True
        # Disoccluded pixels: nothing (observed or imagined) after a 3x3 min-filter closing.
        # (One filter call over the samples stacked with an empty separator row between them.)
        stack[:, :Hv] = zc.reshape(S, Hv, Wv)
        closed = cv2.erode(stack.reshape(S * (Hv + 1), Wv), kernel, borderType=cv2.BORDER_CONSTANT,
                           borderValue=np.inf)
        empty = np.isinf(closed.reshape(S, Hv + 1, Wv)[:, :Hv].reshape(S, HW))
        any_empty = np.flatnonzero(empty.any(axis=0))
        if not any_empty.size:
            continue
        d = R @ rays_vT[:, any_empty]  # (3, E) ray directions in Ŵ (virtual z = 1: t = depth)
        # All planes at once: row 0 the floor, rows 1..J the walls.
        den = plane_n @ d  # (1 + J, E)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (plane_off - plane_n @ p)[:, None] / den
        ok = (np.abs(den) > 1e-9) & (t > near) & (t <= cfg.max_range)
        ok[0] &= den[0] < 0  # the floor is seen from above only
        t = np.where(ok, t, 0.0)
        X = p[:, None, None] + t[None] * d[:, None, :]  # (3, 1 + J, E)
        h = np.tensordot(up, X, 1) - up_off  # height above the floor
        a_ = np.einsum("jk,kje->je", plane_a, X)  # floor -> e1 coordinate, wall j -> along-wall s
        b_ = np.concatenate([(e2 @ X[:, 0])[None], h[1:]])  # floor -> e2 coordinate, walls -> h
        ok[1:] &= (h[1:] >= 0) & (h[1:] < wall_top[:, None])
        ok &= ~_carved_T(X.reshape(3, -1), obs, cfg).reshape(ok.shape)
        # A floor point the camera looked at, within range, without a depth return: the floor is
        # missing there (a drop, a hole); never pave it over.
        fin, fv, fu = _source_pixel(X[:, 0], obs)
        ok[0] &= ~(fin & (obs.depth_carve[fv, fu] <= 0) & (X[2, 0] <= cfg.max_range))
        ia = np.floor((a_ - grid_a0[:, None]) / c)
        ib = np.floor((b_ - grid_b0[:, None]) / c)
        ok[0] &= (ia[0] >= 0) & (ib[0] >= 0) & (ia[0] < Ga) & (ib[0] < Gb)
        ia = np.clip(ia, 0, grid_na[:, None] - 1)
        ib = np.clip(ib, 0, grid_nb[:, None] - 1)
        cell_id = (grid_off[:, None] + ia * grid_nb[:, None] + ib).astype(np.int64)
        ok &= cell_solid[cell_id]
        tt = np.where(ok, t, np.inf)
        # Per sample: the walls' drawn extents, the nearest valid hit, only at empty pixels.
        if walls:
            sw = a_[1:]
            inside_ext = ((sw[None] >= (wall_smin[:, None] - ext_all[:, :, 0, None]))
                          & (sw[None] <= (wall_smax[:, None] + ext_all[:, :, 1, None])))
            ts = np.concatenate([np.broadcast_to(tt[:1], (S, 1, tt.shape[1])),
                                 np.where(inside_ext, tt[None, 1:], np.inf)], axis=1)  # (S, 1+J, E)
            best = np.argmin(ts, axis=1)  # (S, E)
            tb = np.min(ts, axis=1)
        else:
            best = np.zeros((S, tt.shape[1]), np.intp)
            tb = np.broadcast_to(tt[0], (S, tt.shape[1]))
        si, ei = np.nonzero(empty[:, any_empty] & (tb < np.inf))
        flat = si * ncell + cell_id[best[si, ei], ei]
        seen_f[flat] = True
        np.minimum.at(seen_depth_f, flat, tb[si, ei])
    seen = seen_f.reshape(S, ncell) & cell_allowed[None, :]
    seen_depth = seen_depth_f.reshape(S, ncell)
    timings["views_s"] = time.perf_counter() - t0

    # ---- assemble -------------------------------------------------------------------------
    t0 = time.perf_counter()
    cell_pos = np.concatenate(cell_pos)
    # The emitted position is the cell centre, not the ray hit: check the invariants on it.
    any_seen = np.flatnonzero(seen.any(axis=0))
    cT = cell_pos[any_seen].T
    bad = _carved_T(cT, obs, cfg)
    fin, fv, fu = _source_pixel(cT, obs)
    bad |= (any_seen < nf) & fin & (obs.depth_carve[fv, fu] <= 0) & (cT[2] <= cfg.max_range)
    seen[:, any_seen[bad]] = False

    cell_conf = np.concatenate(cell_conf)
    cell_label = np.concatenate(cell_label)
    cell_kind = np.concatenate(cell_kind)
    cell_palette = np.concatenate(cell_palette)
    img_parts = []  # (means, colors, labels, conf, radii, kind, sample)
    offs = np.cumsum([n_obs] + sizes)
    for s in range(S):
        cs = np.flatnonzero(seen[s])
        pal = cell_palette[cs]
        colors = np.empty((len(cs), 3), np.float32)
        for q, palette in enumerate(palettes):
            m = pal == q
            if np.any(m):
                colors[m] = palette[rng.integers(0, len(palette), size=int(m.sum()))]
        rad = HALF_DIAG * np.maximum(c, seen_depth[s, cs] / Kv[0, 0])
        img_parts.append((cell_pos[cs], colors, cell_label[cs], cell_conf[cs], rad, cell_kind[cs],
                          np.full(len(cs), s)))
        sm = samples[s]
        vs = vis[offs[s]:offs[s + 1]]
        img_parts.append((sm.points[vs], sm.colors[vs], sm.labels[vs], sm.conf[vs], sm.radii[vs],
                          sm.kind[vs], np.full(int(vs.sum()), s)))
    im = [np.concatenate([part[i] for part in img_parts]) for i in range(7)]
    means, colors, labels, conf, radii, kind, smp = im
    agreement_mean = 1.0
    if S > 1 and len(means):
        means, colors, labels, conf, radii, kind, agr = _merge_ensemble(
            means, colors, labels, conf, radii, kind, smp, S, cfg.agreement_voxel)
        agreement_mean = float(agr.mean()) if len(agr) else 1.0
    vo = obs_draw if cfg.include_current_view else obs_draw[vis[:n_obs]]
    o_means = P[vo]
    o_rad = HALF_DIAG * depth_o[vo] * obs.stride * rs / obs.K[0, 0]
    all_means = np.concatenate([o_means, means])
    all_conf = np.clip(np.concatenate([np.full(len(o_means), cfg.reprojected_confidence), conf]), 0, 1)
    all_kind = np.concatenate([np.full(len(o_means), KIND_REPROJECTED, np.int8), kind.astype(np.int8)])
    try:
        g = make_gaussians(all_means,
                           colors=np.clip(np.concatenate([col[vo], colors]), 0, 1),
                           radii=np.concatenate([o_rad, radii]),
                           opacities=all_conf, labels=np.concatenate([lab[vo], labels]),
                           confidences=all_conf, source=SOURCE_IMG, traj_id=int(request.traj_id))
    except ValueError as e:  # never hand out NaN: report instead
        raise WorldModelError(f"layout: produced invalid Gaussians: {e}") from None
    timings["assemble_s"] = time.perf_counter() - t0
    wall = time.perf_counter() - t_start
    info = {
        "what": WHAT,
        "resolution": (Wv, Hv),
        "poses": int(len(request.X_WhatC)),
        "floor": {"source": floor.source, "up": floor.up.tolist(), "offset": floor.offset,
                  "inliers": floor.inliers},
        "walls": len(walls),
        "occluder": None if occluder is None else {
            "label": occluder.label, "points": int(len(occluder.index)), "area": occluder.area,
            "distance": occluder.distance, "heading_deg": occluder.heading_deg},
        "thickness": [sm.thickness for sm in samples],
        "hypothesis": None if hyp is None else {
            "target": hyp["target"], "rel": hyp["rel"], "p": hyp["p"],
            "placed": [sm.hypothesis for sm in samples]},
        "agreement_mean": agreement_mean,
        "kind": all_kind,
        "kind_names": KIND_NAMES,
        "counts": {n: int(np.count_nonzero(all_kind == i)) for i, n in enumerate(KIND_NAMES)},
        "timings": timings,
    }
    return ImaginedScene(gaussians=g, backend="layout", is_oracle=False, wall_time_s=wall,
                         samples=S, info=info)


def _place_hypothesis(Pc, rhc, T, size, up, floor, B, walls, obs, occ_img, cfg, rng):
    """A target-sized ellipsoid behind the occluder (beyond the drawn thickness), standing on the
    floor, hidden from the camera by the occluder itself (every in-view point projects onto an
    occluder pixel, behind it), outside observed free space and inside the fitted walls; None if
    no candidate fits."""
    L, W, H = size
    unit = _fibonacci_sphere(cfg.hypothesis_points)
    for pc, r in zip(Pc, rhc):
        base = pc - (pc @ up - floor.offset) * up  # the front point dropped onto the floor
        centre = base + (T + 0.5 * W + 0.05 + rng.uniform(0.0, 0.3)) * r + 0.5 * H * up
        side = np.cross(up, r)
        blob = centre + unit[:, :1] * 0.5 * L * side + unit[:, 1:2] * 0.5 * W * r + unit[:, 2:] * 0.5 * H * up
        inside, vi, ui = _source_pixel(blob.T, obs)
        if np.any(inside & ~occ_img[vi, ui]) or np.any(carved(blob, obs, cfg)):
            continue
        ab = blob @ B
        if any(np.any(ab @ w.n2 - w.rho < 0.05) for w in walls):
            continue
        return blob
    return None


def _merge_ensemble(means, colors, labels, conf, radii, kind, smp, S, voxel):
    """Merges samples per (voxel, label); confidence *= fraction of samples occupying the voxel."""
    vk = np.floor(means / voxel).astype(np.int64)
    vk -= column_min(vk)
    dims = column_max(vk) + 1
    vid = (vk[:, 0] * dims[1] + vk[:, 1]) * dims[2] + vk[:, 2]
    # Occupancy agreement per voxel: distinct samples / S.
    vu, vinv = np.unique(vid, return_inverse=True)
    pair = np.unique(vinv * S + smp)
    agree_v = np.bincount(pair // S, minlength=len(vu)) / S
    # Merge per (voxel, label).
    lab_u, lab_inv = np.unique(labels, return_inverse=True)
    gkey = vinv * len(lab_u) + lab_inv
    gu, ginv, gcount = np.unique(gkey, return_inverse=True, return_counts=True)
    n = len(gu)

    def mean(x):
        return np.stack([np.bincount(ginv, weights=x[:, i], minlength=n) for i in range(x.shape[1])],
                        axis=1) / gcount[:, None]

    m_means = mean(means)
    m_colors = mean(colors.astype(np.float64)).astype(np.float32)
    m_conf = np.bincount(ginv, weights=conf, minlength=n) / gcount
    m_rad = np.zeros(n)
    np.maximum.at(m_rad, ginv, radii)
    first = np.zeros(n, np.int64)
    first[ginv[::-1]] = np.arange(len(ginv))[::-1]
    m_lab = labels[first]
    m_kind = kind[first]
    agr = agree_v[gu // len(lab_u)]
    return m_means, m_colors, m_lab, m_conf * agr, m_rad, m_kind, agr


class LayoutWorldModel:
    """The `layout` backend: a geometric layout prior (NOT a generative world model).

    ``LayoutWorldModel(config, prior=None)``; ``prior`` is a systems.decision.language_prior.LanguagePrior
    (default: the shipped table, ``LanguagePrior.load()``; if it cannot be loaded the uniform prior
    is used and ``prior_source`` says so).
    """

    name = "layout"
    is_oracle = False

    def __init__(self, config: LayoutConfig | None = None, prior=None):
        self.config = config or LayoutConfig()
        if prior is None and self.config.object_hypotheses:
            from systems.decision.language_prior import LanguagePrior, LanguagePriorError
            try:
                prior = LanguagePrior.load()
            except LanguagePriorError:
                prior = LanguagePrior.uniform()
        self.prior = prior
        self.prior_source = getattr(prior, "source", "none")

    def imagine(self, request: ImaginationRequest) -> ImaginedScene:
        scene = imagine_layout(request, self.config, self.prior)
        scene.info["prior_source"] = self.prior_source
        return scene


# ------------------------------------------------------------------------------------------
# Benchmark (scripts/bench.py gathers bench_* functions; never timed in unit tests).
# ------------------------------------------------------------------------------------------
FLASHWORLD_S_PER_TRAJECTORY = 3.0  # paper App. A "Runtime": N = 1 future ≈ 3.0 s on a GPU


def demo_requests(scenario: str = "cat_behind_sofa", width: int = 640, height: int = 480,
                  seed: int = 0) -> list[ImaginationRequest]:
    """One rendered frame of a built-in scenario from its start pose, and one request per valid
    trajectory of the project's occluder sampler (L / R / U, 24 poses each). For benches and
    figures; needs open3d ray casting."""
    from pathlib import Path

    import scenes
    from models.go2.params import load_go2_params
    from scenes.mesh import SceneRaycaster, scenario_mesh
    from scenes.scenario import load_scenario
    from systems.imagination.occluder_sampler import SamplerParams, sample_trajectories
    from systems.imagination.world_models.base import X_WhatC_from_world
    from systems.types import RgbdFrame

    sc = load_scenario(Path(scenes.__file__).with_name("builtin") / f"{scenario}.yaml")
    cam = load_go2_params().camera
    yaw = math.radians(sc.start.yaw_deg)
    X_WB = np.eye(4)
    X_WB[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
    X_WB[:2, 3] = sc.start.xy
    X_WC = X_WB @ cam.X_BC()
    K = cam.intrinsics(width, height)
    depth, labels, rgb, _ = SceneRaycaster(scenario_mesh(sc)).render(
        K, X_WC, width, height, cam.depth_min, cam.depth_max)
    frame = RgbdFrame(rgb=rgb, depth=depth, labels=labels, K=K, X_WC=X_WC, timestamp=0.0,
                      source="replay")
    res = sample_trajectories(frame, X_WB, None, SamplerParams())
    trajs = [t for t in res.trajectories if t.valid]
    return [ImaginationRequest(rgb=rgb, depth=depth, labels=labels, K=K, X_WC=X_WC, kind=t.kind,
                               X_WhatC=X_WhatC_from_world(X_WC, t.poses), traj_id=i, seed=seed,
                               text_prompt=sc.instruction or sc.target)
            for i, t in enumerate(trajs)]


def bench_layout(repeats: int = 15) -> list[dict]:
    """Times LayoutWorldModel.imagine per trajectory (640x480 input, the sampler's 24-pose L/R/U
    trajectories of cat_behind_sofa). Rows {name, median_s, p90_s, notes}; wall-clock and thread
    CPU medians; run on one core (callers set OMP/BLAS threads, e.g. taskset -c 0)."""
    reqs = demo_requests()
    if not reqs:
        return [dict(name="layout", median_s=float("nan"), p90_s=float("nan"),
                     notes="the occluder sampler found no valid trajectory")]
    rows = []
    for label, cfg in (("default (80x60, samples=3)", LayoutConfig()),
                       ("80x60, samples=1", LayoutConfig(samples=1)),
                       ("160x120, samples=3", LayoutConfig(virtual_width=160, virtual_height=120)),
                       ("160x120, samples=1", LayoutConfig(virtual_width=160, virtual_height=120,
                                                           samples=1))):
        dut = LayoutWorldModel(cfg)
        for r in reqs:  # warm-up
            dut.imagine(r)
        ts, cpu, n = [], [], []
        for _ in range(repeats):
            for r in reqs:
                t, c = time.perf_counter(), time.thread_time()
                scene = dut.imagine(r)
                ts.append(time.perf_counter() - t)
                cpu.append(time.thread_time() - c)
                n.append(len(scene.gaussians))
        med = float(np.median(ts))
        rows.append(dict(
            name=f"layout imagine / trajectory, 640x480 -> {label}, {reqs[0].X_WhatC.shape[0]} poses",
            median_s=med, p90_s=float(np.percentile(ts, 90)),
            notes=(f"thread CPU median {1e3 * np.median(cpu):.1f} ms; trajectories "
                   f"{''.join(r.kind for r in reqs)}; {int(np.median(n))} Gaussians; "
                   f"{FLASHWORLD_S_PER_TRAJECTORY / med:.0f}x faster than FlashWorld's "
                   f"{FLASHWORLD_S_PER_TRAJECTORY} s/trajectory (paper, GPU) - a layout prior, "
                   "not a generative model")))
    return rows


if __name__ == "__main__":
    import os

    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    for row in bench_layout():
        print(f"{row['name']:<75} median {1e3 * row['median_s']:7.1f} ms  "
              f"p90 {1e3 * row['p90_s']:7.1f} ms  {row['notes']}")
