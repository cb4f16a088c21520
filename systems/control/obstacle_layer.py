"""Near-field obstacle layer: the collision monitor's remembered points in the local planner's map.

Why (issue 17, classified on docs/results/v13/occlusion50_cm_lidar): the camera (69 x 54 deg, at
the head) never sees what stands beside the body or a wall within its minimum range, so the mapper's
occupancy misses it, and the local planner's turn and sweep checks pass motions that the collision
monitor, which has the L1 LiDAR and a body-frame memory, then vetoes. The navigator cannot see a
veto (its spin is a timed behaviour): occlusion_0046 started 0.39 m from a wall the map did not
hold; every turn in place (the box's corners pass 5 mm from the wall) was stopped by the monitor,
and the robot stood for 300 steps (``never_moved``). Nav2's answer is the same sensor in both
places: the LiDAR feeds the local costmap's obstacle layer *and* the collision monitor.

So the planner plans on the mapper's occupancy with the monitor's memory points within
``planner_layer_radius`` of the base marked OCCUPIED (only the local planner reads this map: the
value map, frontiers and the selector keep the camera map, so what the robot explores is unchanged).
Its turn check (``PlannerStatus.turn_clear``, which gates the navigator's look-around and recovery
turns), its swept-box check and its escape maneuvers then see what the monitor sees.

**Persistence by distance walked, not by time.** The monitor's memory forgets a point 8 s after it
was seen; a robot that stands still (occlusion_0046: 20 s facing away from the wall behind it)
would forget the wall and turn into it. What makes an old obstacle point wrong is odometry drift,
which grows with the distance walked, so the layer keeps each cell (``resolution`` squares in the
odometry frame W) until the robot has walked ``travel_m`` since the cell was last seen. An
odometry jump (more than ``max_jump_m`` between two memory updates: a relocalisation, or the
monitor's odometry fault, which clears its memory) clears the layer.

The layer is updated when the monitor's memory takes in a frame or a scan (checked every
``period``); the output map's timestamp, which the planner keys its view on
(grid_search.map_key), is the newest of the camera map's and the time the layer's set of cells last
changed, so scans that see the same cells again (most of them) do not make the planner rebuild its
view (on the robot, where the loop runs in real time, re-keying the map at every scan made the
planner rebuild and re-plan at the scan rate).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import Context, LeafSystem, State

from systems.types import OCCUPIED, OccupancyMap


def overlay_points(occupancy: OccupancyMap, points_W: np.ndarray, stamp: float = -math.inf) -> OccupancyMap:
    """``occupancy`` with the cells holding any of ``points_W`` (N, 2, world xy) set OCCUPIED (and
    explored); points outside the grid are ignored. The timestamp is max(occupancy's, ``stamp``).
    Returns ``occupancy`` itself when there is nothing to mark and the stamp is not newer."""
    cells = np.asarray(occupancy.cells)
    ts = float(occupancy.timestamp)
    P = np.asarray(points_W, float).reshape(-1, 2)
    P = P[np.all(np.isfinite(P), axis=1)]
    if cells.ndim != 2 or cells.size == 0 or ts < 0:
        return occupancy  # no map yet: nothing to overlay (the planner waits for the mapper)
    res = float(occupancy.resolution)
    col = np.floor((P[:, 0] - occupancy.origin[0]) / res).astype(np.int64)
    row = np.floor((P[:, 1] - occupancy.origin[1]) / res).astype(np.int64)
    ok = (row >= 0) & (row < cells.shape[0]) & (col >= 0) & (col < cells.shape[1])
    row, col = row[ok], col[ok]
    new_ts = max(ts, float(stamp)) if math.isfinite(stamp) else ts
    if len(row) == 0 and new_ts == ts:
        return occupancy
    out = cells.copy()
    out[row, col] = OCCUPIED
    explored = np.asarray(occupancy.explored, bool)
    explored = explored.copy() if explored.shape == cells.shape else out != 0
    explored[row, col] = True
    for a in (out, explored):
        a.flags.writeable = False
    return OccupancyMap(origin=tuple(occupancy.origin), resolution=res, cells=out, explored=explored,
                        timestamp=new_ts)


def memory_points_W(memory, radius: float) -> np.ndarray:
    """The monitor memory's points (``PointMemory``: 2-D in frame M at odometry X_WM) in W, those
    within ``radius`` of M's origin (the base at the newest capture) only."""
    P = np.asarray(memory.points_M, float).reshape(-1, 2)
    xm, ym, am = memory.X_WM
    if len(P) == 0 or not all(math.isfinite(v) for v in (xm, ym, am)):
        return np.zeros((0, 2))
    P = P[np.einsum("ij,ij->i", P, P) <= radius * radius]
    c, s = math.cos(am), math.sin(am)
    return np.column_stack([xm + c * P[:, 0] - s * P[:, 1], ym + s * P[:, 0] + c * P[:, 1]])


def memory_stamp(memory) -> float:
    """The newest time the memory took a frame or a scan in (-inf: neither yet)."""
    t = max(float(memory.frame_time), float(memory.scan_time))
    return t if t >= 0 else -math.inf


@dataclasses.dataclass(kw_only=True)
class ObstacleLayerConfig:
    radius: float = 1.0  # m, memory points within this of the base enter the layer
    travel_m: float = 3.0  # m walked after a cell was last seen, then it is dropped (odometry drift)
    resolution: float = 0.05  # m, the layer's cells in W (the mapper's grid resolution)
    max_jump_m: float = 0.3  # m, a larger odometry change between two memory updates clears the layer
    period: float = 0.04  # s, how often the monitor's memory is checked for a new frame / scan

    def __post_init__(self):
        for name in ("radius", "travel_m", "resolution", "max_jump_m", "period"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"obstacle layer {name} {v!r}: expected a positive number")


@dataclasses.dataclass(frozen=True, kw_only=True)
class LayerState:
    """The layer's cells (immutable; copies share it)."""

    keys: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 2), np.int64))  # (N, 2) cell (ix, iy) in W
    seen_travel: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))  # (N,) odometry path length when last seen
    travel: float = 0.0  # m, odometry path length so far (between memory updates)
    last_xy: tuple = (math.nan, math.nan)  # odometry xy at the last memory update
    stamp: float = -math.inf  # memory time of the last update
    changed_at: float = -math.inf  # memory time at which the set of cells last changed (the output map's key)
    clears: int = 0  # odometry jumps that cleared the layer

    def __deepcopy__(self, memo):
        return self

    def points_W(self, resolution: float) -> np.ndarray:
        """Cell centres, world xy (N, 2)."""
        return (self.keys + 0.5) * resolution


def update_layer(state: LayerState, memory, config: ObstacleLayerConfig) -> LayerState:
    """The layer after the monitor's memory took in a frame or a scan (``state`` itself if not)."""
    stamp = memory_stamp(memory)
    if not math.isfinite(stamp) or stamp == state.stamp:
        return state
    xm, ym, _ = memory.X_WM
    if not (math.isfinite(xm) and math.isfinite(ym)):
        return state
    travel, keys, seen, clears = state.travel, state.keys, state.seen_travel, state.clears
    if all(math.isfinite(v) for v in state.last_xy):
        step = math.hypot(xm - state.last_xy[0], ym - state.last_xy[1])
        if step > config.max_jump_m:
            keys, seen, clears = np.zeros((0, 2), np.int64), np.zeros(0), clears + 1
        else:
            travel += step
    new = np.floor(memory_points_W(memory, config.radius) / config.resolution).astype(np.int64)
    if len(new) or len(keys):
        allk = np.concatenate([new, keys]) if len(keys) else new
        allt = np.concatenate([np.full(len(new), travel), seen]) if len(keys) else np.full(len(new), travel)
        _, first = np.unique(allk, axis=0, return_index=True)  # new points lead: the newest sighting
        keys, seen = allk[first], allt[first]
        keep = travel - seen <= config.travel_m
        keys, seen = keys[keep], seen[keep]
    same = len(keys) == len(state.keys) and (len(keys) == 0 or np.array_equal(keys, state.keys))
    return LayerState(keys=keys, seen_travel=seen, travel=travel, last_xy=(float(xm), float(ym)), stamp=stamp,
                      changed_at=state.changed_at if same else stamp, clears=clears)


class NearFieldObstacleLayer(LeafSystem):
    """The local planner's map: the mapper's occupancy plus the cells where the collision monitor's
    memory held a point within ``config.radius`` of the base, OCCUPIED (module docstring).

    Input ports:
      occupancy (OccupancyMap): the mapper's map.
      collision_monitor_status (MonitorStatus): the monitor's status (its ``memory``); left
        unconnected, the map passes through unchanged.
    Output ports:
      occupancy (OccupancyMap): the mapper's map with the layer's cells OCCUPIED.
      obstacle_layer (LayerState): the layer.
    State: one abstract LayerState, updated every ``config.period`` when the memory is new.
    """

    def __init__(self, config: ObstacleLayerConfig | None = None):
        super().__init__()
        from systems.control.collision_monitor import MonitorStatus  # noqa: PLC0415 - avoids an import cycle

        self._config = config or ObstacleLayerConfig()
        self._occupancy = self.DeclareAbstractInputPort("occupancy", AbstractValue.Make(OccupancyMap()))
        self._status = self.DeclareAbstractInputPort("collision_monitor_status", AbstractValue.Make(MonitorStatus()))
        self._state = self.DeclareAbstractState(AbstractValue.Make(LayerState()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(self._config.period, 0.0, self._update)
        self.DeclareAbstractOutputPort("occupancy", lambda: AbstractValue.Make(OccupancyMap()), self._calc,
                                       prerequisites_of_calc={self._occupancy.ticket(),
                                                              self.abstract_state_ticket(self._state)})
        self.DeclareAbstractOutputPort("obstacle_layer", lambda: AbstractValue.Make(LayerState()),
                                       lambda c, o: o.set_value(c.get_abstract_state(self._state).get_value()),
                                       prerequisites_of_calc={self.abstract_state_ticket(self._state)})

    @property
    def config(self) -> ObstacleLayerConfig:
        return self._config

    def _update(self, context: Context, state: State) -> None:
        if not self._status.HasValue(context):
            return
        old = context.get_abstract_state(self._state).get_value()
        new = update_layer(old, self._status.Eval(context).memory, self._config)
        if new is not old:
            state.get_mutable_abstract_state(self._state).set_value(new)

    def _calc(self, context: Context, output: AbstractValue) -> None:
        occ = self._occupancy.Eval(context)
        layer = context.get_abstract_state(self._state).get_value()
        output.set_value(overlay_points(occ, layer.points_W(self._config.resolution), layer.changed_at))


def bench_obstacle_layer(repeat: int = 50) -> list[dict]:
    """Per monitor memory update: the layer's update (600 memory points, 400 layer cells) and the
    overlay on a 20 x 20 m map at 5 cm (the planner's map Eval); and the planner's room search (one
    escape search) where a turn in place is not clear (scripts/bench.py)."""
    from models.go2.params import load_go2_params  # noqa: PLC0415
    from systems.control.benchmarks import _timed  # noqa: PLC0415 - the control stage's bench timer
    from systems.control.collision_monitor import PointMemory  # noqa: PLC0415
    from systems.control.local_planner import PlannerMemory, local_planner_update  # noqa: PLC0415
    from systems.control.planner_config import LocalPlannerConfig  # noqa: PLC0415
    from systems.types import FREE  # noqa: PLC0415

    rng = np.random.default_rng(0)
    n = 400
    cells = np.full((n, n), FREE, np.uint8)
    cells[:, 196] = OCCUPIED
    occ = OccupancyMap(origin=(-10.0, -10.0), resolution=0.05, cells=cells, explored=np.ones((n, n), bool),
                       timestamp=1.0)
    cfg = ObstacleLayerConfig()
    layer = LayerState()
    for k in range(20):  # a walk along a wall: the layer fills up
        P = np.column_stack([rng.uniform(-1, 1, 600), rng.uniform(-1, 1, 600)])
        layer = update_layer(layer, PointMemory(points_M=P, seen_at=np.zeros(600), X_WM=(0.05 * k, 0.0, 0.0),
                                                frame_time=0.1 * (k + 1)), cfg)
    mem = PointMemory(points_M=P, seen_at=np.zeros(600), X_WM=(1.0, 0.0, 0.0), frame_time=5.0)

    def timed(fn):
        wall = _timed(fn, repeat)[1]
        return float(np.median(wall)), float(np.percentile(wall, 90))

    up = timed(lambda: update_layer(layer, mem, cfg))
    ov = timed(lambda: overlay_points(occ, layer.points_W(cfg.resolution), layer.changed_at + 1.0))
    go2 = load_go2_params()
    pose = np.array([-0.15 + 0.39, 0.0, 0.4])  # 0.39 m from the wall (x = -0.15): a turn in place is not clear
    room = {}
    for search in (False, True):
        pc = LocalPlannerConfig(room_search=search)
        status = local_planner_update(PlannerMemory(), occupancy=occ, pose=pose, base_velocity=np.zeros(3), goal=None,
                                      time=0.0, config=pc, params=go2).status
        assert not status.turn_clear and (status.room_xy is not None) == search
        room[search] = timed(lambda: local_planner_update(PlannerMemory(), occupancy=occ, pose=pose,
                                                          base_velocity=np.zeros(3), goal=None, time=0.0,
                                                          config=pc, params=go2))
    return [dict(name="obstacle layer: update (600 memory points)", median_s=up[0], p90_s=up[1],
                 notes=f"{len(layer.keys)} layer cells"),
            dict(name="obstacle layer: overlay on a 400 x 400 map", median_s=ov[0], p90_s=ov[1]),
            dict(name="planner tick, no goal, turn not clear: room search off", median_s=room[False][0],
                 p90_s=room[False][1]),
            dict(name="planner tick, no goal, turn not clear: room search on (one escape search)",
                 median_s=room[True][0], p90_s=room[True][1])]
