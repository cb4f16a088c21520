"""The navigator sub-diagram: the same Diagram runs on the simulation or the hardware station.

    rgbd ─► Mapper ─► ObservationValueMap ─► (FAVM) ─► WaypointSelector ─► LocalPlanner ─┐
    X_WB, base_velocity ───────────────────────────────────────────────────────────────┤
                                                             spin_command ─► CommandMux ─► velocity_command

Exported input ports: rgbd, X_WB, base_velocity. Exported outputs: velocity_command,
navigator_status, planner_status, map_stats, and (for visualisation / evaluation) the
internal results value_map, favm, navigator_state, occupancy.

With `use_favm` the imagination stage is added:

    rgbd, X_WB, occupancy ─► OccluderSampler ─► AsyncImagination (world model Φ) ─► imagined_future
    value_map + imagined_future + G_obs ─► FAVM ─► favm ─► WaypointSelector (m_aff = β m̄ + (1−β) m_FA)
    AsyncImagination.hold ─► WaypointSelector (wait for fresh future evidence, sim protocol)

Without it the selector runs on m̄ alone ("No Imagination").
"""

import dataclasses

from pydrake.systems.framework import Diagram, DiagramBuilder

from models.go2.params import Go2Params, load_go2_params
from systems.control.collision_monitor import AddCollisionMonitor, CollisionMonitorConfig
from systems.control.grid_search import reachable_clearance
from systems.control.local_planner_system import LocalPlanner
from systems.control.obstacle_layer import NearFieldObstacleLayer, ObstacleLayerConfig
from systems.control.planner_config import LocalPlannerConfig, passage_radius
from systems.control.safety import AddSafetyFilter, SafetyConfig
from systems.decision.instruction import NavigationTask, parse_instruction
from systems.decision.language_prior import LanguagePrior
from systems.decision.navigator_system import (CommandMux, FavmSystem, FavmSystemParams, NavigatorParams,
                                               ObservationValueMapSystem, WaypointSelectorSystem,
                                               landmark_relevance_by_label)
from systems.decision.value_map import ValueMapParams
from systems.decision.waypoint_selector import target_goal_radius_for
from systems.imagination.async_imagination import AsyncImagination, AsyncImaginationParams
from systems.imagination.occluder_sampler import SamplerParams
from systems.imagination.occluder_sampler_system import OccluderSampler
from systems.perception.mapper_config import MapperConfig
from systems.perception.mapper_system import Mapper


@dataclasses.dataclass(kw_only=True)
class NavigatorConfig:
    """Everything the navigator needs besides the task (typed; loadable from YAML)."""

    navigator: NavigatorParams = dataclasses.field(default_factory=NavigatorParams)
    value_map: ValueMapParams = dataclasses.field(default_factory=ValueMapParams)
    mapper: MapperConfig = dataclasses.field(default_factory=MapperConfig)
    planner: LocalPlannerConfig = dataclasses.field(default_factory=LocalPlannerConfig)
    favm: FavmSystemParams = dataclasses.field(default_factory=FavmSystemParams)
    use_favm: bool = False  # add the imagination stage (sampler, async world model, FAVM)
    sampler: SamplerParams = dataclasses.field(default_factory=SamplerParams)
    imagination: AsyncImaginationParams = dataclasses.field(default_factory=AsyncImaginationParams)
    world_model: str = "layout"  # layout | learned | oracle | noisy_oracle | none | remote (systems/imagination/world_models/registry.py)
    language_prior: str = "minilm"  # "minilm" (the shipped table) | "uniform" (labelled no-prior)
    # The last check before the robot, on raw depth points (systems/control/collision_monitor.py);
    # ``enabled`` False (default): not added, runs are as before.
    collision_monitor: CollisionMonitorConfig = dataclasses.field(default_factory=CollisionMonitorConfig)


def make_task(target: str | None, instruction: str | None) -> NavigationTask:
    return parse_instruction(target, instruction)


def AddNavigator(builder: DiagramBuilder, task: NavigationTask, config: NavigatorConfig,
                 go2: Go2Params | None = None, segmenter=None, name: str = "navigator", world_model=None,
                 scenario=None, *, world_model_factory=None, imagination_executor=None):
    """Adds the navigator's systems to `builder`; returns a dict of them. Connect the station with
    ConnectNavigator (or use MakeNavigatorDiagram for a self-contained sub-diagram).

    `world_model`: a WorldModel instance, or None to build `config.world_model` from the registry;
    `scenario` is needed only by the simulation-only oracle world models (upper bounds).
    `world_model_factory`: makes a fresh instance to replace one a hung imagination job still holds
    (default: the registry's, when `world_model` is None; none for a given instance).
    `imagination_executor`: runs the jobs of the threaded (non-blocking) imagination mode
    (default: systems.imagination.async_imagination.ThreadedExecutor; tests pass a fake one)."""
    go2 = go2 or load_go2_params()
    prior = LanguagePrior.load() if config.language_prior == "minilm" else LanguagePrior.uniform()
    landmarks = [h.category_id for h in task.landmark_hints if getattr(h, "category_id", None) is not None]
    rel = landmark_relevance_by_label(prior, task.target_id, landmarks)
    mapper_cfg = dataclasses.replace(config.mapper, target_category=task.target_name)
    mapper = builder.AddNamedSystem(f"{name}_mapper", Mapper(mapper_cfg, segmenter))
    # Robot sizes from the one footprint (models/go2): the value map's candidates and the selector's
    # target goal radius keep the clearance the planner can reach (circumscribed radius + margins).
    clearance = reachable_clearance(go2.planning_radius, config.mapper.grid_resolution, config.planner)
    passage = reachable_clearance(passage_radius(config.planner, go2), config.mapper.grid_resolution, config.planner)
    nav = config.navigator
    vm = builder.AddNamedSystem(f"{name}_value_map", ObservationValueMapSystem(
        dataclasses.replace(config.value_map, robot_radius=clearance, passage_radius=passage), rel,
        history_period=nav.decision_period, period=nav.decision_period, offset_s=nav.value_map_offset_s))
    selector = config.navigator.selector
    selector = dataclasses.replace(selector, target_goal_radius=target_goal_radius_for(selector, config.mapper.grid_resolution,
                                                                                       clearance),
                                   approach_clearance=(selector.approach_clearance if selector.approach_clearance is not None
                                                       else clearance))
    # With the collision monitor's obstacle layer the planner's turn check sees what the monitor
    # sees; a turn it refuses is then made after walking to where the box can turn (make_room).
    cm = config.collision_monitor
    layered = cm.enabled and cm.planner_layer
    sel = builder.AddNamedSystem(f"{name}_selector", WaypointSelectorSystem(
        dataclasses.replace(config.navigator, selector=selector, make_room=config.navigator.make_room or layered)))
    planner_cfg = dataclasses.replace(config.planner, room_search=True) if layered else config.planner
    planner = builder.AddNamedSystem(f"{name}_planner", LocalPlanner(planner_cfg, go2))
    mux = builder.AddNamedSystem(f"{name}_command_mux", CommandMux())
    builder.Connect(mapper.GetOutputPort("occupancy"), vm.GetInputPort("occupancy"))
    builder.Connect(mapper.GetOutputPort("frontiers"), vm.GetInputPort("frontiers"))
    builder.Connect(mapper.GetOutputPort("gaussians_obs"), vm.GetInputPort("gaussians_obs"))
    builder.Connect(vm.GetOutputPort("value_map"), sel.GetInputPort("value_map"))
    builder.Connect(mapper.GetOutputPort("detections"), sel.GetInputPort("detections"))
    layer = None
    if layered:  # the planner's map: the camera map + the monitor's near points
        layer = builder.AddNamedSystem(f"{name}_obstacle_layer", NearFieldObstacleLayer(ObstacleLayerConfig(
            radius=cm.planner_layer_radius, travel_m=cm.planner_layer_travel_m, resolution=config.mapper.grid_resolution,
            max_jump_m=cm.max_odometry_jump, period=cm.period)))
        builder.Connect(mapper.GetOutputPort("occupancy"), layer.GetInputPort("occupancy"))
        builder.Connect(layer.GetOutputPort("occupancy"), planner.GetInputPort("occupancy"))
    else:
        builder.Connect(mapper.GetOutputPort("occupancy"), planner.GetInputPort("occupancy"))
    builder.Connect(sel.GetOutputPort("goal"), planner.GetInputPort("goal"))
    builder.Connect(planner.GetOutputPort("planner_status"), sel.GetInputPort("planner_status"))
    builder.Connect(planner.GetOutputPort("velocity_command"), mux.GetInputPort("planner_command"))
    builder.Connect(sel.GetOutputPort("spin_command"), mux.GetInputPort("spin_command"))
    systems = dict(mapper=mapper, value_map=vm, selector=sel, planner=planner, mux=mux, prior=prior, go2=go2, name=name,
                   collision_monitor_config=config.collision_monitor, obstacle_layer=layer,
                   rgbd_inputs=[mapper.GetInputPort("rgbd")],
                   X_WB_inputs=[vm.GetInputPort("X_WB"), planner.GetInputPort("X_WB")],
                   base_velocity_inputs=[planner.GetInputPort("base_velocity")])
    if config.use_favm:
        if world_model is None:
            from systems.imagination.world_models.registry import make_world_model

            if world_model_factory is None:
                def world_model_factory():
                    return make_world_model(config.world_model, None, scenario)
            world_model = world_model_factory()
        sampler = builder.AddNamedSystem(f"{name}_occluder_sampler", OccluderSampler(
            dataclasses.replace(config.sampler)))
        imag = builder.AddNamedSystem(f"{name}_imagination", AsyncImagination(
            world_model, config.imagination, text_prompt=task.raw or task.target_name,
            world_model_factory=world_model_factory, executor=imagination_executor))
        favm = builder.AddNamedSystem(f"{name}_favm", FavmSystem(
            config.favm, task.target_id, period=nav.decision_period, offset_s=nav.favm_offset_s))
        builder.Connect(mapper.GetOutputPort("occupancy"), sampler.GetInputPort("occupancy"))
        builder.Connect(sampler.GetOutputPort("trajectories"), imag.GetInputPort("trajectories"))
        builder.Connect(mapper.GetOutputPort("gaussians_obs"), imag.GetInputPort("gaussians_obs"))
        builder.Connect(mapper.GetOutputPort("occupancy"), imag.GetInputPort("occupancy"))
        builder.Connect(mapper.GetOutputPort("detections"), imag.GetInputPort("detections"))
        builder.Connect(imag.GetOutputPort("imagined_future"), favm.GetInputPort("imagined_future"))
        # P_t over the fused map: imagined navigable floor adds candidates (paper Eq. 6: g in G_nav).
        builder.Connect(imag.GetOutputPort("imagined_future"), vm.GetInputPort("imagined_future"))
        builder.Connect(imag.GetOutputPort("hold"), sel.GetInputPort("hold"))
        builder.Connect(vm.GetOutputPort("value_map"), favm.GetInputPort("value_map"))
        builder.Connect(mapper.GetOutputPort("gaussians_obs"), favm.GetInputPort("gaussians_obs"))
        builder.Connect(favm.GetOutputPort("favm"), sel.GetInputPort("favm"))
        systems.update(favm=favm, sampler=sampler, imagination=imag, world_model=world_model)
        systems["rgbd_inputs"] += [sampler.GetInputPort("rgbd"), imag.GetInputPort("rgbd")]
        systems["X_WB_inputs"] += [sampler.GetInputPort("X_WB"), imag.GetInputPort("X_WB")]
    return systems


def ConnectNavigator(builder: DiagramBuilder, nav: dict, *, rgbd, X_WB, base_velocity, velocity_command=None,
                     safety: bool = True, safety_config: SafetyConfig | None = None, lidar_scan=None):
    """Wires station output ports (or exported inputs' sources) into the navigator's inputs.

    With ``velocity_command``, the command passes, in this fixed order, through the
    CollisionMonitor (systems/control/collision_monitor.py; only when the navigator config's
    ``collision_monitor.enabled``; named ``{name}_collision_monitor``, returned in
    ``nav["collision_monitor"]``, on the simulated and the hardware station alike) and, with
    ``safety`` (default), a systems/safety.SafetyFilter (go2.yaml clamp + 0.5 s camera-frame watchdog; in feedthrough
    mode, so a fault-free simulation run is unchanged) named ``{name}_safety``, returned in
    ``nav["safety"]`` (its ``safety_status`` port counts the faults). The hardware station has
    its own filter inside: pass ``safety=False`` there. ``lidar_scan``: the station's L1 LiDAR
    scans, for the monitor (None: the monitor has the camera only)."""
    for port in nav["rgbd_inputs"]:
        builder.Connect(rgbd, port)
    for port in nav["X_WB_inputs"]:
        builder.Connect(X_WB, port)
    for port in nav["base_velocity_inputs"]:
        builder.Connect(base_velocity, port)
    if velocity_command is None:
        return
    command = nav["mux"].GetOutputPort("velocity_command")
    cm_config = nav.get("collision_monitor_config")
    if cm_config is not None and cm_config.enabled:
        monitor = AddCollisionMonitor(builder, nav["go2"], cm_config, command=command, rgbd=rgbd, X_WB=X_WB,
                                      lidar_scan=lidar_scan if cm_config.use_lidar else None,
                                      name=f"{nav['name']}_collision_monitor")
        nav["collision_monitor"] = monitor
        if nav.get("obstacle_layer") is not None:
            builder.Connect(monitor.GetOutputPort("collision_monitor_status"),
                            nav["obstacle_layer"].GetInputPort("collision_monitor_status"))
        command = monitor.GetOutputPort("velocity_command")
    if safety:
        cfg = safety_config or SafetyConfig(feedthrough=True)
        filt = AddSafetyFilter(builder, nav["go2"].limits, cfg, command=command, rgbd=rgbd,
                               name=f"{nav['name']}_safety")
        nav["safety"] = filt
        command = filt.GetOutputPort("velocity_command")
    builder.Connect(command, velocity_command)


def MakeNavigatorDiagram(task: NavigationTask, config: NavigatorConfig, go2: Go2Params | None = None,
                         segmenter=None, world_model=None, scenario=None) -> Diagram:
    """A self-contained navigator Diagram with exported ports (same on sim and hardware)."""
    builder = DiagramBuilder()
    s = AddNavigator(builder, task, config, go2, segmenter, name="nav", world_model=world_model,
                     scenario=scenario)
    for port_name, key in (("rgbd", "rgbd_inputs"), ("X_WB", "X_WB_inputs"),
                           ("base_velocity", "base_velocity_inputs")):
        index = builder.ExportInput(s[key][0], port_name)
        for port in s[key][1:]:
            builder.ConnectInput(index, port)
    command = s["mux"].GetOutputPort("velocity_command")
    if config.collision_monitor.enabled:  # the same fixed place as in ConnectNavigator: after the mux
        monitor = AddCollisionMonitor(builder, s["go2"], config.collision_monitor, command=command,
                                      name="nav_collision_monitor")
        for port_name in ("rgbd", "X_WB"):
            builder.ConnectInput(port_name, monitor.GetInputPort(port_name))
        if config.collision_monitor.use_lidar:  # optional: left unconnected, the monitor has the camera only
            builder.ExportInput(monitor.GetInputPort("lidar_scan"), "lidar_scan")
        if s["obstacle_layer"] is not None:
            builder.Connect(monitor.GetOutputPort("collision_monitor_status"),
                            s["obstacle_layer"].GetInputPort("collision_monitor_status"))
        command = monitor.GetOutputPort("velocity_command")
        builder.ExportOutput(monitor.GetOutputPort("collision_monitor_status"), "collision_monitor_status")
    builder.ExportOutput(command, "velocity_command")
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
        builder.ExportOutput(s["favm"].GetOutputPort("favm"), "favm")
        builder.ExportOutput(s["imagination"].GetOutputPort("imagined_future"), "imagined_future")
        builder.ExportOutput(s["imagination"].GetOutputPort("imagination_status"), "imagination_status")
        builder.ExportOutput(s["sampler"].GetOutputPort("trajectories"), "trajectories")
    diagram = builder.Build()
    diagram.set_name("navigator")
    return diagram
