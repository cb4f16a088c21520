"""The navigation station: one factory, two worlds, the same port names (STYLE.md section 3).

``MakeNavigationStation(scenario)`` builds the simulated station: a discrete MultibodyPlant with
the scenario's scene (scenes/drake_scene.py), the Go2 sport-mode base (systems/robot/go2_plant.py),
the head RGB-D camera (systems/perception/rgbd_sensor.py) and the ground-truth monitor
(systems/sim/sim_monitors.py). Exported ports:

  input   velocity_command   3-vector (vx, vy, wz), body frame
  output  rgbd               RgbdFrame (latest camera frame, at the sensor rate)
  output  X_WB               RigidTransform, base pose (in simulation: perfect odometry)
  output  base_velocity      3-vector (vx, vy, wz), body frame
  output  lidar_scan         LidarScan (the L1 LiDAR, systems/perception/lidar.py), only with
                             ``StationConfig.lidar.enabled`` (the collision monitor's points)
  output  gt_X_WB            simulation only: true base pose
  output  gt_events          simulation only: GroundTruthEvents
  output  gt_contact_results simulation only: the plant's ContactResults

The hardware station (Go2 SDK + RealSense) exports the same non-"gt_" ports (issue 7).
"""

import dataclasses
import math

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlant, MultibodyPlantConfig
from pydrake.systems.framework import Context, Diagram, DiagramBuilder

from diagrams.meshcat_viz import AddMeshcatVisualization
from models.go2.params import load_go2_params
from scenes.drake_scene import AddScene
from scenes.geometry import Primitive, scene_primitives
from scenes.scenario import Scenario
from systems.perception.lidar import AddSimulatedLidar, SimulatedLidarConfig
from systems.perception.rgbd_sensor import AddRgbdSensor, SensorConfig
from systems.robot.go2_plant import AddGo2, SetGo2Pose
from systems.sim.sim_monitors import AddGroundTruthMonitor, MonitorConfig


@dataclasses.dataclass(kw_only=True)
class StationConfig:
    time_step: float = 0.02  # s, discrete plant step (choice justified in systems/robot/go2_plant.py)
    contact_model: str = "point"  # MultibodyPlantConfig.contact_model; box-box point contact
    discrete_contact_approximation: str = "sap"  # SAP; TAMSI is deprecated (systems/robot/go2_plant.py)
    penetration_allowance: float = 0.001  # m, sets the point-contact stiffness
    sensor: SensorConfig = dataclasses.field(default_factory=SensorConfig)  # head RGB-D camera
    lidar: SimulatedLidarConfig = dataclasses.field(default_factory=SimulatedLidarConfig)  # the L1 LiDAR (off: not built)
    monitor: MonitorConfig = dataclasses.field(default_factory=MonitorConfig)  # gt_events
    go2_params_file: str = ""  # go2.yaml to load; "" = models/go2/go2.yaml
    meshcat_publish_period: float = 0.05  # s, Meshcat visualisation rate (when meshcat is given)
    # The renderer draws one merged mesh per category instead of one shape per primitive
    # (scenes/drake_scene.AddScene merge_perception): same depth and labels, ~25 % faster frames
    # at 320x240. Only with the label-shaded colour (color_mode="render" keeps per-primitive
    # shades, so it keeps per-primitive geometry).
    merge_perception_geometry: bool = True


def _plant_config(config: StationConfig) -> MultibodyPlantConfig:
    return MultibodyPlantConfig(
        time_step=config.time_step, contact_model=config.contact_model,
        discrete_contact_approximation=config.discrete_contact_approximation,
        penetration_allowance=config.penetration_allowance)


def MakeNavigationStation(scenario: Scenario, hardware: bool = False,
                          config: StationConfig | None = None, meshcat: Meshcat | None = None,
                          prims: list[Primitive] | None = None) -> Diagram:
    """Builds the station Diagram for ``scenario`` (see the module docstring for its ports).

    ``meshcat``: if given, adds Meshcat visualisation (diagrams/meshcat_viz.py).
    ``prims``: the scene primitives, if the caller already has them (default: built here).
    The Go2 starts at ``scenario.start`` (default positions); :func:`SetInitialPose` moves it.
    """
    if hardware:
        # diagrams/hardware_station.py: Go2 SDK + RealSense + safety layer, same ports minus gt_*.
        from diagrams.hardware_station import HardwareStationConfig, MakeHardwareStation
        if config is not None and not isinstance(config, HardwareStationConfig):
            raise TypeError("hardware=True takes a HardwareStationConfig (or None) as config")
        return MakeHardwareStation(scenario, config)
    config = StationConfig() if config is None else config
    params = load_go2_params(config.go2_params_file) if config.go2_params_file else load_go2_params()
    prims = scene_primitives(scenario) if prims is None else prims

    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(_plant_config(config), builder)
    plant.set_name("plant")
    scene = AddScene(plant, scenario, prims, merge_perception=(
        config.merge_perception_geometry and config.sensor.color_mode == "shaded_labels"))
    go2 = AddGo2(builder, plant, params, scene_graph)  # finalizes the plant
    go2.joint.set_default_pose(np.asarray(scenario.start.xy, float),
                               math.radians(scenario.start.yaw_deg))

    sensor = AddRgbdSensor(builder, scene_graph, plant, params, config.sensor)
    lidar = None
    if config.lidar.enabled:
        lidar_cfg = dataclasses.replace(config.lidar, renderer_name=config.sensor.renderer_name)
        lidar = AddSimulatedLidar(builder, scene_graph, plant, params.lidar, lidar_cfg,
                                  X_WB=go2.base_state.GetOutputPort("X_WB"))
    monitor = AddGroundTruthMonitor(builder, plant, go2.base_state.GetOutputPort("X_WB"),
                                    scenario=scenario, scene=scene, config=config.monitor)

    if meshcat is not None:
        AddMeshcatVisualization(
            builder, scene_graph, meshcat, X_WC_port=sensor.sensor.body_pose_in_world_output_port(),
            K=sensor.K, width=config.sensor.width, height=config.sensor.height,
            publish_period=config.meshcat_publish_period)

    builder.ExportInput(go2.tracker.GetInputPort("velocity_command"), "velocity_command")
    builder.ExportOutput(sensor.packer.GetOutputPort("rgbd"), "rgbd")
    builder.ExportOutput(go2.base_state.GetOutputPort("X_WB"), "X_WB")
    builder.ExportOutput(go2.base_state.GetOutputPort("base_velocity"), "base_velocity")
    if lidar is not None:
        builder.ExportOutput(lidar.GetOutputPort("lidar_scan"), "lidar_scan")
    builder.ExportOutput(go2.base_state.GetOutputPort("X_WB"), "gt_X_WB")
    builder.ExportOutput(monitor.GetOutputPort("gt_events"), "gt_events")
    builder.ExportOutput(plant.get_contact_results_output_port(), "gt_contact_results")
    diagram = builder.Build()
    diagram.set_name("navigation_station")
    return diagram


def station_plant(station: Diagram) -> MultibodyPlant:
    return station.GetSubsystemByName("plant")


def SetInitialPose(station: Diagram, station_context: Context, xy, yaw: float,
                   velocity=(0.0, 0.0, 0.0)) -> None:
    """Sets the Go2 base pose (x, y, yaw in RADIANS) in a station context (the station's own
    context, which may be a subcontext of a larger diagram's).

    Call before ``Simulator.Initialize()`` so the first camera frame sees the new pose.
    """
    plant = station_plant(station)
    joint = plant.GetJointByName("go2_planar")
    SetGo2Pose(plant, station.GetMutableSubsystemContext(plant, station_context), joint, xy, yaw,
               velocity)


def SetStartPose(station: Diagram, station_context: Context, scenario: Scenario) -> None:
    """Sets the Go2 at ``scenario.start`` (xy, yaw_deg) at rest."""
    SetInitialPose(station, station_context, scenario.start.xy, math.radians(scenario.start.yaw_deg))
