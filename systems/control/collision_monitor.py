"""Collision monitor: the last check before the robot, on raw depth points (issue 17, item 1).

The anchor is Nav2's collision monitor: after the velocity command is formed, independent of the
map and the planner, it checks the robot's footprint swept along the commanded body twist against
raw sensor points and stops or slows the command. Here:

- **Footprint**: ``models.go2.params.Footprint`` (the one definition, go2.yaml), the oriented
  0.70 x 0.31 m box, NOT its turning disc; the distance of a point to the box is exact.
- **Sweep**: the command (vx, vy, wz), clamped to go2.yaml's limits, held as a constant body twist
  (exact arcs, ``systems.control.tracking.rollout_poses``; turning in place included: xy constant,
  yaw sweeping), sampled so that no point of the box moves more than ``sample_spacing`` between
  samples, up to the longest horizon in use.
- **Points**: the RGB-D frame's depth, subsampled (``pixel_stride``), back-projected with its K and
  X_WC, kept when between ``floor_clearance`` and the body height (+ ``height_margin``) and within
  ``max_range``; stored in a short body-frame **memory**: 2-D points in the base frame M at the
  newest frame's capture, re-expressed by the odometry (X_WB) at every new frame, at most one per
  ``memory_resolution`` cell (the newest), dropped after ``memory_time_s``. Each tick the memory is
  moved into the current base frame by the odometry since M (X_BM = X_WB^-1 X_WM), so a corner of
  furniture seen while approaching still counts when the robot turns and the camera looks away.
- **Approach rule**: a zone is entered when the swept box's clearance to the points (the least
  distance to any) falls below the zone's margin AND below the clearance now (less
  ``approach_tolerance``); so a robot already inside a zone (standing 2 cm from a wall) may turn or
  drive away from it, or along it, and only motion that brings it closer to anything is refused.
- **Zones** (``mode: zones``): STOP (zero command) if the box grown by ``stop_margin`` meets a point
  within ``stop_horizon_s``; else SLOW (the whole twist scaled by ``slow_factor``, the same path) if
  the box grown by ``slow_margin`` meets one within ``slow_horizon_s``.
  **Time to collision** (``mode: ttc``): with t_c the first time the box grown by ``stop_margin``
  meets a point at the full command, the twist is scaled by s = t_c / ``ttc_s`` (so the contact is
  never nearer than ``ttc_s`` ahead); SLOW when s < 1, STOP when s < ``min_scale``.
- **LiDAR points** (issue 17; the ``lidar_scan`` input, when connected): the Go2's L1 scans
  (systems/perception/lidar.py in simulation, systems/robot/go2_lidar.py on the robot; points in the
  base frame at capture, with the odometry) go into the same memory through the same height and
  range filters. The L1 at the front of the head sees the box's front corners and low things in
  front that the camera misses; a scan port that stops delivering (no scan for
  ``scan_timeout_s``) is a ``stale_scan`` fault.
- **Depth faults** slow the robot (``fault_slow_factor``) and count a fault onset: ``dropout``
  (among the sampled pixels whose ray must meet the floor within ``depth_max``, more than
  ``dropout_fraction`` are NaN / 0: a blinded camera, or something closer than the camera's minimum
  range), ``stale_frame`` (no new frame for ``frame_timeout_s``, no frame at all, or a frame with no
  depth) and ``odometry`` (non-finite X_WB, or a jump between ticks; the memory is then cleared).

- **Unseen space** (``unseen_action``, default ``none``): the camera (69 x 54 deg, 0.45 m high, at the
  head) never sees beside or behind the body, nor low things within ~0.5 m of it; with ``slow`` /
  ``stop`` a sweep over ``stop_horizon_s`` into floor cells no frame has shown (nor the body stood
  on) within ``memory_time_s`` slows / stops the robot. ``stop`` deadlocks the navigator (every turn
  sweeps unseen lobes beside the body; BUILD_NOTES "Collision monitor"), so it is an option to study,
  not a default.

**Relation to the SafetyFilter (systems/control/safety.py): both, in a fixed order**:
CommandMux -> CollisionMonitor -> SafetyFilter -> robot. The monitor judges geometry (the command's
sweep against what the camera saw); the SafetyFilter stays the very last stage: the go2.yaml clamp
and the command / frame watchdog (it stops at a 0.5 s frame outage, the monitor already slows at
``frame_timeout_s``). They share nothing but the command. The same order holds on both stations:
diagrams.navigator.ConnectNavigator adds the monitor after the command mux, before the simulated
station's SafetyFilter or the hardware station's exported ``velocity_command`` (whose SafetyFilter
is inside the station). The planner's own swept-disc check on the map (tracking.motion_is_safe)
stays: it plans with the map, the monitor vetoes with raw points (obstacles the map has not seen,
the box's corners in a turn). The veto itself is invisible to the planner (its stall detector
reads its own command), but what the monitor sees is not: with ``planner_layer`` (default) the
memory's points within ``planner_layer_radius`` are OCCUPIED in the local planner's map
(systems/control/obstacle_layer.py, Nav2's local-costmap obstacle layer fed by the same LiDAR), so
the planner's turn and swept-box checks refuse what the monitor would stop, and a turn the
navigator wants where the box cannot turn is made after walking to where it can (the planner's
``room_xy``, the navigator's ``make_room``).

``CollisionMonitorConfig.enabled`` is False by default (ConnectNavigator adds no system then, so a
run is exactly as before). Pure functions below; :class:`CollisionMonitor` is the thin system.
"""

import dataclasses
import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.common.yaml import yaml_load_typed
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, Context, DiagramBuilder, LeafSystem, OutputPort, State

from models.go2.params import Footprint, Go2Limits, Go2Params
from systems.control.tracking import rollout_poses
from systems.types import LidarScan, RgbdFrame

CLEAR, SLOW, STOP = "clear", "slow", "stop"
DROPOUT, STALE_FRAME, ODOMETRY, STALE_SCAN = "dropout", "stale_frame", "odometry", "stale_scan"
FAULT_KINDS = (DROPOUT, STALE_FRAME, ODOMETRY, STALE_SCAN)


@dataclasses.dataclass(kw_only=True)
class CollisionMonitorConfig:
    """The monitor's parameters (YAML: :func:`load_collision_monitor_config`)."""

    enabled: bool = False  # add the monitor (diagrams.navigator.ConnectNavigator); off: runs are as before
    period: float = 0.04  # s, tick (memory to the current pose, decision, counts), 25 Hz on the plant's 0.02 s grid;
    #   a command that changes between ticks is judged when it arrives (the output calc), counted at the next tick
    mode: str = "zones"  # "zones" (stop + slow-down zones) | "ttc" (stop zone + time-to-collision scaling)
    stop_margin: float = 0.03  # m, the stop zone: the footprint box grown by this
    stop_horizon_s: float = 0.4  # s, zones: stop when the stop zone meets a point this soon (full command)
    slow_margin: float = 0.06  # m, the slow-down zone: the box grown by this (narrow passages leave ~7 cm a side)
    slow_horizon_s: float = 1.0  # s, zones: slow when the slow zone meets a point this soon
    slow_factor: float = 0.4  # zones: the twist is scaled by this while slowing
    ttc_s: float = 1.0  # s, ttc: scale the twist so the stop zone meets no point sooner than this
    min_scale: float = 0.2  # ttc: a scale below this is a stop
    approach_tolerance: float = 0.005  # m, a point blocks only if the box comes this much closer to it
    sample_spacing: float = 0.04  # m, the most any point of the box moves between two sweep samples
    max_samples: int = 40  # sweep samples at most
    # Depth points
    pixel_stride: int = 4  # every n-th pixel in rows and columns (320x240: 80 x 60 rays)
    floor_clearance: float = 0.05  # m, points lower than this are floor
    height_margin: float = 0.05  # m, points higher than the body height plus this pass over the robot
    max_range: float = 3.0  # m from the base centre
    memory_time_s: float = 8.0  # s, a remembered point is dropped this long after it was seen
    memory_resolution: float = 0.03  # m, one point (the newest) per cell of the memory
    memory_radius: float = 3.0  # m, remembered points farther than this from the base are dropped
    # Faults
    depth_max: float = 5.0  # m, the camera's range: a ray meeting the floor nearer than this must return
    dropout_fraction: float = 0.3  # more invalid (NaN / 0) must-return sampled pixels than this: dropout
    frame_timeout_s: float = 0.35  # s, no new frame for this long: stale (the SafetyFilter stops at 0.5 s)
    fault_slow_factor: float = 0.4  # the twist is scaled by this while a fault lasts
    max_odometry_jump: float = 0.3  # m (and rad), a larger odometry change in one tick is a fault
    # LiDAR scans (the lidar_scan input; used whenever it is connected)
    use_lidar: bool = True  # the simulated station builds its L1 LiDAR for the monitor (StationConfig.lidar)
    scan_timeout_s: float = 0.35  # s, no new scan for this long while connected: a stale_scan fault
    # Unseen space (the camera's blind sectors: beside and behind the body, below the view when
    # close): "none" = ignored (Nav2's behaviour: only seen points count); "slow" / "stop" = the
    # action when the box swept over stop_horizon_s would enter floor cells that no frame has shown
    # (and the body has not stood on) within memory_time_s.
    unseen_action: str = "none"
    free_resolution: float = 0.05  # m, cells of the seen-floor memory (odometry frame)
    unseen_min_cells: int = 2  # the swept box enters at least this many unseen cells
    unseen_slow_factor: float = 0.4  # unseen_action "slow": the twist is scaled by this
    # The planner's obstacle layer (systems/control/obstacle_layer.py): the memory's points within
    # planner_layer_radius of the base are OCCUPIED in the local planner's map, so its turn check and
    # swept-box check see what the monitor sees (calibration: the camera map misses walls within the
    # camera's minimum range; the monitor vetoed every turn the navigator asked for; occlusion_0046).
    planner_layer: bool = True
    planner_layer_radius: float = 1.0  # m (the camera sees the floor from ~0.5 m ahead; 1 m covers the turning disc + 0.6 m)
    planner_layer_travel_m: float = 3.0  # m walked after a layer cell was last seen, then dropped (odometry drift)

    def __post_init__(self):
        if self.mode not in ("zones", "ttc"):
            raise ValueError(f"collision monitor mode {self.mode!r}: expected zones or ttc")
        if self.unseen_action not in ("none", "slow", "stop"):
            raise ValueError(f"collision monitor unseen_action {self.unseen_action!r}: expected none, slow or stop")
        for name in ("planner_layer_radius", "planner_layer_travel_m"):
            v = getattr(self, name)
            if not (v > 0 and math.isfinite(v)):
                raise ValueError(f"collision monitor {name} {v!r}: expected > 0 m")


def load_collision_monitor_config(path=None, *, data: str | None = None) -> CollisionMonitorConfig:
    """A CollisionMonitorConfig from a YAML file or text (yaml_load_typed: an unknown key is an error)."""
    if data is not None:
        return yaml_load_typed(schema=CollisionMonitorConfig, data=data)
    return yaml_load_typed(schema=CollisionMonitorConfig, filename=str(path))


# ------------------------------------------------------------------------------------------
# State (immutable values; Drake's deepcopy of abstract state shares them).

@dataclasses.dataclass(frozen=True, kw_only=True)
class PointMemory:
    """Remembered obstacle points, 2-D in the base frame M at the newest frame's capture."""

    points_M: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 2)))  # (N, 2)
    seen_at: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))  # (N,) s, when each was seen
    X_WM: tuple = (0.0, 0.0, 0.0)  # planar (x, y, yaw) of M in W (the odometry frame)
    frame_time: float = -1.0  # timestamp of the newest frame taken in (< 0: none)
    scan_time: float = -1.0  # timestamp of the newest LiDAR scan taken in (< 0: none)
    dropout: bool = False  # that frame was a dropout
    # Seen floor (unseen_action != "none"): sorted int64 keys of free_resolution cells in the
    # odometry frame W where a frame showed floor or the body stood, and when.
    free_keys: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, np.int64))
    free_seen_at: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))

    def __deepcopy__(self, memo):
        return self


@dataclasses.dataclass(frozen=True, kw_only=True)
class Decision:
    action: str = CLEAR  # clear | slow | stop
    scale: float = 1.0  # the twist is multiplied by this (0 = stop)
    reason: str = ""  # "" | stop_zone | slow_zone | ttc | a fault kind
    time_to_collision: float = math.inf  # s, first stop-zone contact at the full command
    command: tuple = (0.0, 0.0, 0.0)  # what is sent on


@dataclasses.dataclass(frozen=True, kw_only=True)
class MonitorStatus:
    """What the monitor did (the ``collision_monitor_status`` port); counts are onsets."""

    memory: PointMemory = dataclasses.field(default_factory=PointMemory)
    pose: tuple = (math.nan, math.nan, math.nan)  # odometry (x, y, yaw) at the last tick
    checked: tuple = (math.nan, math.nan, math.nan)  # the input command the last tick judged
    decision: Decision = dataclasses.field(default_factory=Decision)
    fault: str = ""  # the fault in force ("" = none)
    stops: int = 0  # onsets of a stop
    slows: int = 0  # onsets of a slow-down (collision zones or ttc; a fault's slow-down is a fault)
    faults: dict = dataclasses.field(default_factory=dict)  # kind -> onsets
    # intervention onsets by reason: stop_zone, slow_zone, ttc, unseen, a fault kind
    reasons: dict = dataclasses.field(default_factory=dict)
    stop_ticks: int = 0
    slow_ticks: int = 0
    ticks: int = 0
    scans: int = 0  # LiDAR scans taken in

    def __deepcopy__(self, memo):
        return self

    def counts(self) -> dict:
        """The episode result's ``collision_monitor`` entry."""
        return {"stops": int(self.stops), "slows": int(self.slows), "faults": int(sum(self.faults.values())),
                "fault_kinds": {k: int(v) for k, v in self.faults.items() if v},
                "reasons": {k: int(v) for k, v in self.reasons.items() if v},
                "stop_ticks": int(self.stop_ticks), "slow_ticks": int(self.slow_ticks), "scans": int(self.scans)}


# ------------------------------------------------------------------------------------------
# Pure functions.

def planar(X) -> tuple:
    """(x, y, yaw) of a 4x4 pose or RigidTransform; NaNs if malformed or non-finite."""
    try:
        M = np.asarray(X.GetAsMatrix4() if hasattr(X, "GetAsMatrix4") else X, float)
        if M.shape != (4, 4) or not np.all(np.isfinite(M)):
            raise ValueError
    except Exception:  # noqa: BLE001
        return (math.nan, math.nan, math.nan)
    return (float(M[0, 3]), float(M[1, 3]), math.atan2(M[1, 0], M[0, 0]))


def relative_points(points_M: np.ndarray, X_WM, X_WB) -> np.ndarray:
    """The points of frame M expressed in frame B (both planar poses in W): p_B = X_WB^-1 X_WM p_M."""
    xm, ym, am = X_WM
    xb, yb, ab = X_WB
    da = am - ab
    c, s = math.cos(da), math.sin(da)
    cb, sb = math.cos(ab), math.sin(ab)
    tx, ty = cb * (xm - xb) + sb * (ym - yb), -sb * (xm - xb) + cb * (ym - yb)
    P = np.asarray(points_M, float)
    return np.column_stack([c * P[:, 0] - s * P[:, 1] + tx, s * P[:, 0] + c * P[:, 1] + ty])


def _rays(K: np.ndarray, height: int, width: int, stride: int):
    """Sampled pixel rows / cols and their camera-frame rays (z_C = 1)."""
    rows = np.arange(stride // 2, height, stride)
    cols = np.arange(stride // 2, width, stride)
    u = (cols + 0.5 - K[0, 2]) / K[0, 0]
    v = (rows + 0.5 - K[1, 2]) / K[1, 1]
    return rows, cols, u, v


def frame_points_M(frame: RgbdFrame, X_WM: tuple, body_height: float, config: CollisionMonitorConfig,
                   floor_out: list | None = None):
    """(points (N, 2) of the frame in M, dropout fraction); appends the seen floor's world xy to
    ``floor_out`` if given."""
    depth = np.asarray(frame.depth)
    if depth.ndim != 2 or depth.size == 0:
        return np.zeros((0, 2)), 1.0
    X_WC = np.asarray(frame.X_WC, float)
    if X_WC.shape != (4, 4) or not np.all(np.isfinite(X_WC)):
        return np.zeros((0, 2)), 1.0
    rows, cols, u, v = _rays(np.asarray(frame.K, float), depth.shape[0], depth.shape[1], max(1, config.pixel_stride))
    z = depth[np.ix_(rows, cols)].astype(float)
    R, t = X_WC[:3, :3], X_WC[:3, 3]
    # Ray directions in W for z_C = 1, per row (v) and column (u): R[:,0] u + R[:,1] v + R[:,2].
    dx = R[0, 0] * u[None, :] + R[0, 1] * v[:, None] + R[0, 2]
    dy = R[1, 0] * u[None, :] + R[1, 1] * v[:, None] + R[1, 2]
    dz = R[2, 0] * u[None, :] + R[2, 1] * v[:, None] + R[2, 2]
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(z) & (z > 0)
    down = np.maximum(-dz, 1e-9)
    must = (dz < -1e-6) & (t[2] <= 0.95 * config.depth_max * down)  # meets the floor within range
    n_must = int(np.count_nonzero(must))
    dropout = float(np.count_nonzero(must & ~valid)) / n_must if n_must else 0.0
    zv = np.where(valid, z, 0.0)
    pz = t[2] + dz * zv
    keep = valid & (pz >= config.floor_clearance) & (pz <= body_height + config.height_margin)
    if floor_out is not None:  # seen floor, world xy (the unseen-space guard)
        fl = valid & (pz < config.floor_clearance)
        floor_out.append(np.column_stack([t[0] + dx[fl] * zv[fl], t[1] + dy[fl] * zv[fl]]))
    if not keep.any():
        return np.zeros((0, 2)), dropout
    pxW = t[0] + dx[keep] * zv[keep]
    pyW = t[1] + dy[keep] * zv[keep]
    xm, ym, am = X_WM
    c, s = math.cos(am), math.sin(am)
    ex, ey = pxW - xm, pyW - ym
    P = np.column_stack([c * ex + s * ey, -s * ex + c * ey])
    return P[np.einsum("ij,ij->i", P, P) <= config.max_range ** 2], dropout


def update_memory(memory: PointMemory, frame: RgbdFrame, X_WM: tuple, *, body_height: float,
                  config: CollisionMonitorConfig, footprint: Footprint | None = None) -> PointMemory:
    """The memory after a new frame: the old points re-expressed in the frame's base frame M
    (``X_WM``: the odometry at the frame; the odometry between the two frames moves them), the
    frame's points added, points older than memory_time_s or farther than memory_radius dropped,
    one point per memory_resolution cell (the newest). With the unseen-space guard on, also the
    frame's seen floor and the body's cells go into the seen-floor memory."""
    footprint = footprint or Footprint()
    now = float(frame.timestamp)
    floor = [] if config.unseen_action != "none" else None
    new_P, dropout = frame_points_M(frame, X_WM, body_height, config, floor)
    P, T = merge_points(memory, new_P, now, X_WM, config)
    free_keys, free_t = memory.free_keys, memory.free_seen_at
    if floor is not None:
        body = box_cells_world(X_WM, footprint, config.free_resolution)  # the body stands on it
        keys = cell_keys(np.concatenate(floor + [body]), config.free_resolution)
        keep = now - free_t <= config.memory_time_s
        keys = np.concatenate([keys, free_keys[keep]])
        times = np.concatenate([np.full(len(keys) - int(keep.sum()), now), free_t[keep]])
        free_keys, first = np.unique(keys, return_index=True)  # sorted; the newest time per cell
        free_t = times[first]
    return PointMemory(points_M=P, seen_at=T, X_WM=tuple(float(v) for v in X_WM), frame_time=now,
                       scan_time=memory.scan_time, dropout=dropout > config.dropout_fraction,
                       free_keys=free_keys, free_seen_at=free_t)


def merge_points(memory: PointMemory, new_P: np.ndarray, now: float, X_WM: tuple,
                 config: CollisionMonitorConfig) -> tuple[np.ndarray, np.ndarray]:
    """(points (N, 2) in the new frame M at odometry ``X_WM``, seen_at (N,)): the memory's points
    re-expressed in M, those older than memory_time_s (at ``now``) or farther than memory_radius
    dropped, the new points (already in M, seen at ``now``) added, one per memory_resolution cell
    (the newest)."""
    old_P = memory.points_M
    old_t = memory.seen_at
    if len(old_P) and all(math.isfinite(v) for v in memory.X_WM):
        old_P = relative_points(old_P, memory.X_WM, X_WM)
        keep = now - old_t <= config.memory_time_s
        keep &= np.einsum("ij,ij->i", old_P, old_P) <= config.memory_radius ** 2
        old_P, old_t = old_P[keep], old_t[keep]
    else:
        old_P, old_t = np.zeros((0, 2)), np.zeros(0)
    P = np.concatenate([new_P, old_P]) if len(old_P) else new_P
    T = np.concatenate([np.full(len(new_P), now), old_t]) if len(old_P) else np.full(len(new_P), now)
    if len(P):
        cells = np.floor(P / config.memory_resolution).astype(np.int64)
        key = cells[:, 0] * 1_000_003 + cells[:, 1]
        _, first = np.unique(key, return_index=True)  # the first occurrence: the newest (new points lead)
        P, T = P[first], T[first]
    return P, T


def scan_points_M(scan: LidarScan, body_height: float, config: CollisionMonitorConfig) -> tuple[np.ndarray, tuple]:
    """(points (N, 2) of the scan in its own base frame M (the base at capture), X_WM): the points
    between floor_clearance and the body height (+ height_margin), within max_range of the base
    centre; no points (and NaN X_WM) for a malformed scan."""
    X_WM = planar(scan.X_WB)
    P = np.asarray(scan.points_B, float)
    if P.ndim != 2 or P.shape[1] != 3 or not all(math.isfinite(v) for v in X_WM):
        return np.zeros((0, 2)), (math.nan,) * 3
    with np.errstate(invalid="ignore"):
        keep = np.all(np.isfinite(P), axis=1) & (P[:, 2] >= config.floor_clearance)
        keep &= P[:, 2] <= body_height + config.height_margin
        keep &= P[:, 0] ** 2 + P[:, 1] ** 2 <= config.max_range ** 2
    return P[keep, :2], X_WM


def update_memory_scan(memory: PointMemory, scan: LidarScan, *, body_height: float,
                       config: CollisionMonitorConfig) -> PointMemory:
    """The memory after a LiDAR scan: its frame M becomes the base at the scan's capture."""
    new_P, X_WM = scan_points_M(scan, body_height, config)
    now = float(scan.timestamp)
    if not all(math.isfinite(v) for v in X_WM):
        return dataclasses.replace(memory, scan_time=now)
    P, T = merge_points(memory, new_P, now, X_WM, config)
    return dataclasses.replace(memory, points_M=P, seen_at=T, X_WM=tuple(float(v) for v in X_WM), scan_time=now)


def cell_keys(xy: np.ndarray, resolution: float) -> np.ndarray:
    """int64 keys of the resolution cells holding world points xy (N, 2)."""
    ij = np.floor(np.asarray(xy, float) / resolution).astype(np.int64) + (1 << 20)
    return ij[:, 0] * (1 << 21) + ij[:, 1]


def box_grid(footprint: Footprint, spacing: float) -> np.ndarray:
    """(M, 2) points covering the box (body frame), at most ``spacing`` apart, edges included."""
    nx = max(int(math.ceil(footprint.length / spacing)), 1) + 1
    ny = max(int(math.ceil(footprint.width / spacing)), 1) + 1
    gx, gy = np.meshgrid(np.linspace(-footprint.length / 2, footprint.length / 2, nx),
                         np.linspace(-footprint.width / 2, footprint.width / 2, ny))
    return np.column_stack([gx.ravel(), gy.ravel()])


def box_cells_world(X_WB: tuple, footprint: Footprint, resolution: float) -> np.ndarray:
    """World xy of points covering the box at planar pose X_WB (for the seen-floor memory)."""
    G = box_grid(footprint, 0.5 * resolution)
    x, y, a = X_WB
    c, s = math.cos(a), math.sin(a)
    return np.column_stack([x + c * G[:, 0] - s * G[:, 1], y + s * G[:, 0] + c * G[:, 1]])


def first_unseen_time(memory: PointMemory, pose: tuple, twist, footprint: Footprint, horizon: float,
                      config: CollisionMonitorConfig) -> float:
    """First time (s, at the full twist; inf = none within ``horizon``) at which the swept box
    covers at least unseen_min_cells cells of floor no frame has shown and the body has not stood
    on (outside the box now)."""
    twist = np.asarray(twist, float)
    R = footprint.circumscribed_radius
    speed = math.hypot(twist[0], twist[1]) + R * abs(twist[2])
    if speed <= 1e-9 or horizon <= 0 or not all(math.isfinite(v) for v in pose):
        return math.inf
    n = min(max(int(math.ceil(speed * horizon / config.sample_spacing)), 1), config.max_samples)
    times = np.linspace(0.0, horizon, n + 1)[1:]
    poses = rollout_poses((0.0, 0.0, 0.0), twist, times)  # in the current base frame
    G = box_grid(footprint, config.free_resolution)
    c, s = np.cos(poses[:, 2:3]), np.sin(poses[:, 2:3])
    qx = poses[:, 0:1] + c * G[None, :, 0] - s * G[None, :, 1]  # (K, M) body-frame points
    qy = poses[:, 1:2] + s * G[None, :, 0] + c * G[None, :, 1]
    outside = (np.abs(qx) > footprint.length / 2 + 1e-9) | (np.abs(qy) > footprint.width / 2 + 1e-9)
    x, y, a = pose
    ca, sa = math.cos(a), math.sin(a)
    keys = cell_keys(np.column_stack([(x + ca * qx - sa * qy).ravel(), (y + sa * qx + ca * qy).ravel()]),
                     config.free_resolution).reshape(qx.shape)
    known = memory.free_keys
    if len(known):
        idx = np.minimum(np.searchsorted(known, keys), len(known) - 1)
        seen = known[idx] == keys
    else:
        seen = np.zeros(keys.shape, bool)
    unseen = outside & ~seen
    hit = np.flatnonzero(unseen.sum(axis=1) >= config.unseen_min_cells)
    return float(times[hit[0]]) if len(hit) else math.inf


def box_distance(points: np.ndarray, poses: np.ndarray, half_length: float, half_width: float) -> np.ndarray:
    """(K, N) signed distance (negative inside) of points (N, 2) to the box at each pose (K, 3)."""
    dx = points[None, :, 0] - poses[:, 0:1]
    dy = points[None, :, 1] - poses[:, 1:2]
    c, s = np.cos(poses[:, 2:3]), np.sin(poses[:, 2:3])
    ax = np.abs(c * dx + s * dy) - half_length
    ay = np.abs(-s * dx + c * dy) - half_width
    outside = np.hypot(np.maximum(ax, 0.0), np.maximum(ay, 0.0))
    return outside + np.minimum(np.maximum(ax, ay), 0.0)


def first_contact_times(points_B: np.ndarray, twist, footprint: Footprint, margins, horizon: float,
                        config: CollisionMonitorConfig) -> list:
    """For each margin, the first time (s, at the full twist; inf = none within ``horizon``) at which
    the swept box's clearance to the points is below the margin and below its clearance now
    (less ``approach_tolerance``): the approach rule of the module docstring."""
    twist = np.asarray(twist, float)
    out = [math.inf] * len(margins)
    R = footprint.circumscribed_radius
    speed = math.hypot(twist[0], twist[1]) + (R + max(margins)) * abs(twist[2])
    if speed <= 1e-9 or horizon <= 0 or len(points_B) == 0:
        return out
    travel = speed * horizon
    P = points_B[np.einsum("ij,ij->i", points_B, points_B) <= (R + max(margins) + travel) ** 2]
    if len(P) == 0:
        return out
    n = min(max(int(math.ceil(travel / config.sample_spacing)), 1), config.max_samples)
    times = np.linspace(0.0, horizon, n + 1)
    poses = rollout_poses((0.0, 0.0, 0.0), twist, times)
    d = box_distance(P, poses, footprint.length / 2, footprint.width / 2)
    clearance_now = float(d[0].min())
    ahead = d[1:].min(axis=1)  # the clearance at each later sample
    for i, m in enumerate(margins):
        hit = np.flatnonzero(ahead < min(m, clearance_now - config.approach_tolerance))
        if len(hit):
            out[i] = float(times[1 + hit[0]])
    return out


def decide(points_B: np.ndarray, command, *, footprint: Footprint, limits: Go2Limits,
           config: CollisionMonitorConfig, fault: str = "", memory: PointMemory | None = None,
           pose: tuple | None = None) -> Decision:
    """The monitor's decision for a command given the points in the current base frame (and, for
    the unseen-space guard, the memory and the odometry pose)."""
    v = np.asarray(command, float).reshape(-1)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        v = np.zeros(3)
    v = limits.clamp(v)
    scale, action, reason, ttc = 1.0, CLEAR, "", math.inf
    if np.any(v != 0):
        if config.mode == "zones":
            t_stop, t_slow = first_contact_times(points_B, v, footprint, (config.stop_margin, config.slow_margin),
                                                 max(config.stop_horizon_s, config.slow_horizon_s), config)
            ttc = t_stop
            if t_stop <= config.stop_horizon_s:
                scale, action, reason = 0.0, STOP, "stop_zone"
            elif t_slow <= config.slow_horizon_s and config.slow_factor < 1.0:  # slow_factor 1: no slow zone
                scale, action, reason = config.slow_factor, SLOW, "slow_zone"
        else:
            (ttc,) = first_contact_times(points_B, v, footprint, (config.stop_margin,), config.ttc_s, config)
            s = min(1.0, ttc / config.ttc_s) if config.ttc_s > 0 else 1.0
            if s < config.min_scale:
                scale, action, reason = 0.0, STOP, "ttc"
            elif s < 1.0:
                scale, action, reason = s, SLOW, "ttc"
        if config.unseen_action != "none" and action != STOP and memory is not None and pose is not None:
            if first_unseen_time(memory, pose, v, footprint, config.stop_horizon_s, config) <= config.stop_horizon_s:
                if config.unseen_action == "stop":
                    scale, action, reason = 0.0, STOP, "unseen"
                elif config.unseen_slow_factor < scale:
                    scale, action, reason = config.unseen_slow_factor, SLOW, "unseen"
        if fault and action != STOP and config.fault_slow_factor < scale:
            scale, reason = config.fault_slow_factor, fault
            action = SLOW if action == CLEAR else action
    out = v * scale
    return Decision(action=action, scale=float(scale), reason=reason, time_to_collision=float(ttc),
                    command=tuple(float(x) + 0.0 for x in out))


def current_points(memory: PointMemory, pose: tuple) -> np.ndarray:
    """The memory's points in the base frame at odometry ``pose``."""
    if len(memory.points_M) == 0 or not all(math.isfinite(x) for x in pose):
        return np.zeros((0, 2))
    return relative_points(memory.points_M, memory.X_WM, pose)


def monitor_update(status: MonitorStatus, *, command, now: float, pose: tuple, frame: RgbdFrame | None,
                   params: Go2Params, X_BC: np.ndarray, config: CollisionMonitorConfig,
                   scan: LidarScan | None = None) -> MonitorStatus:
    """One tick: memory (new frame and scan in; current pose), fault, decision, counts. ``scan``:
    the latest LiDAR scan when the monitor has one connected (None: camera only)."""
    memory = status.memory
    fault = ""
    pose_ok = all(math.isfinite(x) for x in pose)
    if not pose_ok:
        fault = ODOMETRY
    elif all(math.isfinite(x) for x in status.pose):
        jump = math.hypot(pose[0] - status.pose[0], pose[1] - status.pose[1])
        turn = abs((pose[2] - status.pose[2] + math.pi) % (2 * math.pi) - math.pi)
        if jump > config.max_odometry_jump or turn > config.max_odometry_jump:
            fault = ODOMETRY
    if fault == ODOMETRY:
        memory = PointMemory(frame_time=memory.frame_time, scan_time=memory.scan_time, dropout=memory.dropout)  # cleared
    if frame is not None and frame.timestamp >= 0 and frame.timestamp > memory.frame_time:
        # M = the base under the camera at capture: X_WM = X_WC X_BC^-1 (planar).
        try:
            X_WM = planar(np.asarray(frame.X_WC, float) @ np.linalg.inv(X_BC))
        except Exception:  # noqa: BLE001
            X_WM = (math.nan,) * 3
        if all(math.isfinite(x) for x in X_WM):
            memory = update_memory(memory, frame, X_WM, body_height=params.body_height, config=config,
                                   footprint=params.footprint)
        else:
            memory = dataclasses.replace(memory, frame_time=float(frame.timestamp), dropout=True)
    scans = status.scans
    if scan is not None and scan.timestamp >= 0 and scan.timestamp > memory.scan_time:
        memory = update_memory_scan(memory, scan, body_height=params.body_height, config=config)
        scans += 1
    if not fault:
        frame_time = memory.frame_time if memory.frame_time >= 0 else 0.0  # no frame yet: as old as the run
        if now - frame_time > config.frame_timeout_s:
            fault = STALE_FRAME
        elif memory.dropout:
            fault = DROPOUT
        elif scan is not None and now - (memory.scan_time if memory.scan_time >= 0 else 0.0) > config.scan_timeout_s:
            fault = STALE_SCAN
    points = current_points(memory, pose) if pose_ok else np.zeros((0, 2))
    decision = decide(points, command, footprint=params.footprint, limits=params.limits, config=config, fault=fault,
                      memory=memory, pose=pose if pose_ok else None)
    faults = dict(status.faults)
    if fault and fault != status.fault:
        faults[fault] = faults.get(fault, 0) + 1
    prev = status.decision.action
    collision_slow = decision.action == SLOW and decision.reason in ("slow_zone", "ttc", "unseen")
    prev_collision_slow = prev == SLOW and status.decision.reason in ("slow_zone", "ttc", "unseen")
    reasons = dict(status.reasons)
    if decision.action != CLEAR and (decision.action, decision.reason) != (prev, status.decision.reason):
        reasons[decision.reason] = reasons.get(decision.reason, 0) + 1
    c = np.asarray(command, float).reshape(-1)
    return MonitorStatus(
        memory=memory, pose=tuple(pose), checked=tuple(float(x) for x in c) if c.shape == (3,) else (math.nan,) * 3,
        decision=decision, fault=fault,
        stops=status.stops + int(decision.action == STOP and prev != STOP),
        slows=status.slows + int(collision_slow and not prev_collision_slow),
        faults=faults, reasons=reasons, stop_ticks=status.stop_ticks + int(decision.action == STOP),
        slow_ticks=status.slow_ticks + int(decision.action == SLOW), ticks=status.ticks + 1, scans=scans)


# ------------------------------------------------------------------------------------------
# The system.

class CollisionMonitor(LeafSystem):
    """The collision monitor between the navigator's command and the robot (module docstring).

    Input ports:
      velocity_command_in (3-vector): the commanded body twist (vx, vy, wz).
      rgbd (RgbdFrame): the station's camera frames (depth, K, X_WC, timestamp).
      X_WB (RigidTransform): the base pose (odometry).
      lidar_scan (LidarScan): optional, the L1 LiDAR's scans; left unconnected, the camera only.
    Output ports:
      velocity_command (3-vector): the command sent on: the current input, scaled by the decision
        (the tick's decision when the input is the command it judged; otherwise judged now, against
        the tick's memory and fault, so a new command never passes unchecked until the next tick).
      collision_monitor_status (MonitorStatus): memory, decision and counts.
    State: one abstract MonitorStatus, updated every ``config.period``.
    """

    def __init__(self, params: Go2Params, config: CollisionMonitorConfig | None = None):
        super().__init__()
        self._params = params
        self._config = config or CollisionMonitorConfig()
        self._X_BC = np.asarray(params.camera.X_BC(), float)
        self._command = self.DeclareVectorInputPort("velocity_command_in", 3)
        self._rgbd = self.DeclareAbstractInputPort("rgbd", AbstractValue.Make(RgbdFrame()))
        self._X_WB = self.DeclareAbstractInputPort("X_WB", AbstractValue.Make(RigidTransform()))
        self._scan = self.DeclareAbstractInputPort("lidar_scan", AbstractValue.Make(LidarScan()))
        self._status = self.DeclareAbstractState(AbstractValue.Make(MonitorStatus()))
        self.DeclareInitializationUnrestrictedUpdateEvent(self._update)
        self.DeclarePeriodicUnrestrictedUpdateEvent(self._config.period, 0.0, self._update)
        prereqs = {self.abstract_state_ticket(self._status), self.input_port_ticket(self._command.get_index())}
        self.DeclareVectorOutputPort("velocity_command", 3, self._calc_command, prerequisites_of_calc=prereqs)
        self.DeclareAbstractOutputPort("collision_monitor_status", lambda: AbstractValue.Make(MonitorStatus()),
                                       self._calc_status,
                                       prerequisites_of_calc={self.abstract_state_ticket(self._status)})

    @property
    def config(self) -> CollisionMonitorConfig:
        return self._config

    def _update(self, context: Context, state: State) -> None:
        command = self._command.Eval(context) if self._command.HasValue(context) else np.zeros(3)
        pose = planar(self._X_WB.Eval(context)) if self._X_WB.HasValue(context) else (math.nan,) * 3
        frame = self._rgbd.Eval(context) if self._rgbd.HasValue(context) else None
        scan = self._scan.Eval(context) if self._scan.HasValue(context) else None
        old = context.get_abstract_state(self._status).get_value()
        new = monitor_update(old, command=command, now=context.get_time(), pose=pose, frame=frame,
                             params=self._params, X_BC=self._X_BC, config=self._config, scan=scan)
        state.get_mutable_abstract_state(self._status).set_value(new)

    def _calc_command(self, context: Context, output: BasicVector) -> None:
        status = context.get_abstract_state(self._status).get_value()
        if not self._command.HasValue(context):
            output.SetFromVector(np.zeros(3))
            return
        command = np.asarray(self._command.Eval(context), float)
        if tuple(float(x) for x in command) == status.checked:
            output.SetFromVector(np.asarray(status.decision.command))
            return
        points = current_points(status.memory, status.pose)
        pose = status.pose if all(math.isfinite(x) for x in status.pose) else None
        d = decide(points, command, footprint=self._params.footprint, limits=self._params.limits,
                   config=self._config, fault=status.fault, memory=status.memory, pose=pose)
        output.SetFromVector(np.asarray(d.command))

    def _calc_status(self, context: Context, output: AbstractValue) -> None:
        output.set_value(context.get_abstract_state(self._status).get_value())


def AddCollisionMonitor(builder: DiagramBuilder, params: Go2Params, config: CollisionMonitorConfig | None = None, *,
                        command: OutputPort | None = None, rgbd: OutputPort | None = None,
                        X_WB: OutputPort | None = None, lidar_scan: OutputPort | None = None,
                        name: str = "collision_monitor") -> CollisionMonitor:
    """Adds a CollisionMonitor, connects the given sources, returns it (its ``velocity_command``
    goes on to the SafetyFilter / the robot)."""
    dut = builder.AddNamedSystem(name, CollisionMonitor(params, config))
    for port, source in (("velocity_command_in", command), ("rgbd", rgbd), ("X_WB", X_WB),
                         ("lidar_scan", lidar_scan)):
        if source is not None:
            builder.Connect(source, dut.GetInputPort(port))
    return dut


# ------------------------------------------------------------------------------------------
# Benchmark (scripts/bench.py).

def bench_collision_monitor(repeat: int = 50) -> list[dict]:
    """Per camera frame: the memory update (back-projection of a 320x240 frame at stride 4, merge)
    and one tick's decision (a turn in place and a drive in a furnished corner)."""
    import time

    from models.go2.params import load_go2_params

    params = load_go2_params()
    config = CollisionMonitorConfig(enabled=True)
    cam = params.camera
    K = cam.intrinsics(320, 240)
    # A depth image of a wall 1.2 m ahead with a box-like obstacle: planar depth + a nearer patch.
    depth = np.full((240, 320), 1.2, np.float32)
    depth[120:, :] = np.minimum(depth[120:, :], (cam.z / np.maximum(
        (np.arange(120, 240)[:, None] + 0.5 - K[1, 2]) / K[1, 1], 1e-3)).astype(np.float32))
    depth[60:200, 40:120] = 0.7
    X_WB = np.eye(4)
    X_WC = X_WB @ cam.X_BC()
    status = MonitorStatus()
    frames = []
    for k in range(40):  # 8 s of frames while turning on the spot: a memory full of points
        yaw = 0.05 * k
        Xb = np.eye(4)
        Xb[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
        frames.append((RgbdFrame(depth=depth, K=K, X_WC=Xb @ cam.X_BC(), timestamp=0.2 * k), planar(Xb)))
    for f, pose in frames:
        status = monitor_update(status, command=(0.0, 0.0, 0.5), now=f.timestamp, pose=pose, frame=f,
                                params=params, X_BC=cam.X_BC(), config=config)
    n_mem = len(status.memory.points_M)

    def timed(fn):
        ts = []
        for _ in range(3):
            fn()
        for _ in range(repeat):
            t0 = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t0)
        return float(np.median(ts)), float(np.percentile(ts, 90))

    last_f, last_pose = frames[-1]
    nxt = dataclasses.replace(last_f, timestamp=last_f.timestamp + 0.2)
    ingest = timed(lambda: monitor_update(status, command=(0.3, 0.0, 0.0), now=nxt.timestamp, pose=last_pose,
                                          frame=nxt, params=params, X_BC=cam.X_BC(), config=config))
    tick_turn = timed(lambda: monitor_update(status, command=(0.0, 0.0, 0.8), now=last_f.timestamp + 0.02,
                                             pose=last_pose, frame=last_f, params=params, X_BC=cam.X_BC(),
                                             config=config))
    tick_drive = timed(lambda: monitor_update(status, command=(0.5, 0.0, 0.2), now=last_f.timestamp + 0.02,
                                              pose=last_pose, frame=last_f, params=params, X_BC=cam.X_BC(),
                                              config=config))
    config_u = dataclasses.replace(config, unseen_action="stop")
    status_u = MonitorStatus()
    for f, pose in frames:
        status_u = monitor_update(status_u, command=(0.0, 0.0, 0.5), now=f.timestamp, pose=pose, frame=f,
                                  params=params, X_BC=cam.X_BC(), config=config_u)
    ingest_u = timed(lambda: monitor_update(status_u, command=(0.3, 0.0, 0.0), now=nxt.timestamp, pose=last_pose,
                                            frame=nxt, params=params, X_BC=cam.X_BC(), config=config_u))
    tick_u = timed(lambda: monitor_update(status_u, command=(0.5, 0.0, 0.2), now=last_f.timestamp + 0.02,
                                          pose=last_pose, frame=last_f, params=params, X_BC=cam.X_BC(),
                                          config=config_u))
    ticks = 1.0 / (5.0 * config.period)  # monitor ticks per camera frame (frames at 5 Hz)
    per_period = ingest[0] + (ticks - 1) * tick_drive[0]
    return [dict(name="collision monitor: frame (320x240 back-projection, memory merge, decision)",
                 median_s=ingest[0], p90_s=ingest[1], target_s=0.002, notes=f"memory {n_mem} points"),
            dict(name="collision monitor: tick, turn in place (wall 1.2 m, box 0.7 m ahead)", median_s=tick_turn[0],
                 p90_s=tick_turn[1]),
            dict(name="collision monitor: tick, drive + turn", median_s=tick_drive[0], p90_s=tick_drive[1]),
            dict(name=f"collision monitor: one frame period (frame + {ticks - 1:.0f} ticks)", median_s=per_period,
                 p90_s=per_period, notes="sum of medians; the planner's 20 Hz command changes add one decision each"),
            dict(name="collision monitor, unseen guard on: frame", median_s=ingest_u[0], p90_s=ingest_u[1],
                 target_s=0.002, notes=f"seen floor {len(status_u.memory.free_keys)} cells"),
            dict(name="collision monitor, unseen guard on: tick, drive + turn", median_s=tick_u[0], p90_s=tick_u[1])]
