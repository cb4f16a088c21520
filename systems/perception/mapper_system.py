"""The Mapper LeafSystem: a thin wrapper around systems.perception.mapping.integrate_frame."""

from __future__ import annotations

from pydrake.common.value import AbstractValue
from pydrake.systems.framework import DiagramBuilder, EventStatus, LeafSystem, OutputPort

from systems.gaussians import Gaussians
from systems.perception.frontiers import extract_frontiers
from systems.perception.mapper_config import MapperConfig, resolve_target_id
from systems.perception.mapping import MapperState, MapStats, empty_mapper_state, integrate_frame
from systems.perception.occupancy import occupancy_map
from systems.perception.segmentation import GroundTruthSegmenter, Segmenter
from systems.perception.voxel_map import gaussians_from_voxels
from systems.types import OccupancyMap, RgbdFrame


class Mapper(LeafSystem):
    """Builds the observed map from RGB-D frames (paper: G_obs, occupancy, frontiers, detections).

    Input ports:
      rgbd (RgbdFrame): the latest frame; integrated once per new timestamp.
    Output ports (all depend on the state only, never directly on the input):
      gaussians_obs (systems.gaussians.Gaussians): observed primitives (read-only arrays).
      occupancy (OccupancyMap): UNKNOWN / FREE / OCCUPIED / NEGATIVE cells + explored mask.
      frontiers (list[systems.perception.frontiers.Frontier]): FREE-UNKNOWN boundary groups, largest first.
      detections (list[systems.perception.detections.Detection]): target tracks (``verified`` after 2 frames).
      map_stats (systems.perception.mapping.MapStats): frame counters and fault counters by kind.

    State: one abstract MapperState, updated by a periodic unrestricted update every
    ``config.update_period_s`` (offset 0). The segmenter must be stateless (both shipped ones are).
    """

    def __init__(self, config: MapperConfig | None = None, segmenter: Segmenter | None = None):
        super().__init__()
        self._config = config if config is not None else MapperConfig()
        self._segmenter = segmenter if segmenter is not None else GroundTruthSegmenter()
        self._target_id = resolve_target_id(self._config.target_category)
        self._rgbd = self.DeclareAbstractInputPort("rgbd", AbstractValue.Make(RgbdFrame()))
        self._state_index = self.DeclareAbstractState(AbstractValue.Make(empty_mapper_state(self._config)))
        self.DeclarePeriodicUnrestrictedUpdateEvent(self._config.update_period_s, 0.0, self._update)
        deps = {self.abstract_state_ticket(self._state_index)}
        self.DeclareAbstractOutputPort("gaussians_obs", lambda: AbstractValue.Make(Gaussians()),
                                       self._calc_gaussians, prerequisites_of_calc=deps)
        self.DeclareAbstractOutputPort("occupancy", lambda: AbstractValue.Make(OccupancyMap()),
                                       self._calc_occupancy, prerequisites_of_calc=deps)
        self.DeclareAbstractOutputPort("frontiers", lambda: AbstractValue.Make([]),
                                       self._calc_frontiers, prerequisites_of_calc=deps)
        self.DeclareAbstractOutputPort("detections", lambda: AbstractValue.Make([]),
                                       self._calc_detections, prerequisites_of_calc=deps)
        self.DeclareAbstractOutputPort("map_stats", lambda: AbstractValue.Make(MapStats()),
                                       self._calc_stats, prerequisites_of_calc=deps)

    @property
    def config(self) -> MapperConfig:
        return self._config

    @property
    def target_id(self) -> int:
        return self._target_id

    def describe(self) -> dict:
        """What results should record about this stage."""
        return {"segmenter": self._segmenter.describe(), "target_id": self._target_id,
                "pixel_stride": self._config.pixel_stride, "voxel_size": self._config.voxel_size}

    def get_input_port_rgbd(self):
        return self._rgbd

    def get_map_state(self, context) -> MapperState:
        """The MapperState in this system's (sub)context."""
        return context.get_abstract_state(self._state_index).get_value()

    def _update(self, context, state):
        if not self._rgbd.HasValue(context):
            return EventStatus.DidNothing()
        frame = self._rgbd.Eval(context)
        old = context.get_abstract_state(self._state_index).get_value()
        new = integrate_frame(old, frame, self._config, segmenter=self._segmenter, target_id=self._target_id)
        if new is old:
            return EventStatus.DidNothing()
        state.get_mutable_abstract_state(self._state_index).set_value(new)
        return EventStatus.Succeeded()

    def _calc_gaussians(self, context, output):
        output.set_value(gaussians_from_voxels(self.get_map_state(context).voxels))

    def _calc_occupancy(self, context, output):
        output.set_value(occupancy_map(self.get_map_state(context).grid))

    def _calc_frontiers(self, context, output):
        grid = self.get_map_state(context).grid
        output.set_value(extract_frontiers(occupancy_map(grid), self._config.frontier_min_cells, grid.bbox))

    def _calc_detections(self, context, output):
        output.set_value(list(self.get_map_state(context).detections))

    def _calc_stats(self, context, output):
        st = self.get_map_state(context).stats
        output.set_value(MapStats(**{**st.__dict__, "faults": dict(st.faults)}))


def AddMapper(builder: DiagramBuilder, config: MapperConfig | None = None, *, segmenter: Segmenter | None = None,
              rgbd_port: OutputPort | None = None, name: str = "mapper") -> Mapper:
    """Adds a Mapper to ``builder`` (connecting ``rgbd_port`` to its ``rgbd`` input if given)."""
    mapper = builder.AddNamedSystem(name, Mapper(config, segmenter))
    if rgbd_port is not None:
        builder.Connect(rgbd_port, mapper.get_input_port_rgbd())
    return mapper
