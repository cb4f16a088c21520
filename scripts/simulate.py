#!/usr/bin/env python
"""Run one simulated episode of the navigation station, optionally watched in Meshcat.

    python scripts/simulate.py --scenario scenes/builtin/cat_behind_sofa.yaml --policy scripted \
        --record out/episode.html --out out/result.json

``--scenario`` takes a scenario file or FAMILY:SEED (procedural, scenes.generator.generate).
``--policy scripted`` is a GROUND-TRUTH DEMO, not the navigator: it follows the shortest path
on the ground-truth navigability grid toward the target's success region and issues STOP once
inside it. One step is 0.5 s of simulated time; the episode ends on STOP, on a hazard or after
``max_steps``. The result (evaluation.metrics.episode_metrics plus run information) is printed
as one line and optionally written as JSON. No exception escapes: a failure becomes outcome
"error" with a message.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
import traceback
from pathlib import Path

import numpy as np
from pydrake.all import DiagramBuilder, Simulator

from diagrams.meshcat_viz import MakeLocalMeshcat, MeshcatRecorder, look_at_scene
from diagrams.station import MakeNavigationStation, SetStartPose, StationConfig
from evaluation.metrics import GroundTruth, episode_metrics
from scenes.grid import build_nav_grid
from scenes.scenario import Scenario, ScenarioError, load_scenario
from systems.go2_params import load_go2_params
from systems.rgbd_sensor import SensorConfig
from systems.scripted_policy import ScriptedPolicy

STEP_S = 0.5  # one decision step of simulated time (DESIGN.md section 6)


# ------------------------------------------------------------------------------------------
# Episode runner.

def resolve_scenario(spec: str) -> Scenario:
    """A scenario file path, or FAMILY:SEED for the procedural generator."""
    path = Path(spec)
    if path.suffix in (".yaml", ".yml") or path.exists() or ":" not in spec:
        return load_scenario(path)
    family, _, seed = spec.partition(":")
    try:
        seed_value = int(seed)
    except ValueError:
        raise ValueError(f"--scenario {spec!r}: expected FILE or FAMILY:SEED with an integer seed") from None
    try:
        from scenes.generator import generate  # noqa: PLC0415 (optional, written in parallel)
    except ImportError as e:
        raise RuntimeError(f"--scenario {spec!r} needs scenes.generator.generate, which is not "
                           f"available ({e}); pass a scenario file instead") from None
    return generate(family, seed_value)


def parse_resolution(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"--resolution {text!r}: expected WxH, e.g. 320x240") from None
    if w <= 0 or h <= 0 or w > 4096 or h > 4096:
        raise ValueError(f"--resolution {text!r}: width and height must be in 1..4096")
    return w, h


def run_episode(scenario: Scenario, *, policy: str = "scripted", max_steps: int | None = None,
                resolution: tuple[int, int] = (640, 480), meshcat=None, record: str | None = None,
                station_config: StationConfig | None = None, realtime_rate: float = 0.0) -> dict:
    """Builds the station, runs one episode, returns the metrics dict. Raises on failure."""
    if policy != "scripted":
        raise ValueError(f"unknown policy {policy!r}; available: scripted")
    wall0 = time.perf_counter()
    params = load_go2_params()
    gt = GroundTruth.build(scenario, build_nav_grid(scenario, robot_radius=params.planning_radius))
    config = station_config or StationConfig(sensor=SensorConfig(width=resolution[0], height=resolution[1]))
    if record and meshcat is None:
        meshcat = MakeLocalMeshcat()

    builder = DiagramBuilder()
    station = builder.AddNamedSystem("station", MakeNavigationStation(scenario, config=config, meshcat=meshcat))
    scripted = builder.AddNamedSystem("policy", ScriptedPolicy(gt))
    builder.Connect(station.GetOutputPort("X_WB"), scripted.GetInputPort("X_WB"))
    builder.Connect(scripted.GetOutputPort("velocity_command"), station.GetInputPort("velocity_command"))
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    station_context = station.GetMyMutableContextFromRoot(context)
    SetStartPose(station, station_context, scenario)
    recorder = None
    if meshcat is not None:
        look_at_scene(meshcat, *scenario.floor_rect())
        # Always record: a live viewer gets the replay slider at the end, --record the file.
        recorder = MeshcatRecorder(meshcat, frames_per_second=1.0 / config.meshcat_publish_period)
        recorder.start()
    simulator = Simulator(diagram, context)
    if realtime_rate > 0:
        simulator.set_target_realtime_rate(realtime_rate)
    simulator.Initialize()

    max_steps = scenario.max_steps if max_steps is None else int(max_steps)
    xy = [np.array(scenario.start.xy, float)]
    stopped = hazard = False
    steps = 0
    events = station.GetOutputPort("gt_events").Eval(station_context)
    while steps < max_steps:
        simulator.AdvanceTo((steps + 1) * STEP_S)
        steps += 1
        xy.append(station.GetOutputPort("gt_X_WB").Eval(station_context).translation()[:2].copy())
        events = station.GetOutputPort("gt_events").Eval(station_context)
        if events.in_hazard:
            hazard = True
            break
        if scripted.GetOutputPort("stop").Eval(scripted.GetMyContextFromRoot(context))[0] > 0.5:
            stopped = True
            break
    sim_time = context.get_time()
    if recorder is not None:
        if record:
            recorder.save(record)
        else:
            recorder.publish()
    m = episode_metrics(gt, xy_history=np.array(xy), stopped=stopped, ended_in_hazard=hazard,
                        error=False, steps=steps, sim_time_s=sim_time, collisions=events.collisions,
                        hazard_entries=events.hazard_entries)
    out = dataclasses.asdict(m)
    out.update(policy=policy, variant="scripted_gt_demo", wall_time_s=time.perf_counter() - wall0,
               hazard_kind=events.hazard_kind, final_xy=[float(v) for v in xy[-1]],
               resolution=f"{config.sensor.width}x{config.sensor.height}", message="")
    return out


def error_result(scenario_name: str, policy: str, message: str, wall_time_s: float) -> dict:
    return dict(scenario=scenario_name, policy=policy, variant="scripted_gt_demo", outcome="error",
                success=False, spl=0.0, dtg_m=float("nan"), path_length_m=0.0,
                shortest_path_m=float("nan"), steps=0, sim_time_s=0.0, wall_time_s=wall_time_s,
                collisions=0, hazard_entries=0, hazard_kind="", message=message)


def _json_safe(obj):
    if isinstance(obj, float) and not math.isfinite(obj):
        return None if math.isnan(obj) else ("inf" if obj > 0 else "-inf")
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    if isinstance(obj, np.generic):
        return _json_safe(obj.item())
    return obj


def summary_line(r: dict) -> str:
    def f(x, fmt):
        return fmt.format(x) if isinstance(x, (int, float)) and math.isfinite(x) else str(x)
    line = (f"{r['scenario']} policy={r['policy']} outcome={r['outcome']} spl={f(r['spl'], '{:.3f}')} "
            f"dtg={f(r['dtg_m'], '{:.2f}')}m path={f(r['path_length_m'], '{:.2f}')}m steps={r['steps']} "
            f"sim={f(r['sim_time_s'], '{:.1f}')}s wall={f(r['wall_time_s'], '{:.1f}')}s "
            f"collisions={r['collisions']} hazards={r['hazard_entries']}")
    return line + (f" message={r['message']!r}" if r.get("message") else "")


class _ArgumentParser(argparse.ArgumentParser):
    """Reports a bad command line as an exception (it becomes an "error" result)."""

    def error(self, message):
        raise ValueError(f"command line: {message}")


def _write_result(path: str, result: dict) -> bool:
    try:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(json.dumps(_json_safe(result), indent=2) + "\n")
        return True
    except OSError as e:
        print(f"cannot write {path}: {e}", file=sys.stderr)
        return False


def main(argv=None) -> int:
    ap = _ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", required=True, help="scenario YAML file or FAMILY:SEED")
    ap.add_argument("--policy", default="scripted", choices=["scripted"],
                    help="scripted = ground-truth shortest-path demo (not the navigator)")
    ap.add_argument("--meshcat", action="store_true", help="serve Meshcat on localhost, print URL")
    ap.add_argument("--record", metavar="OUT.html", help="write a self-contained Meshcat replay")
    ap.add_argument("--out", metavar="RESULT.json", help="write the metrics as JSON")
    ap.add_argument("--max-steps", type=int, default=None, help="default: the scenario's max_steps")
    ap.add_argument("--resolution", default="640x480", help="camera WxH (default 640x480)")
    ap.add_argument("--realtime", type=float, default=0.0,
                    help="target real-time rate when watching live (0 = as fast as possible)")
    wall0 = time.perf_counter()
    try:
        args = ap.parse_args(argv)
    except ValueError as e:
        ap.print_usage(sys.stderr)
        result = error_result("", "", str(e), time.perf_counter() - wall0)
        print(summary_line(result), flush=True)
        raw = sys.argv[1:] if argv is None else list(argv)
        if "--out" in raw[:-1]:
            _write_result(raw[raw.index("--out") + 1], result)
        return 2

    name = args.scenario
    try:
        resolution = parse_resolution(args.resolution)
        if args.max_steps is not None and args.max_steps <= 0:
            raise ValueError(f"--max-steps must be > 0 (got {args.max_steps})")
        scenario = resolve_scenario(args.scenario)
        name = scenario.name
        meshcat = None
        if args.meshcat:
            meshcat = MakeLocalMeshcat()
            print(f"Meshcat: {meshcat.web_url()}", flush=True)
        result = run_episode(scenario, policy=args.policy, max_steps=args.max_steps,
                             resolution=resolution, meshcat=meshcat, record=args.record,
                             realtime_rate=args.realtime)
    except ScenarioError as e:
        result = error_result(name, args.policy, f"scenario rejected: {e}", time.perf_counter() - wall0)
    except KeyboardInterrupt:
        result = error_result(name, args.policy, "interrupted", time.perf_counter() - wall0)
    except Exception as e:  # noqa: BLE001 - the contract: nothing escapes, errors become results
        traceback.print_exc(file=sys.stderr)
        result = error_result(name, args.policy, f"{type(e).__name__}: {e}", time.perf_counter() - wall0)
    print(summary_line(result), flush=True)
    if args.meshcat and sys.stdin.isatty():
        try:
            input("Meshcat keeps serving the replay; press Enter to exit. ")
        except (EOFError, KeyboardInterrupt):
            pass
    if args.out and not _write_result(args.out, result):
        return 2
    return 0 if result["outcome"] != "error" else 1


if __name__ == "__main__":
    sys.exit(main())
