"""Episode runner: one scenario, one variant, to its outcome (DESIGN.md section 6).

    result = run_episode(scenario, EpisodeConfig(variant="no_imagination"))
    result = run_episode(load_hm3d_episode(file, scenes_dir), cfg)   # an HM3D episode (scenes/hm3d.py)

Builds the simulation station and the navigator sub-diagram in one Diagram, advances one
decision step (0.5 s) at a time until the navigator issues STOP, the base enters a hazard, or
``max_steps`` pass, and returns a flat dict of the DESIGN.md metrics plus run information
(faults by stage, segmenter, world model, ...). Nothing escapes: a failure mid-episode becomes
outcome "error" with a message and the metrics of what ran.

The world of an episode (:class:`SimWorld`, :func:`sim_world`) is a procedural or file scenario
(primitives, GT grid and oracle scene all from ``scene_primitives``) or an HM3D episode
(``scenes.hm3d.Hm3dEpisode``: its category meshes plus collision proxies, the mesh-derived GT grid,
and its labelled mesh for the oracles).

Only this module (evaluation) reads ground truth; the navigator sees the station's ports.
"""

import dataclasses
import math
import time
import traceback
import zlib
from pathlib import Path

import numpy as np
import yaml
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from diagrams.navigator import AddNavigator, ConnectNavigator, NavigatorConfig, make_task
from diagrams.station import MakeNavigationStation, SetStartPose, StationConfig
from evaluation.metrics import episode_metrics
from models.go2.params import load_go2_params
from scenes.grid import build_nav_grid, ground_truth_radius
from scenes.ground_truth import GroundTruth
from scenes.scenario import Scenario
from systems.control.collision_monitor import CollisionMonitorConfig, load_collision_monitor_config
from systems.decision.navigator_system import NavigatorParams
from systems.perception.rgbd_sensor import SensorConfig

STEP_S = 0.5  # one decision step of simulated time
PATH_SAMPLE_S = 0.1  # executed path sampled at this period for path length
# The paper's Table 2 rows (full = N=3, β=0.5) and the baselines.
IMAGINATION_VARIANTS = ("full", "n1", "n5", "beta02", "beta08", "no_E", "no_S", "no_R")
NAVIGATOR_VARIANTS = ("no_imagination", "frontier", "random") + IMAGINATION_VARIANTS
VARIANTS = NAVIGATOR_VARIANTS + ("scripted",)
WORLD_MODELS = ("layout", "oracle", "noisy_oracle", "none", "remote", "learned")


@dataclasses.dataclass(kw_only=True)
class EpisodeConfig:
    variant: str = "no_imagination"  # see VARIANTS
    max_steps: int | None = None  # None: the scenario's max_steps
    width: int = 320  # camera resolution of the episode
    height: int = 240
    color_scale: float = 1.0  # colour/label render scale (systems/rgbd_sensor.SensorConfig.color_scale)
    color_mode: str = "shaded_labels"  # colour image source (SensorConfig.color_mode)
    seed: int = 0  # seeds the random policy, sensor noise and stochastic world models
    station: StationConfig | None = None  # None: defaults with the resolution above
    navigator: NavigatorConfig | None = None  # None: the variant's preset
    segmenter: str = "ground_truth"  # one of EPISODE_SEGMENTERS: the renderer's labels, or NoisySegmenter at its defaults
    faults: list[str] = dataclasses.field(default_factory=list)  # fault injection, e.g. "nan_depth@5" (systems/sim/fault_injection.py)
    world_model: str = "layout"  # imagination variants only: layout | learned | oracle | noisy_oracle | none
    # imagination latency in sim time (systems/imagination/latency.py): "modelled" (the backend's figure;
    # deterministic), "flashworld" (the paper's 3 s per trajectory), "fixed:SECONDS" per trajectory, or
    # "measured" (this host's wall time: latency studies only, the outcome then depends on the machine)
    latency: str = "modelled"
    wait: bool = True  # the robot waits for fresh future evidence (paper's simulation protocol)
    # The world model's config dataclass (registry.config_type(world_model), e.g. a NoisyOracleConfig
    # of the fidelity sweep); None = the registry's default config.
    world_model_config: object = None
    # Record what the navigator sees and commands into this folder (systems/robot/recording.py; replay
    # with scripts/replay.py); "" = no recording. record_metadata goes into its header.json.
    record_data: str = ""
    record_metadata: dict = dataclasses.field(default_factory=dict)
    # Record a per-decision-step trace (evaluation/trace.py): result["trace"] is then an
    # EpisodeTrace object (not JSON: callers pop it and save it, e.g. trace.save(path)).
    trace: bool = False
    # The collision monitor (systems/control/collision_monitor.py): "" = the navigator config's own
    # (CollisionMonitorConfig.enabled, off by default), "on" (defaults, enabled), "off", or a YAML
    # file of CollisionMonitorConfig fields (enabled unless the file says otherwise).
    collision_monitor: str = ""


# The segmenters an episode can map with (EpisodeConfig.segmenter, scripts/evaluate.py --segmenter).
EPISODE_SEGMENTERS = ("ground_truth", "noisy")


@dataclasses.dataclass(kw_only=True)
class SimWorld:
    """What one simulated episode is built from."""

    scenario: Scenario  # start, target, success region, step budget
    prims: list | None  # station geometry (None: scene_primitives(scenario))
    nav_grid: object  # scenes.grid.NavGrid: ground truth (reachability, shortest path, SPL)
    oracle_scene: object  # what the simulation-only oracle world models ray-cast


def sim_world(scene, robot_radius: float) -> SimWorld:
    """The :class:`SimWorld` of a Scenario or of an ``scenes.hm3d.Hm3dEpisode``."""
    if isinstance(scene, Scenario):
        return SimWorld(scenario=scene, prims=None, nav_grid=build_nav_grid(scene, robot_radius=robot_radius),
                        oracle_scene=scene)
    from scenes.hm3d import Hm3dEpisode

    if isinstance(scene, Hm3dEpisode):
        grid = scene.nav_grid(robot_radius=robot_radius)
        return SimWorld(scenario=scene.scenario, prims=scene.sim_primitives(grid), nav_grid=grid,
                        oracle_scene=scene.mesh)
    raise TypeError(f"run_episode takes a Scenario or an Hm3dEpisode, not {type(scene).__name__}")


def random_policy_seed(seed: int, scenario_name: str) -> int:
    """Seed of the `random` policy for one episode: a stable mix of the run seed and the name."""
    return (int(seed) * 1_000_003 + zlib.crc32(scenario_name.encode())) % (2 ** 31)


def parse_latency(text: str) -> dict:
    """AsyncImaginationParams fields of a latency spec: modelled | flashworld | measured | fixed:SECONDS."""
    if text in ("modelled", "flashworld", "measured"):
        return dict(latency=text)
    if text.startswith("fixed:"):
        try:
            seconds = float(text[6:])
        except ValueError:
            seconds = math.nan
        if seconds >= 0:
            return dict(latency="fixed", fixed_latency_per_trajectory_s=seconds)
    raise ValueError(f"latency {text!r}: expected modelled, flashworld, measured or fixed:SECONDS (>= 0)")


def navigator_config_for_variant(variant: str, seed: int = 0, *, world_model: str = "layout",
                                 latency: str = "modelled", wait: bool = True) -> NavigatorConfig:
    """The NavigatorConfig of a named variant (one flag each, paper Table 2)."""
    if variant not in NAVIGATOR_VARIANTS:
        raise ValueError(f"unknown navigator variant {variant!r}; known: {', '.join(VARIANTS)}")
    policy = {"frontier": "frontier", "random": "random"}.get(variant, "value_map")
    cfg = NavigatorConfig(navigator=NavigatorParams(policy=policy, random_seed=seed))
    if variant not in IMAGINATION_VARIANTS:
        return cfg
    if world_model not in WORLD_MODELS:
        raise ValueError(f"unknown world model {world_model!r}; known: {', '.join(WORLD_MODELS)}")
    imag = dataclasses.replace(cfg.imagination, wait=wait, seed=seed)
    imag = dataclasses.replace(imag, **parse_latency(latency))
    if variant == "n1":
        imag = dataclasses.replace(imag, trajectory_selection="n1")
    elif variant == "n5":
        imag = dataclasses.replace(imag, trajectory_selection="n5")
    sel = cfg.navigator.selector
    if variant == "beta02":
        sel = dataclasses.replace(sel, beta=0.2)
    elif variant == "beta08":
        sel = dataclasses.replace(sel, beta=0.8)
    favm = dataclasses.replace(cfg.favm, use_S=variant != "no_S", use_E=variant != "no_E", use_R=variant != "no_R")
    return dataclasses.replace(cfg, use_favm=True, imagination=imag, favm=favm, world_model=world_model,
                               navigator=dataclasses.replace(cfg.navigator, selector=sel))


def collision_monitor_config_of(spec: str) -> CollisionMonitorConfig:
    """The CollisionMonitorConfig of a --collision-monitor value: on | off | a YAML file (a file's
    monitor is enabled unless it says ``enabled: false``); ValueError names a bad value."""
    text = str(spec).strip()
    if text == "on":
        return CollisionMonitorConfig(enabled=True)
    if text == "off":
        return CollisionMonitorConfig(enabled=False)
    path = Path(text)
    if not path.is_file():
        raise ValueError(f"collision monitor {spec!r}: expected on, off or a YAML file of "
                         "CollisionMonitorConfig fields")
    raw = yaml.safe_load(path.read_text()) or {}
    if not isinstance(raw, dict):
        raise ValueError(f"collision monitor file {spec}: expected a mapping of CollisionMonitorConfig fields")
    raw.setdefault("enabled", True)
    try:
        return load_collision_monitor_config(data=yaml.safe_dump(raw))
    except RuntimeError as e:  # yaml_load_typed: an unknown key or a wrong type
        raise ValueError(f"collision monitor file {spec}: {e}") from None


def _base_result(scenario: Scenario, cfg: EpisodeConfig) -> dict:
    return dict(scenario=scenario.name, variant=cfg.variant, outcome="error", success=False, spl=0.0,
                dtg_m=float("nan"), path_length_m=0.0, shortest_path_m=float("nan"), steps=0, sim_time_s=0.0,
                wall_time_s=0.0, collisions=0, hazard_entries=0, triggers=0, latency_per_trigger_s=0.0,
                wait_ratio=0.0, waypoint_change_rate=0.0, message="")


def run_episode(scenario, cfg: EpisodeConfig | None = None, *, meshcat=None, record: str | None = None,
                realtime_rate: float = 0.0) -> dict:
    """Runs one episode of a Scenario or an ``scenes.hm3d.Hm3dEpisode``; returns the result dict
    (never raises for failures inside the episode)."""
    cfg = cfg or EpisodeConfig()
    wall0 = time.perf_counter()
    out = _base_result(getattr(scenario, "scenario", scenario), cfg)
    connect, hook = ConnectNavigator, None
    if cfg.record_data:
        from systems.robot.recording import RecordingHook
        connect = hook = RecordingHook(ConnectNavigator, cfg.record_data, dict(cfg.record_metadata))
    result = out
    try:
        result = _run(scenario, cfg, out, wall0, meshcat, record, realtime_rate, connect)
    except Exception as e:  # noqa: BLE001 - an episode failure is a result, not a crash
        out.update(outcome="error", message=f"{type(e).__name__}: {e}",
                   traceback=traceback.format_exc(limit=8), wall_time_s=time.perf_counter() - wall0)
    finally:
        if hook is not None:  # the recording is closed (index written) whatever happened
            hook.close({k: result.get(k) for k in ("outcome", "steps", "decisions", "spl", "sim_time_s")})
            if hook.recorder is not None:
                result["recording"] = hook.recorder.summary()
    return result


def _run(scene, cfg, out, wall0, meshcat, record, realtime_rate, connect=ConnectNavigator) -> dict:
    go2 = load_go2_params()
    world = sim_world(scene, ground_truth_radius(go2.footprint))  # the metric's grid (issue 13)
    scenario = world.scenario
    gt = GroundTruth.build(scenario, world.nav_grid)
    station_cfg = cfg.station or StationConfig(sensor=SensorConfig(width=cfg.width, height=cfg.height,
                                                                   color_scale=cfg.color_scale,
                                                                   color_mode=cfg.color_mode))
    cm_cfg = (collision_monitor_config_of(cfg.collision_monitor) if cfg.collision_monitor
              else cfg.navigator.collision_monitor if cfg.navigator is not None else None)
    if cm_cfg is not None and cm_cfg.enabled and cm_cfg.use_lidar and not station_cfg.lidar.enabled:
        # The monitor's L1 LiDAR (systems/perception/lidar.py): built only for it (a run without the
        # monitor renders exactly as before).
        station_cfg = dataclasses.replace(station_cfg, lidar=dataclasses.replace(station_cfg.lidar, enabled=True))
    if record and meshcat is None:
        from diagrams.meshcat_viz import MakeLocalMeshcat
        meshcat = MakeLocalMeshcat()

    builder = DiagramBuilder()
    station = builder.AddNamedSystem("station", MakeNavigationStation(scenario, config=station_cfg, meshcat=meshcat,
                                                                     prims=world.prims))
    nav = None
    scripted = None
    if cfg.variant == "scripted":
        from systems.sim.scripted_policy import ScriptedPolicy
        scripted = builder.AddNamedSystem("policy", ScriptedPolicy(gt))
        builder.Connect(station.GetOutputPort("X_WB"), scripted.GetInputPort("X_WB"))
        builder.Connect(scripted.GetOutputPort("velocity_command"), station.GetInputPort("velocity_command"))
        out["variant_note"] = "ground-truth scripted demo (not a navigator)"
    else:
        # The random floor draws per episode: seeded by (seed, scenario name), so it does not
        # STOP at the same decision in every episode of a suite (all share seed 0 by default).
        nav_seed = cfg.seed if cfg.variant != "random" else random_policy_seed(cfg.seed, scenario.name)
        nav_cfg = cfg.navigator or navigator_config_for_variant(cfg.variant, nav_seed, world_model=cfg.world_model,
                                                                latency=cfg.latency, wait=cfg.wait)
        if cfg.collision_monitor:
            nav_cfg = dataclasses.replace(nav_cfg, collision_monitor=collision_monitor_config_of(cfg.collision_monitor))
        task = make_task(scenario.target, scenario.instruction)
        segmenter = None
        if cfg.segmenter == "noisy":
            from systems.perception.segmentation import NoisySegmenter, NoisySegmenterConfig
            segmenter = NoisySegmenter(NoisySegmenterConfig(), seed=cfg.seed)
        elif cfg.segmenter not in EPISODE_SEGMENTERS:
            raise ValueError(f"unknown segmenter {cfg.segmenter!r}; known: {', '.join(EPISODE_SEGMENTERS)}")
        world_model = world_model_factory = None
        if nav_cfg.use_favm and cfg.world_model_config is not None:
            from systems.imagination.world_models.registry import make_world_model

            def world_model_factory():  # also replaces an instance a hung job still holds
                return make_world_model(nav_cfg.world_model, cfg.world_model_config, world.oracle_scene)
            world_model = world_model_factory()
            out["world_model_config"] = dataclasses.asdict(cfg.world_model_config)
        nav = AddNavigator(builder, task, nav_cfg, go2, segmenter, name="nav", world_model=world_model,
                           scenario=world.oracle_scene, world_model_factory=world_model_factory)
        rgbd_port, pose_port = station.GetOutputPort("rgbd"), station.GetOutputPort("X_WB")
        if cfg.faults:
            from systems.sim.fault_injection import PoseFaultInjector, RgbdFaultInjector, parse_fault
            windows = [parse_fault(f) for f in cfg.faults]
            frame_inj = builder.AddNamedSystem("rgbd_faults", RgbdFaultInjector(windows))
            pose_inj = builder.AddNamedSystem("pose_faults", PoseFaultInjector(windows))
            builder.Connect(rgbd_port, frame_inj.GetInputPort("rgbd_in"))
            builder.Connect(pose_port, pose_inj.GetInputPort("X_WB_in"))
            rgbd_port, pose_port = frame_inj.GetOutputPort("rgbd"), pose_inj.GetOutputPort("X_WB")
            out["injected_faults"] = list(cfg.faults)
        lidar_port = station.GetOutputPort("lidar_scan") if station.HasOutputPort("lidar_scan") else None
        connect(builder, nav, rgbd=rgbd_port, X_WB=pose_port, base_velocity=station.GetOutputPort("base_velocity"),
                velocity_command=station.GetInputPort("velocity_command"), lidar_scan=lidar_port)
        if nav_cfg.use_favm:
            wm = nav["world_model"]
            out["world_model"] = getattr(wm, "name", cfg.world_model)
            out["is_oracle"] = bool(getattr(wm, "is_oracle", False))
            out["latency_model"] = cfg.latency
            out["wait"] = cfg.wait
        out["segmenter"] = nav["mapper"].describe() if hasattr(nav["mapper"], "describe") else {}
        out["language_prior"] = getattr(nav["prior"], "source", "")
        out["target"] = task.target_name
        if meshcat is not None:
            from systems.decision.navigator_viz import AddNavigatorVisualizer
            AddNavigatorVisualizer(builder, meshcat, nav)
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    station_ctx = station.GetMyMutableContextFromRoot(context)
    SetStartPose(station, station_ctx, scenario)
    recorder = None
    if meshcat is not None:
        from diagrams.meshcat_viz import MeshcatRecorder, look_at_scene
        look_at_scene(meshcat, *scenario.floor_rect())
        recorder = MeshcatRecorder(meshcat, frames_per_second=1.0 / station_cfg.meshcat_publish_period)
        recorder.start()
    simulator = Simulator(diagram, context)
    if realtime_rate > 0:
        simulator.set_target_realtime_rate(realtime_rate)
    simulator.Initialize()

    max_steps = scenario.max_steps if cfg.max_steps is None else int(cfg.max_steps)
    xy = [np.array(scenario.start.xy, float)]
    stopped = hazard = False
    steps = 0
    sub = max(1, int(round(STEP_S / PATH_SAMPLE_S)))
    events = station.GetOutputPort("gt_events").Eval(station_ctx)
    message = ""
    max_speed = 0.0
    tracer = None
    if cfg.trace:  # read-only port Evals, one row per step (evaluation/trace.py)
        from evaluation.trace import TraceRecorder
        tracer = TraceRecorder(gt=gt, station=station, context=context, nav=nav, scripted=scripted)
    try:
        while steps < max_steps:
            for k in range(sub):
                simulator.AdvanceTo(steps * STEP_S + (k + 1) * STEP_S / sub)
                xy.append(station.GetOutputPort("gt_X_WB").Eval(station_ctx).translation()[:2].copy())
                v = station.GetOutputPort("base_velocity").Eval(station_ctx)
                max_speed = max(max_speed, float(np.hypot(v[0], v[1])))
            steps += 1
            events = station.GetOutputPort("gt_events").Eval(station_ctx)
            if tracer is not None:
                tracer.sample(events)
            if events.in_hazard:
                hazard = True
                break
            if scripted is not None:
                if scripted.GetOutputPort("stop").Eval(scripted.GetMyContextFromRoot(context))[0] > 0.5:
                    stopped = True
                    break
            else:
                status = nav["selector"].GetOutputPort("navigator_status").Eval(
                    nav["selector"].GetMyContextFromRoot(context))
                if status.stop:
                    stopped = True
                    break
    except Exception as e:  # noqa: BLE001 - mid-episode failure: keep what ran
        message = f"{type(e).__name__}: {e}"
        out["traceback"] = traceback.format_exc(limit=8)
    if recorder is not None:
        if record:
            recorder.save(record)
        else:
            recorder.publish()
    m = episode_metrics(gt, xy_history=np.array(xy), stopped=stopped, ended_in_hazard=hazard, error=bool(message),
                        steps=steps, sim_time_s=context.get_time(), collisions=events.collisions,
                        hazard_entries=events.hazard_entries)
    out.update(dataclasses.asdict(m))
    out.update(variant=cfg.variant, wall_time_s=time.perf_counter() - wall0, message=message,
               hazard_kind=events.hazard_kind, final_xy=[float(v) for v in xy[-1]],
               resolution=f"{station_cfg.sensor.width}x{station_cfg.sensor.height}",
               color_mode=station_cfg.sensor.color_mode, color_scale=station_cfg.sensor.color_scale,
               max_speed_mps=max_speed)
    if nav is not None:
        _add_navigator_stats(out, nav, context)
    if tracer is not None:
        try:
            out["trace"] = tracer.finish(_trace_meta(out, scenario, cfg))
        except Exception as e:  # noqa: BLE001 - a trace problem never changes the episode's result
            out["trace_error"] = f"{type(e).__name__}: {e}"
    return out


def _trace_meta(out: dict, scenario: Scenario, cfg: EpisodeConfig) -> dict:
    """What a trace carries once (evaluation/trace.py): the episode's identity and outcome, the
    start pose and the target centres (ground truth, for the inspector). No wall time."""
    keys = ("scenario", "variant", "world_model", "target", "outcome", "steps", "dtg_m", "spl", "shortest_path_m",
            "path_length_m", "collisions", "hazard_entries", "hazard_kind", "message", "faults", "triggers")
    meta = {k: out[k] for k in keys if k in out}
    meta.update(step_s=STEP_S, seed=cfg.seed, latency=cfg.latency, start_xy=[float(v) for v in scenario.start.xy],
                start_yaw=math.radians(float(scenario.start.yaw_deg)), success_distance=float(scenario.success_distance),
                target_xy=[[float(o.center[0]), float(o.center[1])] for o in (scenario.target_objects() or [])])
    return meta


def _add_navigator_stats(out: dict, nav: dict, context) -> None:
    sel_ctx = nav["selector"].GetMyContextFromRoot(context)
    status = nav["selector"].GetOutputPort("navigator_status").Eval(sel_ctx)
    planner = nav["planner"].GetOutputPort("planner_status").Eval(nav["planner"].GetMyContextFromRoot(context))
    stats = nav["mapper"].GetOutputPort("map_stats").Eval(nav["mapper"].GetMyContextFromRoot(context))
    out["decisions"] = status.decisions
    # Episode step (0.5 s) at which the target was first verified (-1 = never); decisions spent
    # waiting for imagination count, as they take time.
    t_seen = status.first_target_sighting_time
    out["first_target_sighting_step"] = int(round(t_seen / STEP_S)) if t_seen >= 0 else -1
    out["waypoint_change_rate"] = (status.waypoint_changes / status.favm_decisions) if status.favm_decisions else 0.0
    out["no_candidate_decisions"] = status.no_candidate_decisions
    # Progress monitor (issue 14): goals it blacklisted, recoveries it ran, dwellings it caught.
    out["monitor"] = {"blacklisted": int(status.blacklisted), "recoveries": int(status.recoveries),
                      "dwells": int(status.dwells)}
    # Unverified target glimpses chased (decisions) and given up.
    out["glimpses"] = {"decisions": int(getattr(status, "glimpse_decisions", 0)),
                       "rejected": int(getattr(status, "glimpses_rejected", 0))}
    out["looks"] = int(getattr(status, "looks", 0))
    out["make_rooms"] = int(getattr(status, "make_rooms", 0))
    out["readmissions"] = int(getattr(status, "readmissions", 0))
    faults = {}
    for k, v in dict(getattr(stats, "faults", {})).items():
        if v:
            faults[f"mapper.{k}"] = int(v)
    for k, v in dict(getattr(planner, "faults", {})).items():
        if v:
            faults[f"planner.{k}"] = int(v)
    for k, v in status.favm_faults.items():
        faults[f"favm.{k}"] = int(v)
    if status.pose_faults:
        faults["navigator.pose_jump_or_nan"] = int(status.pose_faults)
    if "safety" in nav:  # the command watchdog / clamp between the navigator and the station
        ss = nav["safety"].GetOutputPort("safety_status").Eval(nav["safety"].GetMyContextFromRoot(context))
        faults.update({f"safety.{k}": int(v) for k, v in ss.faults.items() if v})
        out["safety_stop_ticks"] = int(ss.stop_ticks)
    out["faults"] = faults
    if "collision_monitor" in nav:  # issue 17 item 1: every intervention of the last check before the robot
        cm = nav["collision_monitor"]
        cms = cm.GetOutputPort("collision_monitor_status").Eval(cm.GetMyContextFromRoot(context))
        out["collision_monitor"] = dict(enabled=True, mode=cm.config.mode,
                                        lidar=bool(cm.GetInputPort("lidar_scan").HasValue(cm.GetMyContextFromRoot(context))),
                                        **cms.counts())
    if "imagination" in nav:
        ist = nav["imagination"].GetOutputPort("imagination_status").Eval(nav["imagination"].GetMyContextFromRoot(context))
        out["triggers"] = ist.triggers
        out["completed_triggers"] = ist.completed
        out["trigger_reasons"] = dict(ist.trigger_reasons)
        out["latency_per_trigger_s"] = float(np.mean(ist.latencies_s)) if ist.latencies_s else 0.0
        # wait ratio = time the robot actually held (whole decisions of the selector) / episode time;
        # the modelled wait (latency while waiting, not quantised to decisions) beside it
        t = max(float(out.get("sim_time_s", 0.0)), 1e-9)
        out["held_time_s"] = status.held_time_s
        out["wait_ratio"] = out["held_time_s"] / t
        out["modelled_wait_s"] = ist.modelled_wait_s
        out["futures_accepted"] = ist.futures_accepted
        out["futures_rejected"] = ist.futures_rejected
        for k, v in ist.faults.items():
            faults[f"imagination.{k}"] = int(v)
        out["is_oracle"] = bool(out.get("is_oracle", False) or ist.is_oracle)
    out["planner_safety_stops"] = int(getattr(planner, "safety_stops", 0))
    out["planner_maneuvers"] = {k: int(v) for k, v in dict(getattr(planner, "maneuvers", {}) or {}).items()}
    out["planner_last_status"] = getattr(planner, "status", "")
    out["map_primitives"] = int(getattr(stats, "n_primitives", 0))


def summary_line(r: dict) -> str:
    def f(x, fmt):
        return fmt.format(x) if isinstance(x, (int, float)) and math.isfinite(x) else str(x)
    line = (f"{r['scenario']} variant={r['variant']} outcome={r['outcome']} spl={f(r['spl'], '{:.3f}')} "
            f"dtg={f(r['dtg_m'], '{:.2f}')}m path={f(r['path_length_m'], '{:.2f}')}m steps={r['steps']} "
            f"sim={f(r['sim_time_s'], '{:.1f}')}s wall={f(r['wall_time_s'], '{:.1f}')}s "
            f"collisions={r['collisions']} hazards={r['hazard_entries']}")
    if r.get("triggers"):
        line += (f" triggers={r['triggers']} lat/trig={f(r.get('latency_per_trigger_s'), '{:.2f}')}s "
                 f"wait={f(100 * r.get('wait_ratio', 0.0), '{:.1f}')}% wp_change={f(100 * r.get('waypoint_change_rate', 0.0), '{:.0f}')}%")
    if r.get("collision_monitor"):
        cm = r["collision_monitor"]
        line += f" cm=stops:{cm.get('stops', 0)}/slows:{cm.get('slows', 0)}/faults:{cm.get('faults', 0)}"
    if r.get("faults"):
        line += f" faults={r['faults']}"
    return line + (f" message={r['message']!r}" if r.get("message") else "")
