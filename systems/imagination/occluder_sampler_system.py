"""LeafSystem wrapper of the occluder-aware trajectory sampler (systems/imagination/occluder_sampler.py)."""

import copy

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import DiagramBuilder, LeafSystem, OutputPort

from systems.imagination.occluder_sampler import SamplerParams, SamplerResult, check_params, sample_trajectories
from systems.types import OccupancyMap, RgbdFrame


class OccluderSampler(LeafSystem):
    """Samples left / right / over-the-top camera trajectories around the dominant occluder.

    Input ports:
      rgbd (RgbdFrame): the latest observation (depth, labels, K, X_WC).
      X_WB (RigidTransform): robot base pose; gives x_t and the heading ψ_t.
      occupancy (OccupancyMap, optional): for the lateral paths' clearance check; unconnected
        or empty means "unchecked" (said in each trajectory's reason).
    Output ports:
      trajectories (SamplerResult): computed on demand from the inputs (stateless, cached by
        Drake's cache on the input tickets).

    Bad data never raises here: no frame, no valid depth, a non-finite pose, a singular K or a
    malformed image come back as a SamplerResult with no trajectories and a reason.
    """

    def __init__(self, params: SamplerParams | None = None):
        super().__init__()
        params = copy.deepcopy(params) if params is not None else SamplerParams()
        check_params(params)  # a bad configuration is a construction error, not a runtime one
        self._params = params
        self._rgbd = self.DeclareAbstractInputPort("rgbd", AbstractValue.Make(RgbdFrame()))
        self._X_WB = self.DeclareAbstractInputPort("X_WB", AbstractValue.Make(RigidTransform()))
        self._occupancy = self.DeclareAbstractInputPort("occupancy", AbstractValue.Make(OccupancyMap()))
        self.DeclareAbstractOutputPort(
            "trajectories", lambda: AbstractValue.Make(SamplerResult()), self._calc_trajectories,
            prerequisites_of_calc={self.all_input_ports_ticket()})

    @property
    def params(self) -> SamplerParams:
        return copy.deepcopy(self._params)

    def _calc_trajectories(self, context, output):
        output.set_value(self._compute(context))

    def _compute(self, context) -> SamplerResult:
        if not self._rgbd.HasValue(context):
            return SamplerResult(reason="rgbd not connected")
        if not self._X_WB.HasValue(context):
            return SamplerResult(reason="X_WB not connected")
        frame = self._rgbd.Eval(context)
        if not isinstance(frame, RgbdFrame) or not frame.valid:
            return SamplerResult(reason="no frame")
        occ = self._occupancy.Eval(context) if self._occupancy.HasValue(context) else None
        try:
            X_WB = np.asarray(self._X_WB.Eval(context).GetAsMatrix4(), float)
            return sample_trajectories(frame, X_WB, occ, self._params)
        except Exception as e:  # noqa: BLE001 — DESIGN.md §9: report, never crash the diagram
            return SamplerResult(reason=f"bad input: {type(e).__name__}: {e}")


def AddOccluderSampler(builder: DiagramBuilder, params: SamplerParams | None = None, *,
                       rgbd: OutputPort | None = None, X_WB: OutputPort | None = None,
                       occupancy: OutputPort | None = None,
                       name: str = "occluder_sampler") -> OccluderSampler:
    """Adds an OccluderSampler, connects the given source ports, returns the system."""
    dut = builder.AddNamedSystem(name, OccluderSampler(params))
    for port_name, src in (("rgbd", rgbd), ("X_WB", X_WB), ("occupancy", occupancy)):
        if src is not None:
            builder.Connect(src, dut.GetInputPort(port_name))
    return dut
