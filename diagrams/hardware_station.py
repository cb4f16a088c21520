"""The hardware station: the Go2 over the Unitree SDK and a RealSense, with the simulation
station's port names (minus the simulation-only gt_* ports), STYLE.md section 3.

  input   velocity_command   3-vector (vx, vy, wz), body frame -> SafetyFilter -> Go2Interface
  output  rgbd               RgbdFrame (RealSenseSource: pyrealsense2, aligned depth-to-colour)
  output  X_WB               RigidTransform, from the sport-mode state (odometry mapped into W)
  output  base_velocity      3-vector (vx, vy, wz), body frame
  output  lidar_scan         LidarScan (systems/robot/go2_lidar.Go2LidarSource: the L1's PointCloud2),
                             only with ``HardwareStationConfig.lidar.enabled`` (the collision monitor's)

Inside (reach them with GetSubsystemByName): "safety" (systems/safety.SafetyFilter, its
``safety_status`` port: the watchdog's faults), "go2" (systems/go2_sdk.Go2Interface, its
``go2_status`` port and ``.link``: the SDK link, the sender-thread watchdog's faults), "camera"
(systems/realsense_source.RealSenseSource), and with a segmenter configured (issue 18)
"segmentation" (systems/perception/async_segmentation.AsyncSegmentation, its
``segmentation_status`` port: latency, failures, timeouts): the exported ``rgbd`` is then its
labelled frame (the safety watchdog still reads the camera's). Run the Simulator at real-time rate 1.
Call :func:`CloseHardwareStation` (ends in StopMove) when done.

The navigator on this station runs imagination in the non-blocking ``threaded`` mode
(:func:`hardware_navigator_config`): a trigger hands the world-model job to an executor off the
Drake loop and stores only its id, so a remote FlashWorld taking seconds never stalls the loop
and never trips the Go2 link's 0.3 s command watchdog (systems/imagination/async_imagination.py).
"""

import dataclasses
import math

from pydrake.systems.framework import Diagram, DiagramBuilder

from diagrams.navigator import NavigatorConfig

from models.go2.params import load_go2_params
from scenes.scenario import Scenario
from systems.control.safety import SafetyConfig, SafetyFilter
from systems.perception.async_segmentation import AsyncSegmentation
from systems.perception.segmenters import SegmenterSpec, make_segmenter_from_spec
from systems.robot.go2_lidar import Go2LidarConfig, Go2LidarLink, Go2LidarSource
from systems.robot.go2_sdk import Go2Interface, Go2Link, Go2SdkConfig, init_dds
from systems.robot.realsense_source import RealSenseConfig, RealSenseSource, make_camera


@dataclasses.dataclass(kw_only=True)
class HardwareStationConfig:
    go2: Go2SdkConfig = dataclasses.field(default_factory=Go2SdkConfig)  # SDK link (domain, interface, rates)
    realsense: RealSenseConfig = dataclasses.field(default_factory=RealSenseConfig)  # camera source
    safety: SafetyConfig = dataclasses.field(default_factory=SafetyConfig)  # clamp + watchdog
    go2_params_file: str = ""  # go2.yaml to load; "" = models/go2/go2.yaml
    odom_at_start: bool = True  # the odometry origin is the scenario's start pose (world_from_odom)
    segmenter: SegmenterSpec = dataclasses.field(default_factory=SegmenterSpec)  # label source; kind "none" = the camera's labels
    lidar: Go2LidarConfig = dataclasses.field(default_factory=Go2LidarConfig)  # the L1's cloud (off: not subscribed)


# AsyncImagination mode on the robot: non-blocking (the job runs off the Drake loop, by job id).
HARDWARE_IMAGINATION_MODE = "threaded"


def hardware_navigator_config(config: NavigatorConfig) -> NavigatorConfig:
    """``config`` for the navigator on the hardware station: imagination in the non-blocking
    threaded mode (the simulated station keeps the reproducible ``sim_time`` default). ``wait``
    is kept: with it the robot holds still while a job is in flight, but the loop keeps sending
    commands either way."""
    return dataclasses.replace(config, imagination=dataclasses.replace(config.imagination,
                                                                       mode=HARDWARE_IMAGINATION_MODE))


def MakeHardwareStation(scenario: Scenario, config: HardwareStationConfig | None = None,
                        *, link: Go2Link | None = None, camera=None, segmenter=None,
                        segmenter_executor=None, lidar_link: Go2LidarLink | None = None) -> Diagram:
    """Builds the hardware station. ``link`` / ``camera`` / ``segmenter`` (else from
    ``config.segmenter``) / ``segmenter_executor`` / ``lidar_link`` may be injected (tests)."""
    config = config or HardwareStationConfig()
    params = load_go2_params(config.go2_params_file) if config.go2_params_file else load_go2_params()
    go2_cfg = config.go2
    if config.odom_at_start:
        go2_cfg = dataclasses.replace(go2_cfg, world_from_odom=(
            float(scenario.start.xy[0]), float(scenario.start.xy[1]), math.radians(scenario.start.yaw_deg)))
    if link is None:
        link = Go2Link(go2_cfg, params.limits)
    if camera is None:
        if config.realsense.source == "software_dds":
            init_dds(go2_cfg.domain_id, go2_cfg.interface, go2_cfg.allow_multicast)
        camera = make_camera(config.realsense)
    builder = DiagramBuilder()
    safety = builder.AddNamedSystem("safety", SafetyFilter(params.limits, config.safety))
    go2 = builder.AddNamedSystem("go2", Go2Interface(link, go2_cfg))
    cam = builder.AddNamedSystem("camera", RealSenseSource(camera, params.camera.X_BC(), config.realsense))
    builder.Connect(safety.GetOutputPort("velocity_command"), go2.GetInputPort("velocity_command"))
    builder.Connect(go2.GetOutputPort("X_WB"), cam.GetInputPort("X_WB"))
    builder.Connect(cam.GetOutputPort("rgbd"), safety.GetInputPort("rgbd"))
    builder.ExportInput(safety.GetInputPort("velocity_command_in"), "velocity_command")
    rgbd = cam.GetOutputPort("rgbd")
    segmenter = segmenter if segmenter is not None else make_segmenter_from_spec(config.segmenter)
    if segmenter is not None:
        seg = builder.AddNamedSystem("segmentation", AsyncSegmentation(segmenter, config.segmenter.stage,
                                                                       segmenter_executor))
        builder.Connect(rgbd, seg.GetInputPort("rgbd_in"))
        rgbd = seg.GetOutputPort("rgbd")
    builder.ExportOutput(rgbd, "rgbd")
    builder.ExportOutput(go2.GetOutputPort("X_WB"), "X_WB")
    builder.ExportOutput(go2.GetOutputPort("base_velocity"), "base_velocity")
    if config.lidar.enabled or lidar_link is not None:
        lidar_cfg = dataclasses.replace(config.lidar, world_from_odom=go2_cfg.world_from_odom)
        if lidar_link is None:
            init_dds(go2_cfg.domain_id, go2_cfg.interface, go2_cfg.allow_multicast)
            lidar_link = Go2LidarLink(lidar_cfg)
        lidar = builder.AddNamedSystem("lidar", Go2LidarSource(lidar_link, lidar_cfg, params.lidar))
        builder.Connect(go2.GetOutputPort("X_WB"), lidar.GetInputPort("X_WB"))
        builder.ExportOutput(lidar.GetOutputPort("lidar_scan"), "lidar_scan")
    diagram = builder.Build()
    diagram.set_name("navigation_station_hardware")
    return diagram


def CloseHardwareStation(station: Diagram) -> None:
    """Ends in StopMove and releases the camera (idempotent)."""
    station.GetSubsystemByName("go2").link.close()
    camera = station.GetSubsystemByName("camera").camera
    if hasattr(camera, "close"):
        camera.close()
    if station.HasSubsystemNamed("segmentation"):
        segmenter = station.GetSubsystemByName("segmentation").segmenter
        if hasattr(segmenter, "close"):
            segmenter.close()
