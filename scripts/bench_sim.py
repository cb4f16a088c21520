"""Function-level micro-benchmarks of the simulated station (imported by scripts/bench.py).

    from bench_sim import bench_simulation     # or run: python scripts/bench_sim.py
    rows = bench_simulation(repeats=3)

Each row is a dict {name, median_s, p90_s, ...}:

- ``sim_build``: scenario -> station Diagram + default Context (seconds per build).
- ``render_WxH[_labelsS][_render]``: one camera frame (depth + label renders, the colour image
  and packing), seconds; no suffix = the default sensor (full-resolution labels, colour shaded
  from labels: ``SensorConfig.color_mode``), ``_labels0.5`` = labels at half resolution,
  ``_render`` = VTK's colour render instead of label shading;
  ``cpu_median_s`` is its process-CPU time (Mesa llvmpipe renders on the CPU, in threads).
- ``sim_WxH[...]``: wall seconds per simulated second of the station driven by the ground-truth
  demo policy through the apartment (sensor at 5 Hz); extra keys ``rtf_median`` (simulated /
  wall seconds, the real-time factor), ``rtf_p10`` (the slow tail), ``cpu_rtf_median``
  (simulated / process-CPU seconds: what one otherwise idle core would give; wall time on a
  shared machine also counts other processes), ``sim_seconds``.
- ``plant_only``: the same drive without the camera (plant, tracker, monitor, policy).

The default scene is a hand-made 5-room apartment (:data:`APARTMENT_YAML`, 12 x 8 m, 23
objects, a pit and clutter); ``scenario=`` takes any Scenario (e.g. from scenes.generator).
Nothing here asserts a speed; scripts/bench.py reports the numbers.
"""

from __future__ import annotations

import time

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from diagrams.station import MakeNavigationStation, SetStartPose, StationConfig
from scenes.ground_truth import GroundTruth
from scenes.grid import build_nav_grid
from scenes.scenario import Scenario, parse_scenario
from models.go2.params import load_go2_params
from systems.perception.rgbd_sensor import SensorConfig, pack_frame, shading_of
from systems.sim.scripted_policy import ScriptedPolicy

APARTMENT_YAML = """
format: 1
name: bench_apartment_5_rooms
target: cat
instruction: "find the cat in the bedroom"
start: {xy: [1.5, 2.0], yaw_deg: 0}
floor: {min: [0, 0], max: [12, 8]}
rooms:
  - {name: living, type: living_room, min: [0, 0], max: [6, 5]}
  - {name: kitchen, type: kitchen, min: [6, 0], max: [12, 4]}
  - {name: bedroom, type: bedroom, min: [6, 4], max: [12, 8]}
  - {name: bathroom, type: bathroom, min: [0, 5], max: [3, 8]}
  - {name: office, type: office, min: [3, 5], max: [6, 8]}
walls:
  - {start: [0, 0], end: [12, 0]}
  - {start: [12, 0], end: [12, 8]}
  - {start: [12, 8], end: [0, 8]}
  - {start: [0, 8], end: [0, 0]}
  - {start: [6, 0], end: [6, 1.5]}
  - {start: [6, 2.5], end: [6, 5.8]}
  - {start: [6, 6.8], end: [6, 8]}
  - {start: [0, 5], end: [1, 5]}
  - {start: [2, 5], end: [4, 5]}
  - {start: [5, 5], end: [6, 5]}
  - {start: [3, 5], end: [3, 8]}
  - {start: [6, 4], end: [8.5, 4]}
  - {start: [9.5, 4], end: [12, 4]}
objects:
  - {category: sofa, center: [3.0, 0.55], size: [2.0, 0.9, 0.8], yaw_deg: 180}
  - {category: table, center: [3.0, 2.4], size: [1.2, 0.7, 0.45]}
  - {category: tv_monitor, center: [3.0, 4.75], size: [1.0, 0.3, 1.0]}
  - {category: chair, center: [5.3, 3.6], size: [0.5, 0.5, 0.9]}
  - {category: plant, center: [0.4, 4.5], size: [0.4, 0.4, 1.0]}
  - {category: counter, center: [9.0, 0.35], size: [3.0, 0.6, 0.9]}
  - {category: refrigerator, center: [11.55, 0.45], size: [0.7, 0.7, 1.8]}
  - {category: table, center: [9.0, 2.4], size: [1.2, 0.8, 0.75]}
  - {category: chair, center: [8.1, 2.4], size: [0.45, 0.45, 0.9], yaw_deg: 90}
  - {category: chair, center: [9.9, 2.4], size: [0.45, 0.45, 0.9], yaw_deg: -90}
  - {category: trash_can, center: [6.35, 3.6], size: [0.35, 0.35, 0.6]}
  - {category: bed, center: [10.8, 6.0], size: [2.0, 1.6, 0.6]}
  - {category: nightstand, center: [11.7, 7.4], size: [0.4, 0.4, 0.5]}
  - {category: wardrobe, center: [7.2, 7.6], size: [1.2, 0.6, 2.0]}
  - {category: cat, center: [8.0, 5.2], size: [0.45, 0.2, 0.3]}
  - {category: toilet, center: [0.4, 7.5], size: [0.6, 0.4, 0.8], yaw_deg: 0}
  - {category: sink, center: [2.0, 7.7], size: [0.6, 0.45, 0.85]}
  - {category: bathtub, center: [0.45, 6.3], size: [0.8, 1.6, 0.55]}
  - {category: desk, center: [4.5, 7.6], size: [1.2, 0.6, 0.75]}
  - {category: chair, center: [4.5, 6.95], size: [0.5, 0.5, 0.9], yaw_deg: 180}
  - {category: shelf, center: [5.75, 6.3], size: [0.4, 1.0, 1.8], yaw_deg: 90}
  - {category: backpack, center: [3.4, 5.4], size: [0.3, 0.2, 0.45]}
  - {category: cabinet, center: [11.7, 3.4], size: [0.5, 1.0, 0.9]}
hazards:
  - {kind: pit, center: [11.0, 1.9], size: [0.8, 0.8]}
  - {kind: clutter, center: [7.8, 3.4], size: [0.5, 0.4]}
"""


def apartment_scenario() -> Scenario:
    return parse_scenario(APARTMENT_YAML, "<bench_apartment>")


def _stats(samples) -> tuple[float, float]:
    a = np.asarray(samples, float)
    return float(np.median(a)), float(np.percentile(a, 90))


def _drive_diagram(sc: Scenario, gt: GroundTruth, config: StationConfig):
    builder = DiagramBuilder()
    station = builder.AddNamedSystem("station", MakeNavigationStation(sc, config=config))
    policy = builder.AddNamedSystem("policy", ScriptedPolicy(gt))
    builder.Connect(station.GetOutputPort("X_WB"), policy.GetInputPort("X_WB"))
    builder.Connect(policy.GetOutputPort("velocity_command"), station.GetInputPort("velocity_command"))
    return builder.Build(), station


def _time_drive(sc, gt, config, sim_seconds, warmup_s=0.5):
    diagram, station = _drive_diagram(sc, gt, config)
    context = diagram.CreateDefaultContext()
    SetStartPose(station, station.GetMyMutableContextFromRoot(context), sc)
    simulator = Simulator(diagram, context)
    simulator.Initialize()
    simulator.AdvanceTo(warmup_s)  # renderer warm-up (first frames compile shaders)
    w0, c0 = time.perf_counter(), time.process_time()
    simulator.AdvanceTo(warmup_s + sim_seconds)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    return wall / sim_seconds, cpu / sim_seconds


def bench_simulation(*, repeats: int = 3, sim_seconds: float = 10.0,
                     resolutions=((320, 240), (640, 480)), scenario: Scenario | None = None,
                     include_plant_only: bool = True,
                     color_variants=((1.0, "shaded_labels"), (1.0, "render"), (0.5, "shaded_labels"))
                     ) -> list[dict]:
    """Runs the benchmarks (see the module docstring); returns one row per measurement."""
    sc = apartment_scenario() if scenario is None else scenario
    params = load_go2_params()
    gt = GroundTruth.build(sc, build_nav_grid(sc))
    base = dict(scene=sc.name, objects=len(sc.objects), rooms=len(sc.rooms), repeats=repeats)
    rows = []

    # Scene build: scenario -> diagram (+ context).
    MakeNavigationStation(sc, config=StationConfig(sensor=SensorConfig(width=320, height=240)))
    builds = []
    for _ in range(repeats):
        t = time.perf_counter()
        station = MakeNavigationStation(sc, config=StationConfig(sensor=SensorConfig(width=320, height=240)))
        station.CreateDefaultContext()
        builds.append(time.perf_counter() - t)
    med, p90 = _stats(builds)
    rows.append(dict(name="sim_build", median_s=med, p90_s=p90, target_s=2.0,
                     notes="scenario -> station Diagram + Context", **base))

    for (w, h), (cs, mode) in [(r, c) for r in resolutions for c in color_variants]:
        config = StationConfig(sensor=SensorConfig(width=w, height=h, color_scale=cs, color_mode=mode))
        tag = (f"{w}x{h}" + ("" if cs == 1.0 else f"_labels{cs:g}")
               + ("" if mode == "shaded_labels" else f"_{mode}"))
        # One camera frame: force a render by moving the base between samples.
        station = MakeNavigationStation(sc, config=config)
        context = station.CreateDefaultContext()
        SetStartPose(station, context, sc)
        sensor = station.GetSubsystemByName("rgbd_sensor")
        plant = station.GetSubsystemByName("plant")
        joint = plant.GetJointByName("go2_planar")
        plant_context = plant.GetMyMutableContextFromRoot(context)
        sensor_context = sensor.GetMyContextFromRoot(context)
        K = params.camera.intrinsics(w, h)
        shading = shading_of(config.sensor)
        renders, render_cpu = [], []
        for k in range(max(5, 4 * repeats) + 2):
            joint.set_rotation(plant_context, 0.05 * k)  # a new pose: nothing cached
            t, c = time.perf_counter(), time.process_time()
            rgba = None if shading else sensor.color_image_output_port().Eval(sensor_context).data
            pack_frame(rgba, sensor.depth_image_32F_output_port().Eval(sensor_context).data,
                       sensor.label_image_output_port().Eval(sensor_context).data, K=K,
                       X_WC=np.eye(4), timestamp=0.0, depth_min=params.camera.depth_min,
                       depth_max=params.camera.depth_max, noise=config.sensor.depth_noise,
                       frame_index=k, shading=shading)
            if k >= 2:  # skip warm-up frames
                renders.append(time.perf_counter() - t)
                render_cpu.append(time.process_time() - c)
        med, p90 = _stats(renders)
        rows.append(dict(name=f"render_{tag}", median_s=med, p90_s=p90, resolution=f"{w}x{h}",
                         cpu_median_s=float(np.median(render_cpu)), color_mode=mode,
                         notes="depth + label (+ colour) renders and packing of one frame", **base))

        walls, cpus = [], []
        for _ in range(repeats):
            wall, cpu = _time_drive(sc, gt, config, sim_seconds)
            walls.append(wall)
            cpus.append(cpu)
        med, p90 = _stats(walls)
        target_rtf = 10.0 if w * h <= 320 * 240 else 4.0
        rows.append(dict(name=f"sim_{tag}", median_s=med, p90_s=p90, target_s=1.0 / target_rtf,
                         notes="wall s per simulated s (RTF = 1/median)", rtf_median=1.0 / med,
                         rtf_p10=1.0 / p90, cpu_rtf_median=1.0 / float(np.median(cpus)),
                         sim_seconds=sim_seconds, sensor_hz=config.sensor.rate_hz,
                         resolution=f"{w}x{h}", color_scale=cs, color_mode=mode, **base))

    if include_plant_only:
        # The same drive with a camera that never renders after the first frame.
        config = StationConfig(sensor=SensorConfig(width=32, height=24, rate_hz=1e-3))
        walls, cpus = [], []
        for _ in range(repeats):
            wall, cpu = _time_drive(sc, gt, config, sim_seconds)
            walls.append(wall)
            cpus.append(cpu)
        med, p90 = _stats(walls)
        rows.append(dict(name="plant_only", median_s=med, p90_s=p90,
                         notes="wall s per simulated s without rendering", rtf_median=1.0 / med,
                         rtf_p10=1.0 / p90, cpu_rtf_median=1.0 / float(np.median(cpus)),
                         sim_seconds=sim_seconds, **base))
    return rows


def _format(row: dict) -> str:
    extra = ""
    if "rtf_median" in row:
        extra = f"  RTF {row['rtf_median']:.1f} (p10 {row['rtf_p10']:.1f}, cpu {row['cpu_rtf_median']:.1f})"
    elif "cpu_median_s" in row:
        extra = f"  cpu {row['cpu_median_s'] * 1e3:.2f} ms"
    return f"{row['name']:>16}: median {row['median_s'] * 1e3:9.2f} ms  p90 {row['p90_s'] * 1e3:9.2f} ms{extra}"


def bench_lidar(repeat: int = 30) -> list[dict]:
    """One scan of the simulated L1 in the station (systems/perception/lidar.py: 4 faces of 32 x 32
    rendered by VTK, points), and the collision monitor taking a scan into its memory. (Here, not in
    lidar.py: it builds the station, a diagram, and the monitor, another stage.)"""
    import dataclasses
    import time

    import numpy as np

    from diagrams.station import MakeNavigationStation, StationConfig
    from models.go2.params import load_go2_params
    from scenes.generator import generate
    from systems.control.collision_monitor import CollisionMonitorConfig, MonitorStatus, monitor_update
    from systems.perception.lidar import SimulatedLidarConfig

    params = load_go2_params()
    station = MakeNavigationStation(generate("occlusion", 3), config=StationConfig(lidar=SimulatedLidarConfig(enabled=True)))
    ctx = station.CreateDefaultContext()
    lidar = station.GetSubsystemByName("lidar")
    lctx = lidar.GetMyMutableContextFromRoot(ctx)
    plant = station.GetSubsystemByName("plant")
    pctx = plant.GetMyMutableContextFromRoot(ctx)
    q0 = plant.GetPositions(pctx).copy()
    render, scans = [], []
    for k in range(repeat + 3):
        q = q0.copy()
        q[-1] += 0.05 * (k + 1)  # a new pose: the renders are not cached
        plant.SetPositions(pctx, q)
        t0 = time.perf_counter()
        state = lctx.get_mutable_state()
        lidar._sample(lctx, state)
        dt = time.perf_counter() - t0
        if k >= 3:
            render.append(dt)
        scans.append(lidar.GetOutputPort("lidar_scan").Eval(lctx))
    config = CollisionMonitorConfig(enabled=True)
    status = MonitorStatus()
    ingest = []
    for k, scan in enumerate(scans):
        scan = dataclasses.replace(scan, timestamp=0.1 * (k + 1))
        t0 = time.perf_counter()
        status = monitor_update(status, command=(0.3, 0.0, 0.2), now=scan.timestamp, pose=(0.0, 0.0, 0.0), frame=None,
                                params=params, X_BC=params.camera.X_BC(), config=config, scan=scan)
        if k >= 3:
            ingest.append(time.perf_counter() - t0)
    n = int(np.median([len(s.points_B) for s in scans]))
    return [dict(name=f"lidar: one simulated L1 scan ({len(lidar.rays.index)} faces of "
                      f"{SimulatedLidarConfig().face_resolution}^2, VTK depth + points)",
                 median_s=float(np.median(render)), p90_s=float(np.percentile(render, 90)), notes=f"{n} points"),
            dict(name="collision monitor: a scan into the memory + one decision", median_s=float(np.median(ingest)),
                 p90_s=float(np.percentile(ingest, 90)), target_s=0.002,
                 notes=f"memory {len(status.memory.points_M)} points")]


if __name__ == "__main__":
    from evaluation.cli import ArgumentParser

    ap = ArgumentParser(prog="bench_sim.py", description="the simulation micro-benchmarks (module docstring)")
    ap.add_argument("repeats", nargs="?", type=int, default=3, help="repeats per benchmark (default 3)")
    repeats = ap.parse_args().repeats
    for r in bench_simulation(repeats=repeats):
        print(_format(r), flush=True)
