"""The Mapper's pure core: RGB-D frames -> observed Gaussians, 2D occupancy, frontiers, detections.

Everything here and in the modules listed below is a function on numpy arrays and dataclasses;
``systems/perception/mapper_system.py`` wraps ``integrate_frame`` in a LeafSystem. This module
holds the whole step (``integrate_frame``), its validation (``frame_faults``) and the state
(``MapperState``, ``MapStats``); the parts live in:

- ``mapper_config.py``: ``MapperConfig``, ``resolve_target_id``, ``FAULT_KINDS``, point classes;
- ``observation.py``: back-projection, floor fit, ``FrameObservation``, ``observe_frame``;
- ``voxel_map.py``: ``VoxelMap`` (G_obs) and its integrate / evict / to-Gaussians functions;
- ``occupancy.py``: ``GridState``, ``update_occupancy``, ``occupancy_map``;
- ``frontiers.py``: ``Frontier``, ``extract_frontiers``;
- ``detections.py``: ``Detection`` and the detection tracking.

One frame goes through:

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
import math

import numpy as np

from systems.perception.detections import update_detections
from systems.perception.mapper_config import FAULT_KINDS, MapperConfig
from systems.perception.observation import observe_frame
from systems.perception.occupancy import GridState, new_grid, update_occupancy
from systems.perception.segmentation import GroundTruthSegmenter
from systems.perception.voxel_map import VoxelMap, empty_voxel_map, evict_voxels, integrate_points
from systems.types import RgbdFrame

_MAX_ABS_COORD = 1.0e4  # m; a camera farther from the origin is a bad pose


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
