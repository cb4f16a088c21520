"""The Mapper's pure core: RGB-D frames -> observed Gaussians, 2D occupancy, frontiers, detections.

Everything here is a function on numpy arrays and dataclasses; ``systems/perception/mapper_system.py`` wraps
``integrate_frame`` in a LeafSystem. One frame goes through:

1. Validation (faults counted by kind in ``MapStats.faults``; a bad frame is skipped whole).
2. Back-projection of every ``pixel_stride``-th pixel, x = D K^-1 [u, v, 1] (paper App. B), and
   transformation to the world by X_WC.
3. Floor: normals from the strided point image; a plane z = a x + b y + c is fitted (least
   squares, one trimming pass) to points near z = 0 with an upward normal. Pit bottoms lie far
   outside the fitting band, so they do not bias it. A fit that is too tilted / offset falls
   back to z = 0. Heights h are measured from that plane.
4. Observed Gaussians G_obs in a bounded voxel hash (``VoxelMap``): per voxel a
   confidence-weighted running mean of centre, colour and radius, top-K label votes, and
   derived label, confidence and opacity (paper App. C: g_i plus confidence and provenance).
5. Occupancy (``GridState`` -> ``OccupancyMap``), log-odds per cell, see ``update_occupancy``.
6. Target detections: per-frame xy clusters of target-labelled points, tracked across frames;
   a track seen in >= ``detection_min_frames`` distinct frames is verified.

State values are immutable: arrays are read-only and every update returns new objects (the
unchanged ones shared). So a Drake Context may copy a ``MapperState`` cheaply and safely (see
``MapperState.__deepcopy__``), and a test can keep old states around.
"""

import copy
import dataclasses
import functools
import math

import cv2
import numpy as np
from scipy import ndimage

from scenes import categories
from systems.gaussians import SOURCE_OBS, Gaussians
from systems.nputil import column_max, column_min
from systems.perception.segmentation import GroundTruthSegmenter
from systems.types import FREE, NEGATIVE, OCCUPIED, UNKNOWN, OccupancyMap, RgbdFrame

# Fault kinds counted in MapStats.faults ("skip" = the frame is not integrated).
FAULT_KINDS = (
    "empty_depth",  # skip: depth missing, empty, not 2-D or not numeric
    "all_invalid_depth",  # skip: no (strided) pixel with a finite depth inside [depth_min, depth_max]
    "nonfinite_depth",  # NaN / -inf pixels present: dropped; skip if more than max_nonfinite_fraction
    "nonfinite_pose",  # skip: X_WC has NaN / inf entries
    "bad_pose",  # skip: X_WC is not a 4x4 rigid transform
    "bad_intrinsics",  # skip: K not finite / not invertible / non-positive focal length
    "bad_timestamp",  # skip: timestamp not finite
    "stale_timestamp",  # skip: timestamp older than the last frame's
    "pose_jump",  # accepted: camera moved more than pose_jump_threshold since the last frame
    "label_shape_mismatch",  # accepted: segmentation does not match the depth image; labels unknown
    "rgb_shape_mismatch",  # accepted: colour image does not match the depth image; colours grey
    "segmenter_error",  # accepted: the segmenter raised; labels unknown
    "integration_error",  # skip: the mapping pipeline itself raised on this frame (a bug; the map is kept)
)

# Point classes (per back-projected point).
_OTHER, _FLOOR, _OBST, _BELOW = 0, 1, 2, 3

_KEY_OFF = 1 << 20  # voxel index offset: +-2^20 voxels per axis (52 km at 5 cm)
_MAX_ABS_COORD = 1.0e4  # m; a camera farther from the origin is a bad pose


@dataclasses.dataclass(kw_only=True)
class MapperConfig:
    # --- input ---
    pixel_stride: int = 4  # use every n-th pixel in u and v (1 = all); the speed knob
    pixel_center_offset: float = 0.5  # pixel (row i, col j) centre is at (u, v) = (j, i) + offset; 0.5 matches scenes.mesh render and CameraMount.intrinsics (cx = w/2)
    depth_min: float = 0.2  # m, nearer returns are invalid
    depth_max: float = 5.0  # m, farther returns are invalid
    max_nonfinite_fraction: float = 0.05  # a frame with more NaN / -inf depth pixels than this is skipped (+inf is "no return", not a fault)
    pose_jump_threshold: float = 1.0  # m of camera translation between consecutive frames counted as a pose_jump fault
    # --- floor ---
    fit_floor: bool = True  # fit a floor plane per frame (else the floor is z = 0)
    floor_fit_band: float = 0.06  # m, |z| below this (and an upward normal) makes a fitting candidate; below the 0.08 m clutter
    floor_fit_min_points: int = 100  # fewer candidates: keep z = 0
    floor_fit_max_tilt_deg: float = 3.0  # a steeper fitted plane is rejected (falls back to z = 0)
    floor_fit_max_offset: float = 0.05  # m, a fitted plane farther than this from z = 0 under the camera is rejected
    floor_tolerance: float = 0.03  # m, |h| below this with an upward normal is floor
    floor_max_normal_tilt_deg: float = 25.0  # normal within this angle of vertical counts as "upward"
    # --- obstacles and negative obstacles ---
    obstacle_min_z: float = 0.05  # m above the floor; lower points are neither floor nor obstacle
    obstacle_max_z: float = 0.50  # m; Go2 body height 0.40 + 0.10 margin; higher points (table tops) do not block
    obstacle_min_points: int = 1  # points of one frame needed in a cell for obstacle evidence
    negative_min_depth: float = 0.10  # m; a return this far below the floor plane (or a steep surface more than floor_tolerance below it) is a hole in the floor (pit)
    negative_from_invalid_rays: bool = True  # also a pit: a no-return (0 / +inf, not NaN) ray that should hit the floor within negative_invalid_max_range (deep drops return nothing)
    negative_invalid_max_range: float = 3.0  # m along the optical axis, for negative_from_invalid_rays
    # --- Gaussians (voxel hash) ---
    voxel_size: float = 0.05  # m, edge of a G_obs voxel
    max_primitives: int = 400_000  # hard bound on |G_obs| after every frame
    evict_to_fraction: float = 0.9  # on overflow, evict down to this fraction of max_primitives (hysteresis)
    evict_age_weight: float = 0.05  # eviction score = xy distance to the camera (m) + this * age (s); highest go
    label_top_k: int = 3  # label votes kept per voxel (a dropped label's weight is forgotten)
    unknown_vote_weight: float = 0.3  # vote weight of an unlabelled (0) pixel relative to a confidence-1 label
    depth_weight_scale: float = 2.0  # m; a point's weight is 1 / (1 + (depth / scale)^2)
    max_weight: float = 50.0  # cap on a voxel's accumulated weight (and vote total): keeps the map revisable
    confidence_evidence_scale: float = 2.0  # confidence = label agreement * (1 - exp(-vote total / scale))
    opacity_evidence_scale: float = 1.0  # opacity = 1 - exp(-weight / scale)
    # --- occupancy (log-odds per cell) ---
    grid_resolution: float = 0.05  # m per cell
    grid_size_x: float = 40.0  # m, extent along x (columns)
    grid_size_y: float = 40.0  # m, extent along y (rows)
    grid_center: list[float] = dataclasses.field(default_factory=list)  # world xy of the grid centre; empty = first accepted camera position
    # Log-odds are stored as int8 in units of LOGODDS_UNIT (0.05): values are rounded to it.
    logodds_occupied: float = 0.85  # obstacle evidence per frame (wins over free evidence in the same frame)
    logodds_free_floor: float = 0.4  # free evidence per frame from a floor return in the cell
    logodds_free_carve: float = 0.2  # free evidence per frame from a ray passing over the cell
    logodds_min: float = -0.8  # clamp; > -logodds_occupied so one obstacle frame flips a free cell
    logodds_max: float = 3.5  # clamp; ~9 frames of floor returns clear a confirmed obstacle
    logodds_negative: float = 0.85  # pit evidence per frame (a ray crossed the floor plane here and went on down)
    logodds_negative_clear: float = 0.4  # pit evidence removed per frame by a floor return in the cell
    logodds_negative_noreturn: float = 0.4  # pit evidence per frame from a no-return ray aimed at the floor (negative_from_invalid_rays)
    fill_max_gap: float = 0.6  # m; neighbouring strided pixels both floor (or both pit) closer than this are joined by a line
    obstacle_fill_max_gap: float = 0.3  # m; same for upward-facing obstacle-band pixels (a box top seen at a grazing angle) ...
    obstacle_fill_max_dz: float = 0.05  # m; ... whose heights differ by at most this (one horizontal surface)
    # --- frontiers ---
    frontier_min_cells: int = 5  # smaller frontier groups are dropped
    # --- target detections ---
    target_category: str = ""  # name or synonym (scenes/categories.yaml); "" = no target
    detection_cluster_cell: float = 0.15  # m, xy cell for clustering one frame's target points (8-connected)
    detection_min_points: int = 3  # points in a frame cluster
    detection_min_frames: int = 2  # distinct frames before a detection is verified
    detection_assoc_radius: float = 0.75  # m, xy distance for a frame cluster to join a track
    detection_max_tracks: int = 64  # bound; unverified, oldest tracks are dropped first
    detection_max_points: int = 4000  # bound on stored points per track (voxel-downsampled)
    # --- system ---
    update_period_s: float = 0.2  # s, the LeafSystem's periodic update (sensor rate, 5 Hz)


def resolve_target_id(name_or_id) -> int:
    """Category id for a name / synonym / id; "" / None / 0 give 0 (no target)."""
    if name_or_id in (None, "", 0):
        return 0
    if isinstance(name_or_id, (int, np.integer)):
        return int(categories.by_id(int(name_or_id)).id)
    return categories.id_of(str(name_or_id))


# ---------------------------------------------------------------------------------------------
# State dataclasses (immutable values: read-only arrays, frozen dataclasses).

def _ro(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


# Columns of VoxelMap.attrs (float32); the last top_k columns are the vote weights.
_A_RGB, _A_RAD, _A_CONF, _A_OPA, _A_VW = slice(0, 3), 3, 4, 5, 6
# Columns of VoxelMap.accum (float32).
_C_W, _C_SEEN = 0, 1


def _empty_ro(shape, dtype):
    return _ro(np.zeros(shape, dtype))


@dataclasses.dataclass(frozen=True, kw_only=True)
class VoxelMap:
    """Observed Gaussians in a voxel hash (compact arrays for cheap copy-on-write; read-only).

    Rows are in insertion order. Per row: ``means`` (3) float32 (the Gaussians port gives
    float64); ``attrs`` float32 [r, g, b, radius, confidence, opacity, vote weights (top_k,
    descending)]; ``accum`` float32 [weight, last_seen]; ``votes`` (top_k) int16 labels of the
    vote weights (-1 = empty slot). Use the properties (views). Compact dtypes because every
    update copies these arrays.

    Index (voxel key -> row, keys from ``voxel_keys``): ``sorted_keys``/``order`` (sorted keys
    and their rows) plus a small ``recent_keys``/``recent_order`` of the same form for keys
    inserted since the last merge, so an insertion rewrites only the small index.
    """

    voxel_size: float = 0.05
    top_k: int = 3
    means: np.ndarray = dataclasses.field(default_factory=lambda: _empty_ro((0, 3), np.float32))
    attrs: np.ndarray = dataclasses.field(default_factory=lambda: _empty_ro((0, _A_VW + 3), np.float32))
    accum: np.ndarray = dataclasses.field(default_factory=lambda: _empty_ro((0, 2), np.float32))
    votes: np.ndarray = dataclasses.field(default_factory=lambda: _empty_ro((0, 3), np.int16))
    sorted_keys: np.ndarray = dataclasses.field(default_factory=lambda: _empty_ro(0, np.int64))
    order: np.ndarray = dataclasses.field(default_factory=lambda: _empty_ro(0, np.int32))
    recent_keys: np.ndarray = dataclasses.field(default_factory=lambda: _empty_ro(0, np.int64))
    recent_order: np.ndarray = dataclasses.field(default_factory=lambda: _empty_ro(0, np.int32))

    def __len__(self) -> int:
        return int(self.means.shape[0])

    @property
    def colors(self) -> np.ndarray:
        return self.attrs[:, _A_RGB]

    @property
    def radii(self) -> np.ndarray:
        return self.attrs[:, _A_RAD]

    @property
    def confidences(self) -> np.ndarray:
        return self.attrs[:, _A_CONF]

    @property
    def opacities(self) -> np.ndarray:
        return self.attrs[:, _A_OPA]

    @property
    def vote_weights(self) -> np.ndarray:
        return self.attrs[:, _A_VW:]

    @property
    def weights(self) -> np.ndarray:
        return self.accum[:, _C_W]

    @property
    def last_seen(self) -> np.ndarray:
        return self.accum[:, _C_SEEN]

    @property
    def vote_labels(self) -> np.ndarray:
        return self.votes

    @property
    def labels(self) -> np.ndarray:
        """Winning label per voxel (0 where there is no vote): a new int32 array."""
        return np.where(self.attrs[:, _A_VW] > 0, self.votes[:, 0], 0).astype(np.int32)

    def lookup(self, keys: np.ndarray) -> np.ndarray:
        """Row of each (sorted or not) voxel key, -1 where absent."""
        rows = np.full(len(keys), -1, np.int64)
        for sk, so in ((self.sorted_keys, self.order), (self.recent_keys, self.recent_order)):
            if len(sk):
                pos = np.minimum(np.searchsorted(sk, keys), len(sk) - 1)
                hit = sk[pos] == keys
                rows[hit] = so[pos[hit]]
        return rows


def empty_voxel_map(voxel_size: float = 0.05, top_k: int = 3) -> VoxelMap:
    return VoxelMap(voxel_size=voxel_size, top_k=top_k, attrs=_empty_ro((0, _A_VW + top_k), np.float32),
                    votes=_empty_ro((0, top_k), np.int16))


LOGODDS_UNIT = 0.05  # log-odds quantum of the int8 grids


@dataclasses.dataclass(frozen=True, kw_only=True)
class GridState:
    """Log-odds occupancy (int8 in units of LOGODDS_UNIT, read-only arrays). ``cells`` is derived:
    OCCUPIED if logodds_occ > 0, else NEGATIVE if logodds_neg > 0, else FREE if the cell was ever
    observed, else UNKNOWN (so explored == cells != UNKNOWN)."""

    origin: tuple = (0.0, 0.0)  # world xy of cell (0, 0)'s lower-left corner
    resolution: float = 0.05  # m
    logodds_occ: np.ndarray = dataclasses.field(default_factory=lambda: _ro(np.zeros((0, 0), np.int8)))
    logodds_neg: np.ndarray = dataclasses.field(default_factory=lambda: _ro(np.zeros((0, 0), np.int8)))
    cells: np.ndarray = dataclasses.field(default_factory=lambda: _ro(np.zeros((0, 0), np.uint8)))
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
                     logodds_occ=_ro(np.zeros((rows, cols), np.int8)),
                     logodds_neg=_ro(np.zeros((rows, cols), np.int8)),
                     cells=_ro(np.zeros((rows, cols), np.uint8)))


@dataclasses.dataclass(frozen=True, kw_only=True)
class Detection:
    """A tracked cluster of target-category points (world frame)."""

    track_id: int = -1
    category_id: int = 0
    centroid: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))  # (3,) m, mean of points
    points: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 3)))  # (M, 3) voxel-downsampled
    frames_seen: int = 0  # distinct frames that contributed
    first_seen: float = -1.0  # s
    last_seen: float = -1.0  # s
    last_frame: int = -1  # index of the last contributing integrated frame
    confidence: float = 0.0  # mean segmentation confidence of its points
    verified: bool = False  # frames_seen >= detection_min_frames


@dataclasses.dataclass(kw_only=True)
class Frontier:
    """A connected group of FREE cells bordering UNKNOWN cells."""

    frontier_id: int = 0
    size: int = 0  # cells
    centroid_xy: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(2))  # world xy of the mean cell centre
    anchor_xy: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(2))  # world xy of the member cell nearest the centroid
    cells: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 2), np.int64))  # (size, 2) (row, col)


@dataclasses.dataclass(kw_only=True)
class MapStats:
    frames_received: int = 0  # frames with a new timestamp
    frames_integrated: int = 0
    frames_skipped: int = 0
    faults: dict = dataclasses.field(default_factory=lambda: {k: 0 for k in FAULT_KINDS})  # kind -> count
    n_primitives: int = 0  # |G_obs| now
    evicted_total: int = 0  # primitives evicted to respect max_primitives
    floor_fit_fallbacks: int = 0  # integrated frames whose floor fit was rejected / impossible (z = 0 used)
    points_outside_grid: int = 0  # back-projected points that fell outside the occupancy grid
    last_points: int = 0  # valid back-projected points of the last integrated frame
    last_timestamp: float = -1.0  # s, of the last frame received


@dataclasses.dataclass(kw_only=True)
class MapperState:
    """Everything the Mapper remembers. Copies share the immutable parts (see __deepcopy__)."""

    voxels: VoxelMap = dataclasses.field(default_factory=empty_voxel_map)
    grid: GridState = dataclasses.field(default_factory=GridState)  # empty until the first accepted frame
    detections: tuple = ()  # tuple[Detection, ...]
    stats: MapStats = dataclasses.field(default_factory=MapStats)
    last_timestamp: float = -1.0  # s, last frame received (integrated or skipped)
    last_X_WC: np.ndarray | None = None  # pose of the last integrated frame
    next_track_id: int = 0
    frame_index: int = 0  # integrated frames so far

    def __deepcopy__(self, memo):
        # VoxelMap, GridState and Detection are frozen with read-only arrays: sharing is a copy.
        return MapperState(voxels=self.voxels, grid=self.grid, detections=tuple(self.detections),
                           stats=dataclasses.replace(self.stats, faults=dict(self.stats.faults)), last_timestamp=self.last_timestamp,
                           last_X_WC=None if self.last_X_WC is None else self.last_X_WC.copy(),
                           next_track_id=self.next_track_id, frame_index=self.frame_index)


def empty_mapper_state(config: MapperConfig | None = None) -> MapperState:
    config = config if config is not None else MapperConfig()
    state = MapperState(voxels=empty_voxel_map(config.voxel_size, config.label_top_k))
    if len(config.grid_center) == 2:
        state.grid = new_grid(config.grid_center, config)
    return state


# ---------------------------------------------------------------------------------------------
# Geometry.

@functools.lru_cache(maxsize=8)
def _unit_depth_rays(K_bytes: bytes, height: int, width: int, stride: int, offset: float) -> np.ndarray:
    """K^-1 [u, v, 1] for the strided pixel grid (read-only, memoised: a pure function of its key).

    Also returns the largest ray length (range per metre of depth)."""
    Kinv = np.linalg.inv(np.frombuffer(K_bytes, np.float64).reshape(3, 3))
    u = np.arange(0, width, stride) + offset
    v = np.arange(0, height, stride) + offset
    # K^-1 [u, v, 1] = Kinv[:, 0] u + Kinv[:, 1] v + Kinv[:, 2].
    rays = (Kinv[:, 0][None, None, :] * u[None, :, None] + Kinv[:, 1][None, None, :] * v[:, None, None]
            + Kinv[:, 2][None, None, :])
    return _ro(rays), float(np.sqrt(np.einsum("ijk,ijk->ij", rays, rays).max())) if rays.size else 0.0


def backproject_depth(depth: np.ndarray, K: np.ndarray, *, stride: int = 1, pixel_center_offset: float = 0.5,
                      depth_min: float = 0.0, depth_max: float = np.inf):
    """x = D(p) K^-1 [u, v, 1] for every ``stride``-th pixel (camera frame C, Drake axes).

    Pixel (row i, col j) has (u, v) = (j, i) + pixel_center_offset. Returns (p_C (h, w, 3)
    float64, valid (h, w) bool, rows (h,), cols (w,)) for the strided sizes h, w; invalid pixels
    (non-finite, <= 0 or outside [depth_min, depth_max]) hold zeros.
    """
    depth = np.asarray(depth)
    s = max(1, int(stride))
    rows = np.arange(0, depth.shape[0], s)
    cols = np.arange(0, depth.shape[1], s)
    d = depth[::s, ::s].astype(np.float64)
    with np.errstate(invalid="ignore"):
        valid = (d >= depth_min) & (d <= depth_max) & (d > 0)  # False for NaN and +-inf (depth_max finite)
    if not np.isfinite(depth_max):
        valid &= np.isfinite(d)
    d = np.where(valid, d, 0.0)
    rays, _ = _unit_depth_rays(np.ascontiguousarray(K, np.float64).tobytes(), depth.shape[0], depth.shape[1], s,
                               float(pixel_center_offset))
    return d[..., None] * rays, valid, rows, cols


def transform_points(X_AB: np.ndarray, p_B: np.ndarray) -> np.ndarray:
    """p_A = R_AB p_B + p_AB for points of shape (..., 3)."""
    X_AB = np.asarray(X_AB, np.float64)
    return p_B @ X_AB[:3, :3].T + X_AB[:3, 3]


def surface_normals(p: np.ndarray, valid: np.ndarray):
    """Unnormalised normals of an organised point image (h, w, 3) by central differences.

    Returns (n (h, w, 3), ok (h, w) bool); border pixels and pixels with an invalid 4-neighbour
    have ok = False. The normal is in the frame of ``p``.
    """
    h, w = valid.shape
    n = np.zeros((h, w, 3), p.dtype)
    ok = np.zeros((h, w), bool)
    if h < 3 or w < 3:
        return n, ok
    dx = p[1:-1, 2:] - p[1:-1, :-2]
    dy = p[2:, 1:-1] - p[:-2, 1:-1]
    n[1:-1, 1:-1, 0] = dx[..., 1] * dy[..., 2] - dx[..., 2] * dy[..., 1]
    n[1:-1, 1:-1, 1] = dx[..., 2] * dy[..., 0] - dx[..., 0] * dy[..., 2]
    n[1:-1, 1:-1, 2] = dx[..., 0] * dy[..., 1] - dx[..., 1] * dy[..., 0]
    ok[1:-1, 1:-1] = valid[1:-1, 1:-1] & valid[1:-1, 2:] & valid[1:-1, :-2] & valid[2:, 1:-1] & valid[:-2, 1:-1]
    return n, ok


def fit_floor_plane(points: np.ndarray, candidates: np.ndarray, center_xy, config: MapperConfig):
    """Fits z = a (x - cx) + b (y - cy) + c to ``points[candidates]``; one 2 cm trimming pass.

    Returns ((a, b, c, cx, cy), ok). ok = False (and the plane z = 0) when there are too few
    candidates or the fit is too tilted / offset.
    """
    cx, cy = float(center_xy[0]), float(center_xy[1])
    flat = (0.0, 0.0, 0.0, cx, cy)
    P = points[candidates]
    if P.shape[0] > 1500:  # plenty for 3 parameters; keeps the fit cheap
        P = P[np.linspace(0, P.shape[0] - 1, 1500).astype(np.int64)]
    if P.shape[0] < config.floor_fit_min_points:
        return flat, False
    A = np.column_stack([P[:, 0] - cx, P[:, 1] - cy, np.ones(len(P))])
    z = P[:, 2]
    sol = None
    keep = np.ones(len(P), bool)
    for _ in range(2):
        if keep.sum() < config.floor_fit_min_points:
            return flat, False
        Ak, zk = A[keep], z[keep]
        M = Ak.T @ Ak
        if abs(np.linalg.det(M)) < 1e-12 * max(1.0, float(np.trace(M))) ** 3:
            return flat, False
        sol = np.linalg.solve(M, Ak.T @ zk)
        keep = np.abs(A @ sol - z) < 0.02
    a, b, c = (float(x) for x in sol)
    if (math.degrees(math.atan(math.hypot(a, b))) > config.floor_fit_max_tilt_deg
            or abs(c) > config.floor_fit_max_offset):
        return flat, False
    return (a, b, c, cx, cy), True


def plane_height(plane, xy: np.ndarray) -> np.ndarray:
    a, b, c, cx, cy = plane
    return a * (xy[..., 0] - cx) + b * (xy[..., 1] - cy) + c


def voxel_keys(p: np.ndarray, voxel_size: float) -> np.ndarray:
    """int64 hash keys of the voxels containing points (N, 3) (21 bits per axis)."""
    ijk = np.floor(p / voxel_size).astype(np.int64) + _KEY_OFF
    np.clip(ijk, 0, (1 << 21) - 1, out=ijk)
    return (ijk[:, 0] << 42) | (ijk[:, 1] << 21) | ijk[:, 2]


def voxel_key_centers(keys: np.ndarray, voxel_size: float) -> np.ndarray:
    mask = (1 << 21) - 1
    ijk = np.stack([(keys >> 42) & mask, (keys >> 21) & mask, keys & mask], axis=1) - _KEY_OFF
    return (ijk + 0.5) * voxel_size


# ---------------------------------------------------------------------------------------------
# One frame's observation.

@dataclasses.dataclass(kw_only=True)
class FrameObservation:
    """One frame after back-projection, floor fit and classification (world frame).

    Flat arrays (M rows) hold the valid points; grid arrays (h, w) keep the strided image layout
    for neighbour-based occupancy filling.
    """

    points: np.ndarray  # (M, 3) p_W
    depth: np.ndarray  # (M,) m along the optical axis
    colors: np.ndarray  # (M, 3) float32 in [0, 1]
    labels: np.ndarray  # (M,) int32
    label_conf: np.ndarray  # (M,) float32
    height: np.ndarray  # (M,) m above the fitted floor plane
    klass: np.ndarray  # (M,) int8: 0 other, 1 floor, 2 obstacle band, 3 well below the floor
    footprint: np.ndarray  # (M,) m, half the strided pixel's footprint at its depth
    p_WC: np.ndarray  # (3,) camera position
    camera_height: float  # m above the floor plane
    plane: tuple  # (a, b, c, cx, cy), see fit_floor_plane
    floor_fit_ok: bool
    grid_class: np.ndarray  # (h, w) int8 class per strided pixel, -1 = invalid
    grid_xy: np.ndarray  # (h, w, 2) world xy per strided pixel; for class 3 the floor-plane crossing of its ray
    grid_height: np.ndarray  # (h, w) float32 height above the floor plane per strided pixel (invalid: 0)
    grid_up: np.ndarray  # (h, w) bool: the pixel has a valid normal within floor_max_normal_tilt_deg of vertical
    column_dir: np.ndarray  # (w, 2) unit world-xy direction of each strided column's central ray
    max_range: float  # m, bound on the xy distance of any point of this frame from the camera
    pixel_pitch: float  # rad, angle between neighbouring strided pixels (stride / focal length)
    noreturn_floor_xy: np.ndarray  # (Q, 2) floor-plane crossings of no-return rays (negative_from_invalid_rays)


def observe_frame(depth: np.ndarray, K: np.ndarray, X_WC: np.ndarray, config: MapperConfig, *,
                  rgb: np.ndarray | None = None, labels: np.ndarray | None = None,
                  label_conf: np.ndarray | None = None) -> FrameObservation:
    """Back-projects, transforms, fits the floor and classifies one (already validated) frame."""
    c = config
    s = max(1, int(c.pixel_stride))
    depth = np.asarray(depth)
    K = np.asarray(K, np.float64)
    X_WC = np.asarray(X_WC, np.float64)
    R, p_WC = X_WC[:3, :3], X_WC[:3, 3].copy()
    p_C, valid, _, _ = backproject_depth(depth, K, stride=s, pixel_center_offset=c.pixel_center_offset,
                                         depth_min=c.depth_min, depth_max=c.depth_max)
    hh, ww = valid.shape
    # Normals in C (differences are rotation-invariant); only their world-z component matters.
    n_C, n_ok = surface_normals(p_C.astype(np.float32), valid)
    up_C = R[2, :]  # world +z expressed in C
    with np.errstate(invalid="ignore", divide="ignore"):
        nz = np.abs(n_C @ up_C) / np.maximum(np.sqrt(np.einsum("ijk,ijk->ij", n_C, n_C)), 1e-12)
    cos_tilt = math.cos(math.radians(c.floor_max_normal_tilt_deg))
    up = nz >= cos_tilt
    p_W = transform_points(X_WC, p_C)
    flat = np.flatnonzero(valid)
    pts = p_W.reshape(-1, 3)[flat]
    d = p_C[..., 2].ravel()[flat]
    up_s = (up & n_ok).ravel()[flat]
    if c.fit_floor:
        cand = up_s & (np.abs(pts[:, 2]) < c.floor_fit_band)
        plane, ok = fit_floor_plane(pts, cand, p_WC[:2], c)
    else:
        plane, ok = (0.0, 0.0, 0.0, float(p_WC[0]), float(p_WC[1])), False
    h = pts[:, 2] - plane_height(plane, pts[:, :2])
    up_l = (up | ~n_ok).ravel()[flat]  # height-only where no normal is available
    klass = np.zeros(len(pts), np.int8)
    klass[(h >= c.obstacle_min_z) & (h <= c.obstacle_max_z)] = _OBST
    klass[(np.abs(h) <= c.floor_tolerance) & up_l] = _FLOOR
    # Well below the floor, or a steep surface (a pit's far wall) below the floor by more than the
    # floor tolerance: the ray went through the floor plane, so the floor is missing there.
    wall_below = (h < -c.floor_tolerance) & n_ok.ravel()[flat] & ~up.ravel()[flat]
    klass[(h < -c.negative_min_depth) | wall_below] = _BELOW
    hc = float(p_WC[2] - plane_height(plane, p_WC[:2]))

    grid_class = np.full(hh * ww, -1, np.int8)
    grid_class[flat] = klass
    grid_height = np.zeros(hh * ww, np.float32)
    grid_height[flat] = h
    grid_xy = p_W[..., :2].reshape(-1, 2).copy()
    below = klass == _BELOW
    if hc > 0 and np.any(below):
        fb = flat[below]
        tcross = hc / (hc - h[below])  # fraction of the camera->point segment where it crosses the floor
        grid_xy[fb] = p_WC[:2] + tcross[:, None] * (pts[below, :2] - p_WC[:2])
    elif np.any(below):
        grid_class[flat[below]] = _OTHER

    def take(img, dtype, default, ch=None):
        if img is None or np.asarray(img).shape[:2] != depth.shape:
            return np.full((len(flat),) + ((ch,) if ch else ()), default, dtype)
        sub = np.asarray(img)[::s, ::s]
        sub = sub.reshape((-1, ch) if ch else (-1,))
        return sub[flat].astype(dtype)

    colors = take(rgb, np.float32, 127.5, 3) * np.float32(1.0 / 255.0)
    lab = take(labels, np.int32, 0)
    conf = take(label_conf, np.float32, 0.0)
    fmean = 0.5 * (abs(K[0, 0]) + abs(K[1, 1]))
    footprint = 0.5 * d * s / max(fmean, 1e-9)
    rays, ray_len = _unit_depth_rays(np.ascontiguousarray(K).tobytes(), depth.shape[0], depth.shape[1], s,
                                     float(c.pixel_center_offset))
    col_dir = (rays[hh // 2] @ R.T)[:, :2]
    col_dir /= np.maximum(np.linalg.norm(col_dir, axis=1, keepdims=True), 1e-12)
    max_range = c.depth_max * ray_len + 2 * c.grid_resolution

    noreturn = np.zeros((0, 2))
    if c.negative_from_invalid_rays and hc > 0:
        dd = depth[::s, ::s]
        no_ret = (dd == 0) | (dd == np.inf) if dd.dtype.kind == "f" else dd == 0
        # Depth (along the optical axis; rays have z_C = 1) at which each ray meets the floor.
        ray_dz = rays @ R[2, :]
        with np.errstate(divide="ignore"):
            t_floor = hc / -ray_dz
        no_ret &= (ray_dz < 0) & (t_floor >= c.depth_min) & (t_floor <= min(c.negative_invalid_max_range, c.depth_max))
        idx = np.flatnonzero(no_ret)
        if idx.size:
            rays_xy = rays.reshape(-1, 3)[idx] @ R[:2, :].T
            noreturn = p_WC[:2] + t_floor.ravel()[idx, None] * rays_xy
    return FrameObservation(points=pts, depth=d, colors=colors, labels=lab, label_conf=conf, height=h,
                            klass=klass, footprint=footprint, p_WC=p_WC, camera_height=hc, plane=plane,
                            floor_fit_ok=ok, grid_class=grid_class.reshape(hh, ww),
                            grid_xy=grid_xy.reshape(hh, ww, 2), grid_height=grid_height.reshape(hh, ww),
                            grid_up=up & n_ok,
                            column_dir=col_dir, max_range=max_range,
                            pixel_pitch=s / max(fmean, 1e-9),
                            noreturn_floor_xy=noreturn)


# ---------------------------------------------------------------------------------------------
# Observed Gaussians.

def integrate_points(vm: VoxelMap, obs: FrameObservation, t: float, config: MapperConfig) -> VoxelMap:
    """Fuses one frame's points into the voxel map (returns a new map; ``vm`` is untouched).

    Per voxel: weight W = sum of point weights w = 1 / (1 + (depth / s)^2), the stored W capped
    at max_weight before adding (so old evidence fades); centre, colour and radius are W-weighted
    running means. Label votes: each point votes confidence * w for its label (unknown label 0:
    unknown_vote_weight * w); per voxel the votes are summed per label with the stored top-K and
    the top-K kept (a label pushed out loses its weight); the vote total is capped at max_weight.
    label = top vote; confidence = (top / total) * (1 - exp(-total / confidence_evidence_scale));
    opacity = 1 - exp(-W / opacity_evidence_scale).
    """
    c = config
    K = vm.top_k
    p = obs.points
    if len(p) == 0:
        return vm
    vs = vm.voxel_size
    w = 1.0 / (1.0 + (obs.depth / c.depth_weight_scale) ** 2)
    uk, inv = np.unique(voxel_keys(p, vs), return_inverse=True)
    U = len(uk)
    sw = np.bincount(inv, w, U)
    rad_pt = np.maximum(obs.footprint, 0.5 * vs)
    sums = np.empty((U, 7))
    for k in range(3):
        sums[:, k] = np.bincount(inv, w * p[:, k], U)
        sums[:, 3 + k] = np.bincount(inv, w * obs.colors[:, k], U)
    sums[:, 6] = np.bincount(inv, w * rad_pt, U)
    # This frame's votes as a dense (U, L) table over the L labels present in the frame.
    lab = np.maximum(obs.labels.astype(np.int64), 0)
    vote = np.where(lab != 0, obs.label_conf * w, c.unknown_vote_weight * w)
    present = np.flatnonzero(np.bincount(lab))
    L = len(present)
    lut = np.zeros(int(present[-1]) + 1, np.int64)
    lut[present] = np.arange(L)
    fv = np.bincount(inv * L + lut[lab], vote, U * L).reshape(U, L)

    n = len(vm)
    rows = vm.lookup(uk)
    jf = np.flatnonzero(rows >= 0)
    jn = np.flatnonzero(rows < 0)
    idx = rows[jf]
    old_attrs = vm.attrs[idx]
    old_accum = vm.accum[idx]

    # Geometry and colour: W-weighted running means (new voxels: this frame's means).
    w_old = np.zeros(U)
    w_old[jf] = np.minimum(old_accum[:, _C_W], c.max_weight)
    prev = np.zeros((U, 7))
    prev[jf, :3] = vm.means[idx]
    prev[jf, 3:6] = old_attrs[:, _A_RGB]
    prev[jf, 6] = old_attrs[:, _A_RAD]
    w_tot = w_old + sw
    mean = (prev * w_old[:, None] + sums) / w_tot[:, None]

    # Votes: stored top-K (U, K) + this frame's (U, L); same labels summed, top-K kept.
    sl = np.full((U, K), -1, np.int64)
    swt = np.zeros((U, K))
    sl[jf] = vm.votes[idx]
    swt[jf] = old_attrs[:, _A_VW:]
    col_of = np.full(max(int(present[-1]), int(sl.max(initial=0))) + 2, -1, np.int64)
    col_of[present] = np.arange(L)
    for k in range(K):  # a stored label present in this frame takes its votes (and they leave fv)
        col = col_of[sl[:, k]]  # sl = -1 indexes the trailing -1 entry
        hit = np.flatnonzero(col >= 0)
        swt[hit, k] += fv[hit, col[hit]]
        fv[hit, col[hit]] = 0.0
    cl = np.concatenate([sl, np.broadcast_to(present, (U, L))], 1)
    cw = np.concatenate([swt, fv], 1)
    top = np.argsort(-cw, axis=1, kind="stable")[:, :K]
    vl = np.take_along_axis(cl, top, 1)
    vw = np.take_along_axis(cw, top, 1)
    vl[vw <= 0] = -1
    vw[vw <= 0] = 0.0
    total = vw.sum(1)
    scale = np.where(total > c.max_weight, c.max_weight / np.maximum(total, 1e-12), 1.0)
    vw *= scale[:, None]
    total *= scale

    attrs = np.empty((U, _A_VW + K), np.float32)
    attrs[:, _A_RGB] = np.clip(mean[:, 3:6], 0.0, 1.0)
    attrs[:, _A_RAD] = mean[:, 6]
    attrs[:, _A_CONF] = np.where(total > 0, vw[:, 0] / np.maximum(total, 1e-12), 0.0) * (
        1.0 - np.exp(-total / c.confidence_evidence_scale))
    attrs[:, _A_OPA] = 1.0 - np.exp(-w_tot / c.opacity_evidence_scale)
    attrs[:, _A_VW:] = vw
    accum = np.empty((U, 2), np.float32)
    accum[:, _C_W] = w_tot
    accum[:, _C_SEEN] = t

    def merged(old, new):
        out = np.concatenate([old, new[jn].astype(old.dtype, copy=False)])
        out[idx] = new[jf]
        return _ro(out)

    means = merged(vm.means, mean[:, :3])
    attrs = merged(vm.attrs, attrs)
    accum = merged(vm.accum, accum)
    votes = merged(vm.votes, vl.astype(np.int16))
    # New keys go to the small recent index; it is merged into the main one when it grows.
    new_keys = uk[jn]  # sorted (np.unique)
    new_rows = np.arange(n, n + len(jn), dtype=np.int32)
    rpos = np.searchsorted(vm.recent_keys, new_keys)
    recent_keys = np.insert(vm.recent_keys, rpos, new_keys)
    recent_order = np.insert(vm.recent_order, rpos, new_rows)
    sorted_keys, order = vm.sorted_keys, vm.order
    if len(recent_keys) > max(8192, len(sorted_keys) // 8):
        mpos = np.searchsorted(sorted_keys, recent_keys)
        sorted_keys = _ro(np.insert(sorted_keys, mpos, recent_keys))
        order = _ro(np.insert(order, mpos, recent_order))
        recent_keys, recent_order = np.zeros(0, np.int64), np.zeros(0, np.int32)
    return VoxelMap(voxel_size=vs, top_k=K, means=means, attrs=attrs, accum=accum, votes=votes,
                    sorted_keys=sorted_keys, order=order, recent_keys=_ro(recent_keys), recent_order=_ro(recent_order))


def evict_voxels(vm: VoxelMap, center_xy, t: float, config: MapperConfig) -> tuple[VoxelMap, int]:
    """Enforces ``max_primitives``: when over it, drops the voxels with the highest
    (xy distance to ``center_xy`` + evict_age_weight * age) down to evict_to_fraction * max."""
    n = len(vm)
    cap = int(config.max_primitives)
    if n <= cap:
        return vm, 0
    target = max(0, min(cap, int(cap * config.evict_to_fraction)))
    n_drop = n - target
    score = (np.hypot(vm.means[:, 0] - center_xy[0], vm.means[:, 1] - center_xy[1])
             + config.evict_age_weight * (t - vm.last_seen))
    keep = np.ones(n, bool)
    keep[np.argpartition(score, n - n_drop)[n - n_drop:] if n_drop < n else slice(None)] = False
    all_keys = np.concatenate([vm.sorted_keys, vm.recent_keys])
    all_rows = np.concatenate([vm.order, vm.recent_order])
    o = np.argsort(all_keys, kind="stable") if len(vm.recent_keys) else np.arange(len(all_keys))
    all_keys, all_rows = all_keys[o], all_rows[o]
    keep_sorted = keep[all_rows]
    new_index = (np.cumsum(keep) - 1).astype(np.int32)
    return VoxelMap(voxel_size=vm.voxel_size, top_k=vm.top_k, means=_ro(vm.means[keep]), attrs=_ro(vm.attrs[keep]),
                    accum=_ro(vm.accum[keep]), votes=_ro(vm.votes[keep]), sorted_keys=_ro(all_keys[keep_sorted]),
                    order=_ro(new_index[all_rows[keep_sorted]])), int(n_drop)


def gaussians_from_voxels(vm: VoxelMap) -> Gaussians:
    """G_obs as a Gaussians struct (source obs, traj_id -1). colors / radii / opacities /
    confidences are read-only (strided) views of the map's storage; the rest are new arrays."""
    n = len(vm)
    return Gaussians(means=vm.means.astype(np.float64), colors=vm.colors, radii=vm.radii,
                     opacities=vm.opacities, labels=vm.labels, confidences=vm.confidences,
                     source=np.full(n, SOURCE_OBS, np.uint8), traj_id=np.full(n, -1, np.int16))


# ---------------------------------------------------------------------------------------------
# Occupancy.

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
    is_f, is_o, is_p = cls == _FLOOR, cls == _OBST, cls == _BELOW
    floor_xy, obst_xy, neg_xy = gxy[is_f], gxy[is_o], gxy[is_p]
    # Row neighbours are only far enough apart to leave holes at long range / coarse strides.
    lateral = c.depth_max * obs.pixel_pitch > res
    floor_fill = _neighbour_fill(cls, gxy, _FLOOR, c.fill_max_gap, res, 0.5 * res, lateral)
    if len(neg_xy) > 1:
        neg_xy = np.concatenate([neg_xy, _neighbour_fill(cls, gxy, _BELOW, c.fill_max_gap, res, 0.5 * res, lateral)])
    if len(obst_xy) > 1 and c.obstacle_fill_max_gap > res:  # one horizontal surface (a low box top, a seat)
        top = np.where(obs.grid_up & is_o, _OBST, -1).astype(np.int8)
        obst_xy = np.concatenate([obst_xy, _neighbour_fill(top, gxy, _OBST, c.obstacle_fill_max_gap, res, 0.5 * res,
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
    return GridState(origin=grid.origin, resolution=res, logodds_occ=_ro(L.reshape(shape)),
                     logodds_neg=_ro(N.reshape(shape)),
                     cells=_ro(cells.reshape(shape)), bbox=bbox, timestamp=t), outside


def occupancy_map(grid: GridState) -> OccupancyMap:
    """The OccupancyMap port value (``cells`` a read-only view of the grid's, ``explored`` new)."""
    return OccupancyMap(origin=tuple(grid.origin), resolution=grid.resolution, cells=grid.cells,
                        explored=grid.explored, timestamp=grid.timestamp)


# ---------------------------------------------------------------------------------------------
# Frontiers.

def extract_frontiers(occ: OccupancyMap, min_cells: int = 5, bbox: tuple = ()) -> list[Frontier]:
    """FREE cells with an UNKNOWN 4-neighbour, grouped 8-connected; groups < min_cells dropped.

    ``bbox`` (row0, row1, col0, col1) restricts the search (the explored extent); cells outside
    the grid are not unknown (the grid edge is no frontier). Sorted by size, largest first.
    """
    cells = np.asarray(occ.cells)
    if cells.size == 0:
        return []
    r0, c0 = 0, 0
    if bbox:
        r0, r1, c0, c1 = bbox
        r0, c0 = max(0, r0 - 1), max(0, c0 - 1)
        cells = cells[r0:min(cells.shape[0], r1 + 2), c0:min(cells.shape[1], c1 + 2)]
    free = cells == FREE
    unk = cells == UNKNOWN
    near_unk = np.zeros_like(unk)
    near_unk[1:] |= unk[:-1]
    near_unk[:-1] |= unk[1:]
    near_unk[:, 1:] |= unk[:, :-1]
    near_unk[:, :-1] |= unk[:, 1:]
    front = free & near_unk
    if not front.any():
        return []
    lab, n = ndimage.label(front, structure=np.ones((3, 3), bool))
    rr, cc = np.nonzero(lab)
    ll = lab[rr, cc]
    size = np.bincount(ll, minlength=n + 1)
    out = []
    order = np.argsort(ll, kind="stable")
    rr, cc, ll = rr[order], cc[order], ll[order]
    starts = np.searchsorted(ll, np.arange(1, n + 2))
    for k in np.argsort(-size[1:], kind="stable") + 1:
        if size[k] < min_cells:
            continue
        sl = slice(starts[k - 1], starts[k])
        rows = rr[sl] + r0
        cols = cc[sl] + c0
        world = occ.cell_to_world(rows, cols)
        centroid = world.mean(0)
        anchor = world[np.argmin(np.sum((world - centroid) ** 2, 1))]
        out.append(Frontier(frontier_id=len(out), size=int(size[k]), centroid_xy=centroid, anchor_xy=anchor,
                            cells=np.stack([rows, cols], 1)))
    return out


# ---------------------------------------------------------------------------------------------
# Detections.

def cluster_points_xy(points: np.ndarray, cell: float, min_points: int) -> list[np.ndarray]:
    """Index arrays of 8-connected xy clusters (``cell`` m cells) with >= min_points points."""
    if len(points) == 0:
        return []
    ij = np.floor(points[:, :2] / cell).astype(np.int64)
    lo = column_min(ij)
    ij -= lo
    span = column_max(ij) + 1
    if span[0] * span[1] > 4_000_000:  # absurdly spread points: coarsen rather than allocate
        return cluster_points_xy(points, cell * 4, min_points)
    img = np.zeros(tuple(span), bool)
    img[ij[:, 0], ij[:, 1]] = True
    lab, n = ndimage.label(img, structure=np.ones((3, 3), bool))
    pl = lab[ij[:, 0], ij[:, 1]]
    order = np.argsort(pl, kind="stable")
    starts = np.searchsorted(pl[order], np.arange(1, n + 2))
    groups = [order[starts[k]:starts[k + 1]] for k in range(n)]
    return [g for g in groups if len(g) >= min_points]


def _downsample(points: np.ndarray, voxel: float, cap: int) -> np.ndarray:
    if len(points) == 0:
        return points
    _, first = np.unique(voxel_keys(points, voxel), return_index=True)
    pts = points[np.sort(first)]
    if len(pts) > cap:
        pts = pts[np.linspace(0, len(pts) - 1, cap).astype(np.int64)]
    return pts


def update_detections(tracks: tuple, obs: FrameObservation, target_id: int, t: float, frame_index: int,
                      next_id: int, config: MapperConfig) -> tuple[tuple, int]:
    """Clusters this frame's target-labelled points and merges them into the tracks."""
    c = config
    if target_id == 0:
        return tracks, next_id
    sel = obs.labels == target_id
    pts = obs.points[sel]
    conf = obs.label_conf[sel]
    tracks = list(tracks)
    for g in sorted(cluster_points_xy(pts, c.detection_cluster_cell, c.detection_min_points), key=len, reverse=True):
        P, C = pts[g], conf[g]
        cen = P.mean(0)
        best, best_d = -1, c.detection_assoc_radius
        for i, tr in enumerate(tracks):
            if tr.category_id != target_id:
                continue
            dist = float(np.hypot(*(tr.centroid[:2] - cen[:2])))
            if dist <= best_d:
                best, best_d = i, dist
        if best < 0:
            merged_pts = _downsample(P, c.voxel_size, c.detection_max_points)
            tracks.append(Detection(track_id=next_id, category_id=target_id, centroid=merged_pts.mean(0),
                                    points=merged_pts, frames_seen=1, first_seen=t, last_seen=t,
                                    last_frame=frame_index, confidence=float(C.mean()),
                                    verified=1 >= c.detection_min_frames))
            next_id += 1
        else:
            tr = tracks[best]
            merged_pts = _downsample(np.concatenate([tr.points, P]), c.voxel_size, c.detection_max_points)
            frames = tr.frames_seen + (1 if tr.last_frame != frame_index else 0)
            conf_new = (tr.confidence * tr.frames_seen + float(C.mean())) / (tr.frames_seen + 1)
            tracks[best] = dataclasses.replace(tr, centroid=merged_pts.mean(0), points=merged_pts,
                                               frames_seen=frames, last_seen=t, last_frame=frame_index,
                                               confidence=conf_new, verified=frames >= c.detection_min_frames)
    if len(tracks) > c.detection_max_tracks:
        tracks.sort(key=lambda d: (d.verified, d.last_seen), reverse=True)
        tracks = tracks[:c.detection_max_tracks]
        tracks.sort(key=lambda d: d.track_id)
    for tr in tracks:
        tr.points.flags.writeable = False
        tr.centroid.flags.writeable = False
    return tuple(tracks), next_id


def verified_detections(detections) -> list[Detection]:
    return [d for d in detections if d.verified]


# ---------------------------------------------------------------------------------------------
# Validation and the whole step.

def frame_faults(frame: RgbdFrame, config: MapperConfig) -> tuple[list[str], bool]:
    """Faults of a frame and whether it must be skipped (pose jumps are checked by the caller)."""
    faults = []
    depth = np.asarray(frame.depth) if frame.depth is not None else np.zeros((0, 0))
    if depth.ndim != 2 or depth.size == 0:
        return ["empty_depth"], True
    X = frame.X_WC
    X = np.asarray(X.GetAsMatrix4() if hasattr(X, "GetAsMatrix4") else X) if X is not None else np.zeros(0)
    if X.shape != (4, 4) or X.dtype.kind not in "fiu":
        return ["bad_pose"], True
    if not np.all(np.isfinite(X)):
        return ["nonfinite_pose"], True
    if np.abs(X[:3, 3]).max() > _MAX_ABS_COORD:
        return ["bad_pose"], True
    R = X[:3, :3]
    if (np.abs(R @ R.T - np.eye(3)).max() > 1e-3 or abs(np.linalg.det(R) - 1) > 1e-3
            or np.abs(X[3] - [0, 0, 0, 1]).max() > 1e-9):
        return ["bad_pose"], True
    K = np.asarray(frame.K) if frame.K is not None else np.zeros(0)
    if (K.shape != (3, 3) or K.dtype.kind not in "fiu" or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0
            or abs(np.linalg.det(K)) < 1e-12):
        return ["bad_intrinsics"], True
    if depth.dtype.kind not in "fiu":
        return ["empty_depth"], True
    skip = False
    if depth.dtype.kind == "f" and not np.isfinite(depth).all():
        bad = int(np.count_nonzero(np.isnan(depth) | (depth == -np.inf)))
        if bad:
            faults.append("nonfinite_depth")
            skip = bad > config.max_nonfinite_fraction * depth.size
    # All-invalid depth is detected on the strided pixels by integrate_frame (no valid point).
    return faults, skip


def _count(stats: MapStats, kinds):
    for k in kinds:
        stats.faults[k] = stats.faults.get(k, 0) + 1


def integrate_frame(state: MapperState, frame: RgbdFrame, config: MapperConfig, *, segmenter=None,
                    target_id: int = 0) -> MapperState:
    """One Mapper step: returns the new state (``state`` itself if the frame is not new).

    A frame is new when its timestamp is finite, >= 0 and greater than the last one received.
    Bad frames are skipped and counted (see FAULT_KINDS); nothing here raises on bad input.
    ``segmenter`` (systems.perception.segmentation.Segmenter) defaults to the frame's ground-truth labels.
    """
    try:
        ts = float(frame.timestamp)
    except (TypeError, ValueError):
        ts = math.nan
    if not math.isfinite(ts):
        new = copy.deepcopy(state)
        _count(new.stats, ["bad_timestamp"])
        return new
    if ts < 0 or ts == state.last_timestamp:
        return state
    new = copy.deepcopy(state)
    st = new.stats
    if ts < state.last_timestamp:
        _count(st, ["stale_timestamp"])
        st.frames_skipped += 1
        return new
    new.last_timestamp = ts
    st.last_timestamp = ts
    st.frames_received += 1
    try:
        faults, skip = frame_faults(frame, config)
    except Exception:  # noqa: BLE001 - a malformed frame object must not crash the navigator
        faults, skip = ["empty_depth"], True
    _count(st, faults)
    if skip:
        st.frames_skipped += 1
        return new
    X_WC = frame.X_WC
    X_WC = np.asarray(X_WC.GetAsMatrix4() if hasattr(X_WC, "GetAsMatrix4") else X_WC, np.float64)
    if (state.last_X_WC is not None
            and np.linalg.norm(X_WC[:3, 3] - state.last_X_WC[:3, 3]) > config.pose_jump_threshold):
        _count(st, ["pose_jump"])
    depth = np.asarray(frame.depth)
    labels = conf = None
    if segmenter is None:
        segmenter = GroundTruthSegmenter()
    try:
        seg = segmenter.segment(frame)
        labels, conf = np.asarray(seg.labels), np.asarray(seg.confidence)
        if labels.shape != depth.shape or conf.shape != depth.shape:
            _count(st, ["label_shape_mismatch"])
            labels = conf = None
    except Exception:  # noqa: BLE001 - a failing segmenter degrades to unknown labels
        _count(st, ["segmenter_error"])
    rgb = np.asarray(frame.rgb) if frame.rgb is not None else None
    if rgb is None or rgb.size == 0:
        rgb = None  # depth-only: grey primitives, not a fault
    elif rgb.shape[:2] != depth.shape or rgb.ndim != 3 or rgb.shape[2] < 3:
        _count(st, ["rgb_shape_mismatch"])
        rgb = None
    else:
        rgb = rgb[..., :3]
    try:
        obs = observe_frame(depth, np.asarray(frame.K, np.float64), X_WC, config, rgb=rgb, labels=labels,
                            label_conf=conf)
        if len(obs.points) == 0:
            _count(st, ["all_invalid_depth"])
            st.frames_skipped += 1
            return new
        vm = integrate_points(state.voxels, obs, ts, config)
        vm, n_evicted = evict_voxels(vm, obs.p_WC[:2], ts, config)
        grid = state.grid
        if grid.cells.size == 0:
            grid = new_grid(config.grid_center if len(config.grid_center) == 2 else obs.p_WC[:2], config)
        grid, outside = update_occupancy(grid, obs, config, ts)
        dets, next_id = update_detections(state.detections, obs, target_id, ts, new.frame_index, new.next_track_id,
                                          config)
    except Exception:  # noqa: BLE001 - keep the previous map rather than stop the navigator (counted)
        _count(st, ["integration_error"])
        st.frames_skipped += 1
        return new
    if not obs.floor_fit_ok:
        st.floor_fit_fallbacks += 1
    new.voxels, new.grid, new.detections, new.next_track_id = vm, grid, dets, next_id
    new.last_X_WC = X_WC.copy()
    new.frame_index += 1
    st.frames_integrated += 1
    st.n_primitives = len(vm)
    st.evicted_total += n_evicted
    st.points_outside_grid += outside
    st.last_points = int(len(obs.points))
    return new
