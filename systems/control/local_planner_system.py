"""LocalPlanner LeafSystem: a thin wrapper of ``systems.control.local_planner.local_planner_update``.

Every ``control_period`` (20 Hz) a periodic unrestricted update reads the inputs, calls the pure
tick function and stores its ``PlannerMemory`` (an immutable value) as the system's only
abstract state. Both outputs are read from that state (they depend on nothing else), so the
planner breaks the algebraic loop when wired in closed loop with the robot, and the command is
held between ticks.
"""


import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, Context, DiagramBuilder, LeafSystem, OutputPort, State

from models.go2.params import Go2Params, load_go2_params
from systems.control.local_planner import PlannerMemory, PlannerStatus, local_planner_update
from systems.control.planner_config import LocalPlannerConfig, NavigationGoal
from systems.types import OccupancyMap


def pose_from_X_WB(X_WB: RigidTransform) -> np.ndarray:
    """(x, y, yaw) of a base pose (B on the floor, x forward, z up); NaN entries if malformed."""
    try:
        M = np.asarray(X_WB.GetAsMatrix4(), float)
    except Exception:  # noqa: BLE001 - not a RigidTransform
        return np.full(3, math.nan)
    if not np.all(np.isfinite(M)):
        return np.full(3, math.nan)
    return np.array([M[0, 3], M[1, 3], math.atan2(M[1, 0], M[0, 0])])


class LocalPlanner(LeafSystem):
    """A* (Dijkstra) on the inflated occupancy grid + ruckig tracking + safety filter.

    Input ports:
      occupancy (OccupancyMap): the navigator's map; a new ``timestamp`` means a new map.
      X_WB (RigidTransform): base pose in W.
      base_velocity (3-vector): measured body-frame (vx, vy, wz); optional (if unconnected, the
        previous command stands in for it).
      goal (NavigationGoal): waypoint p*, or STOP / None.
    Output ports:
      velocity_command (3-vector): body-frame (vx, vy, wz), updated at 1 / control_period, held.
      planner_status (PlannerStatus).
    State: one abstract ``PlannerMemory``.
    """

    def __init__(self, config: LocalPlannerConfig | None = None, params: Go2Params | None = None):
        super().__init__()
        self._config = config if config is not None else LocalPlannerConfig()
        self._params = params if params is not None else load_go2_params()
        self._occupancy = self.DeclareAbstractInputPort(
            "occupancy", AbstractValue.Make(OccupancyMap()))
        self._X_WB = self.DeclareAbstractInputPort("X_WB", AbstractValue.Make(RigidTransform()))
        self._base_velocity = self.DeclareVectorInputPort("base_velocity", 3)
        self._goal = self.DeclareAbstractInputPort("goal", AbstractValue.Make(NavigationGoal()))
        self._memory = self.DeclareAbstractState(AbstractValue.Make(PlannerMemory()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(
            period_sec=self._config.control_period, offset_sec=0.0, update=self._update)
        state_only = {self.abstract_state_ticket(self._memory)}
        self.DeclareVectorOutputPort("velocity_command", 3, self._calc_velocity_command,
                                     prerequisites_of_calc=state_only)
        self.DeclareAbstractOutputPort(
            "planner_status", lambda: AbstractValue.Make(PlannerStatus()),
            self._calc_planner_status, prerequisites_of_calc=state_only)

    @property
    def config(self) -> LocalPlannerConfig:
        return self._config

    def _update(self, context: Context, state: State) -> None:
        missing = [port.get_name() for port in (self._occupancy, self._X_WB, self._goal)
                   if not port.HasValue(context)]
        memory = context.get_abstract_state(self._memory).get_value()
        new = local_planner_update(
            memory,
            occupancy=None if missing else self._occupancy.Eval(context),
            pose=None if missing else pose_from_X_WB(self._X_WB.Eval(context)),
            base_velocity=(self._base_velocity.Eval(context)
                           if self._base_velocity.HasValue(context) else None),
            goal=None if missing else self._goal.Eval(context),
            time=context.get_time(), config=self._config, params=self._params,
            missing_input=",".join(missing))
        state.get_mutable_abstract_state(self._memory).set_value(new)

    def _calc_velocity_command(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(context.get_abstract_state(self._memory).get_value().command)

    def _calc_planner_status(self, context: Context, output: AbstractValue) -> None:
        output.set_value(context.get_abstract_state(self._memory).get_value().status)


def AddLocalPlanner(builder: DiagramBuilder, config: LocalPlannerConfig | None = None,
                    params: Go2Params | None = None, *, occupancy: OutputPort | None = None,
                    X_WB: OutputPort | None = None, base_velocity: OutputPort | None = None,
                    goal: OutputPort | None = None, name: str = "local_planner") -> LocalPlanner:
    """Adds a LocalPlanner to ``builder``, connects the given output ports to its inputs of the
    same names, and returns it."""
    planner = builder.AddSystem(LocalPlanner(config, params))
    planner.set_name(name)
    for port, source in (("occupancy", occupancy), ("X_WB", X_WB),
                         ("base_velocity", base_velocity), ("goal", goal)):
        if source is not None:
            builder.Connect(source, planner.GetInputPort(port))
    return planner
