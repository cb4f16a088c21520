"""A GROUND-TRUTH DEMO policy for the simulated station (not the navigator).

:class:`ScriptedPolicy` reads the true scene (scenes.ground_truth.GroundTruth's geodesic field to
the target's success region) and drives the base along the steepest descent of that field,
then issues STOP once the base centre is inside the success region. It exists for demos,
Meshcat recordings and simulation benchmarks (scripts/simulate.py, scripts/bench_sim.py); it
must never be used as, or compared as, a navigation method.
"""

import dataclasses
import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, Context, LeafSystem

from scenes.ground_truth import GroundTruth, distance_to_target, geodesic_field


@dataclasses.dataclass(kw_only=True)
class ScriptedPolicyConfig:
    speed: float = 0.5  # m/s forward speed (the navigation cap)
    yaw_gain: float = 1.5  # rad/s per rad of heading error
    wz_max: float = 0.8  # rad/s
    turn_in_place_deg: float = 50.0  # heading error above which the base only turns
    lookahead_cells: int = 12  # cells of the descent path ahead used as the steering target
    stop_margin: float = 0.1  # m inside the success distance before issuing STOP
    rate_hz: float = 20.0  # command rate


def _snap_to_field(dist: np.ndarray, row: int, col: int, radius: int = 10) -> tuple[int, int] | None:
    """Nearest cell with a finite field value within ``radius`` cells, or None."""
    r0, r1 = max(0, row - radius), min(dist.shape[0], row + radius + 1)
    c0, c1 = max(0, col - radius), min(dist.shape[1], col + radius + 1)
    window = dist[r0:r1, c0:c1]
    rr, cc = np.nonzero(np.isfinite(window))
    if len(rr) == 0:
        return None
    k = int(np.argmin((rr + r0 - row) ** 2 + (cc + c0 - col) ** 2))
    return int(rr[k] + r0), int(cc[k] + c0)


def descent_path(dist: np.ndarray, start: tuple[int, int], n: int) -> list[tuple[int, int]]:
    """Up to n cells of steepest descent on a geodesic field (8-connected), from start."""
    path = [start]
    r, c = start
    for _ in range(n):
        best, best_val = None, dist[r, c]
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                rr, cc = r + dr, c + dc
                if (dr or dc) and 0 <= rr < dist.shape[0] and 0 <= cc < dist.shape[1] \
                        and dist[rr, cc] < best_val:
                    best, best_val = (rr, cc), dist[rr, cc]
        if best is None:
            break
        r, c = best
        path.append(best)
    return path


def policy_field(gt: GroundTruth, margin: float) -> np.ndarray:
    """Geodesic field (m) to the navigable cells at least ``2 * margin`` inside the success
    region (so STOP, issued ``margin`` inside, is reachable); gt.dist_to_success if none."""
    sc = gt.scenario
    centers = gt.grid.spec.cell_centers()
    deep = gt.grid.navigable & (distance_to_target(sc, centers) <= sc.success_distance - 2 * margin)
    if not deep.any():
        return gt.dist_to_success
    return geodesic_field(gt.grid.navigable, deep, gt.grid.spec.resolution)


def scripted_command(gt: GroundTruth, field: np.ndarray, xy, yaw: float,
                     cfg: ScriptedPolicyConfig) -> tuple[np.ndarray, bool]:
    """(body-frame command, stop) of the ground-truth path-following demo policy."""
    sc = gt.scenario
    xy = np.asarray(xy, float)
    d_target = float(distance_to_target(sc, xy))
    inside = d_target <= sc.success_distance - cfg.stop_margin
    spec = gt.grid.spec
    row, col = (int(v) for v in spec.world_to_cell(xy))
    cell = _snap_to_field(field, row, col)
    if inside and (cell is None or field[cell] <= 0.0 or
                   d_target <= sc.success_distance - 2 * cfg.stop_margin):
        return np.zeros(3), True
    if cell is None:  # off the navigable grid and nothing near: stand still (the runner times out)
        return np.zeros(3), False
    path = descent_path(field, cell, cfg.lookahead_cells)
    if len(path) == 1:  # at the bottom of the field
        return np.zeros(3), bool(inside)
    d = np.asarray(spec.cell_to_world(*path[-1]), float) - xy
    err = math.atan2(d[1], d[0]) - yaw
    err = math.atan2(math.sin(err), math.cos(err))
    wz = float(np.clip(cfg.yaw_gain * err, -cfg.wz_max, cfg.wz_max))
    vx = 0.0 if abs(err) > math.radians(cfg.turn_in_place_deg) else cfg.speed * math.cos(err) ** 2
    return np.array([vx, 0.0, wz]), False


class ScriptedPolicy(LeafSystem):
    """GROUND-TRUTH DEMO policy (reads the true scene; not the navigator).

    Input ports: X_WB (RigidTransform)
    Output ports: velocity_command (3-vector, body frame), stop (1-vector, 1.0 once STOP issued)
    State: discrete [vx, vy, wz, stop], updated at ``cfg.rate_hz``; STOP is latched.
    """

    def __init__(self, gt: GroundTruth, cfg: ScriptedPolicyConfig | None = None):
        super().__init__()
        self._gt = gt
        self._cfg = ScriptedPolicyConfig() if cfg is None else cfg
        self._field = policy_field(gt, self._cfg.stop_margin)
        self._X_WB = self.DeclareAbstractInputPort("X_WB", AbstractValue.Make(RigidTransform()))
        self._state = self.DeclareDiscreteState(4)
        self.DeclarePeriodicDiscreteUpdateEvent(1.0 / self._cfg.rate_hz, 0.0, self._update)
        self.DeclareVectorOutputPort("velocity_command", 3, self._calc_command, {self.xd_ticket()})
        self.DeclareVectorOutputPort("stop", 1, self._calc_stop, {self.xd_ticket()})

    def _update(self, context: Context, discrete_state):
        x = context.get_discrete_state(self._state).get_value()
        if x[3] > 0.5:  # STOP is final
            discrete_state.get_mutable_vector(self._state).SetFromVector([0, 0, 0, 1.0])
            return
        X_WB = self._X_WB.Eval(context)
        yaw = math.atan2(X_WB.rotation().matrix()[1, 0], X_WB.rotation().matrix()[0, 0])
        cmd, stop = scripted_command(self._gt, self._field, X_WB.translation()[:2], yaw, self._cfg)
        discrete_state.get_mutable_vector(self._state).SetFromVector([*cmd, 1.0 if stop else 0.0])

    def _calc_command(self, context: Context, output: BasicVector):
        output.SetFromVector(context.get_discrete_state(self._state).get_value()[:3])

    def _calc_stop(self, context: Context, output: BasicVector):
        output.SetAtIndex(0, context.get_discrete_state(self._state).get_value()[3])
