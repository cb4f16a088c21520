"""The navigator sub-diagram: the same Diagram runs on the simulation or the hardware station.

    rgbd ─► Mapper ─► ObservationValueMap ─► (FAVM) ─► WaypointSelector ─► LocalPlanner ─┐
    X_WB, base_velocity ───────────────────────────────────────────────────────────────┤
                                                             spin_command ─► CommandMux ─► velocity_command

Exported input ports: rgbd, X_WB, base_velocity. Exported outputs: velocity_command,
navigator_status, planner_status, map_stats, and (for visualisation / evaluation) the
internal results value_map, favm, navigator_state, occupancy.

The imagination stage (issue 5) plugs into the value map's candidates and the selector's
`favm` port; without it the selector runs on m̄ alone ("No Imagination").
"""

import dataclasses

from pydrake.systems.framework import Diagram, DiagramBuilder

from systems.instruction import NavigationTask, parse_instruction
from systems.language_prior import LanguagePrior
from systems.local_planner import LocalPlannerConfig
from systems.local_planner_system import LocalPlanner
from systems.mapper_system import Mapper
from systems.mapping import MapperConfig
from systems.navigator_system import (CommandMux, FavmSystem, FavmSystemParams, NavigatorParams,
                                      ObservationValueMapSystem, WaypointSelectorSystem,
                                      landmark_relevance_by_label)
from systems.go2_params import Go2Params, load_go2_params
from systems.value_map import ValueMapParams


@dataclasses.dataclass(kw_only=True)
class NavigatorConfig:
    """Everything the navigator needs besides the task (typed; loadable from YAML)."""

    navigator: NavigatorParams = dataclasses.field(default_factory=NavigatorParams)
    value_map: ValueMapParams = dataclasses.field(default_factory=ValueMapParams)
    mapper: MapperConfig = dataclasses.field(default_factory=MapperConfig)
    planner: LocalPlannerConfig = dataclasses.field(default_factory=LocalPlannerConfig)
    favm: FavmSystemParams = dataclasses.field(default_factory=FavmSystemParams)
    use_favm: bool = False  # issue 5 turns this on together with the imagination stage
    language_prior: str = "minilm"  # "minilm" (the shipped table) | "uniform" (labelled no-prior)


def make_task(target: str | None, instruction: str | None) -> NavigationTask:
    return parse_instruction(target, instruction)


def AddNavigator(builder: DiagramBuilder, task: NavigationTask, config: NavigatorConfig,
                 go2: Go2Params | None = None, segmenter=None, name: str = "navigator"):
    """Adds the navigator's systems to `builder`; returns a dict of them (not yet connected to a
    station: use MakeNavigatorDiagram for a self-contained sub-diagram)."""
    go2 = go2 or load_go2_params()
    prior = LanguagePrior.load() if config.language_prior == "minilm" else LanguagePrior.uniform()
    landmarks = [h.category_id for h in task.landmark_hints if getattr(h, "category_id", None) is not None]
    rel = landmark_relevance_by_label(prior, task.target_id, landmarks)
    mapper_cfg = dataclasses.replace(config.mapper, target_category=task.target_name)
    mapper = builder.AddNamedSystem(f"{name}_mapper", Mapper(mapper_cfg, segmenter))
    vm = builder.AddNamedSystem(f"{name}_value_map", ObservationValueMapSystem(
        dataclasses.replace(config.value_map, robot_radius=go2.planning_radius), rel,
        history_period=config.navigator.decision_period))
    sel = builder.AddNamedSystem(f"{name}_selector", WaypointSelectorSystem(config.navigator))
    planner = builder.AddNamedSystem(f"{name}_planner", LocalPlanner(config.planner, go2))
    mux = builder.AddNamedSystem(f"{name}_command_mux", CommandMux())
    builder.Connect(mapper.GetOutputPort("occupancy"), vm.GetInputPort("occupancy"))
    builder.Connect(mapper.GetOutputPort("frontiers"), vm.GetInputPort("frontiers"))
    builder.Connect(mapper.GetOutputPort("gaussians_obs"), vm.GetInputPort("gaussians_obs"))
    builder.Connect(vm.GetOutputPort("value_map"), sel.GetInputPort("value_map"))
    builder.Connect(mapper.GetOutputPort("detections"), sel.GetInputPort("detections"))
    builder.Connect(mapper.GetOutputPort("occupancy"), planner.GetInputPort("occupancy"))
    builder.Connect(sel.GetOutputPort("goal"), planner.GetInputPort("goal"))
    builder.Connect(planner.GetOutputPort("velocity_command"), mux.GetInputPort("planner_command"))
    builder.Connect(sel.GetOutputPort("spin_command"), mux.GetInputPort("spin_command"))
    systems = dict(mapper=mapper, value_map=vm, selector=sel, planner=planner, mux=mux, prior=prior)
    if config.use_favm:
        favm = builder.AddNamedSystem(f"{name}_favm", FavmSystem(config.favm, task.target_id))
        builder.Connect(vm.GetOutputPort("value_map"), favm.GetInputPort("value_map"))
        builder.Connect(mapper.GetOutputPort("gaussians_obs"), favm.GetInputPort("gaussians_obs"))
        builder.Connect(favm.GetOutputPort("favm"), sel.GetInputPort("favm"))
        systems["favm"] = favm
    return systems


def MakeNavigatorDiagram(task: NavigationTask, config: NavigatorConfig, go2: Go2Params | None = None,
                         segmenter=None) -> Diagram:
    """A self-contained navigator Diagram with exported ports (same on sim and hardware)."""
    builder = DiagramBuilder()
    s = AddNavigator(builder, task, config, go2, segmenter, name="nav")
    builder.ExportInput(s["mapper"].GetInputPort("rgbd"), "rgbd")
    x_wb = builder.ExportInput(s["value_map"].GetInputPort("X_WB"), "X_WB")
    builder.ConnectInput(x_wb, s["planner"].GetInputPort("X_WB"))
    builder.ExportInput(s["planner"].GetInputPort("base_velocity"), "base_velocity")
    builder.ExportOutput(s["mux"].GetOutputPort("velocity_command"), "velocity_command")
    builder.ExportOutput(s["selector"].GetOutputPort("navigator_status"), "navigator_status")
    builder.ExportOutput(s["selector"].GetOutputPort("navigator_state"), "navigator_state")
    builder.ExportOutput(s["selector"].GetOutputPort("goal"), "goal")
    builder.ExportOutput(s["planner"].GetOutputPort("planner_status"), "planner_status")
    builder.ExportOutput(s["mapper"].GetOutputPort("map_stats"), "map_stats")
    builder.ExportOutput(s["mapper"].GetOutputPort("occupancy"), "occupancy")
    builder.ExportOutput(s["mapper"].GetOutputPort("gaussians_obs"), "gaussians_obs")
    builder.ExportOutput(s["mapper"].GetOutputPort("detections"), "detections")
    builder.ExportOutput(s["value_map"].GetOutputPort("value_map"), "value_map")
    if "favm" in s:
        builder.ExportInput(s["favm"].GetInputPort("imagined_future"), "imagined_future")
        builder.ExportOutput(s["favm"].GetOutputPort("favm"), "favm")
    diagram = builder.Build()
    diagram.set_name("navigator")
    return diagram
