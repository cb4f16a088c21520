"""Mapper configuration and the pieces every mapping module shares.

``MapperConfig`` (all knobs of the Mapper), ``resolve_target_id``, ``FAULT_KINDS`` (counted in
``systems.perception.mapping.MapStats.faults``), the per-point classes of
``systems.perception.observation.FrameObservation.klass`` and ``ro``, which makes an array
read-only (state values are immutable).
"""

import dataclasses

import numpy as np

from scenes import categories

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
OTHER, FLOOR, OBST, BELOW = 0, 1, 2, 3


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
    # m beyond depth_min: a no-return region bordering a return nearer than depth_min + this is a
    # surface too close to measure (the sensor reports 0 for both), not a drop (issue 14)
    negative_noreturn_near_margin: float = 0.3
    # A no-return region counts as a drop only where it touches floor returns of the same frame
    # (8-connected in the strided image): a hole in the seen floor, not a blinded view (issue 14 v7).
    negative_noreturn_needs_floor: bool = True
    # ... and only where the nearest return below it in its image column is floor: a hole in the
    # floor ahead, not a too-close surface beside the seen floor (observation._floor_below, issue 14).
    negative_noreturn_floor_below: bool = True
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
# State values are immutable: read-only arrays, frozen dataclasses.

def ro(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a
