#!/usr/bin/env python
"""Run one simulated episode of the navigator (or a baseline), optionally watched in Meshcat.

    python scripts/simulate.py --scenario scenes/builtin/cat_behind_sofa.yaml --variant no_imagination \
        --record out/episode.html --out out/result.json

``--scenario`` takes a scenario file, FAMILY:SEED (procedural, scenes.generator.generate) or
hm3d:EPISODES.json.gz[#INDEX] (an HM3D ObjectNav episode, scenes/hm3d.py; scene files relative to
``--hm3d-scenes DIR``).
``--variant`` picks the navigator: ``full`` (Schrödinger's Navigator, N = 3, β = 0.5), the
ablations ``n1 n5 beta02 beta08 no_E no_S no_R``, ``no_imagination`` (the paper's
observation-based value map alone), ``frontier`` (nearest-frontier baseline), ``random`` (sanity
floor), or
``scripted``: a GROUND-TRUTH DEMO, not a navigator, that follows the shortest path on the
ground-truth grid and issues STOP once inside the success region (``--policy scripted`` is the
same). One step is 0.5 s of simulated time; the episode ends on STOP, on a hazard or after
``max_steps``. The result (evaluation.metrics.episode_metrics plus run information) is printed
as one line and optionally written as JSON. No exception escapes: a failure becomes outcome
"error" with a message.

Exit status: 0 the episode ran; 1 it ended in outcome "error" (e.g. a malformed scenario file:
"scenario rejected: ..."); 2 a bad command line (an unknown option value, a missing scenario or
HM3D episode file, an unknown scenario family, a malformed FAMILY:SEED or --resolution; checked
before anything is built). With status 2 the problem is one line on stderr (``simulate.py:
error: ...``, evaluation/cli.py), the error result line is still printed on stdout and written to
``--out`` (the contract above), and nothing else is written (no --record / --trace /
--trace-png / --record-data).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
import traceback
from pathlib import Path

import numpy as np

from diagrams.meshcat_viz import MakeLocalMeshcat
from evaluation.cli import (UsageError, check_collision_monitor, check_file, check_known, fail, one_line,
                            parse_resolution)
from evaluation.episode import VARIANTS, WORLD_MODELS, EpisodeConfig, run_episode, summary_line
from evaluation.runner import json_safe
from scenes.hm3d import Hm3dError
from scenes.scenario import Scenario, ScenarioError, load_scenario

STEP_S = 0.5  # one decision step of simulated time (DESIGN.md section 6)


# ------------------------------------------------------------------------------------------
# Episode runner.

def world_scenario(scene) -> Scenario:
    """The Scenario of what resolve_scenario returned (an Hm3dEpisode carries one)."""
    return scene if isinstance(scene, Scenario) else scene.scenario


def check_scenario_spec(spec: str, hm3d_scenes: str = "") -> None:
    """Raises UsageError unless ``spec`` names something that exists: a scenario file, a known
    FAMILY with an integer seed >= 0, or an existing hm3d: episode file (and --hm3d-scenes folder).
    Only names are checked here; a malformed file is rejected later, when it is read."""
    if spec.startswith("hm3d:"):
        file, _, index = spec[len("hm3d:"):].partition("#")
        if index and not index.isdigit():
            raise UsageError(f"--scenario {spec!r}: expected hm3d:FILE or hm3d:FILE#INDEX")
        check_file(file, "--scenario HM3D episode file")
        if hm3d_scenes and not Path(hm3d_scenes).is_dir():
            raise UsageError(f"--hm3d-scenes {hm3d_scenes}: no such folder")
        return
    path = Path(spec)
    if path.suffix in (".yaml", ".yml") or path.exists() or ":" not in spec:
        check_file(path, "--scenario file")
        return
    family, _, seed = spec.partition(":")
    from scenes.generator import FAMILIES  # noqa: PLC0415

    check_known("scenario family", family, FAMILIES)
    if not seed.isdigit():
        raise UsageError(f"--scenario {spec!r}: expected FILE or FAMILY:SEED with an integer seed >= 0")


def resolve_scenario(spec: str, hm3d_scenes: str = ""):
    """A scenario file path, FAMILY:SEED for the procedural generator, or hm3d:FILE[#INDEX] (an
    ``scenes.hm3d.Hm3dEpisode``)."""
    if spec.startswith("hm3d:"):
        from scenes.hm3d import load_hm3d_episode  # noqa: PLC0415

        file, _, index = spec[len("hm3d:"):].partition("#")
        if index and not index.isdigit():
            raise ValueError(f"--scenario {spec!r}: expected hm3d:FILE or hm3d:FILE#INDEX")
        return load_hm3d_episode(file, hm3d_scenes or None, index=int(index or 0))
    path = Path(spec)
    if path.suffix in (".yaml", ".yml") or path.exists() or ":" not in spec:
        return load_scenario(path)
    family, _, seed = spec.partition(":")
    try:
        seed_value = int(seed)
    except ValueError:
        raise ValueError(f"--scenario {spec!r}: expected FILE or FAMILY:SEED with an integer seed") from None
    from scenes.generator import generate  # noqa: PLC0415

    return generate(family, seed_value)


def error_result(scenario_name: str, variant: str, message: str, wall_time_s: float) -> dict:
    return dict(scenario=scenario_name, variant=variant, outcome="error", success=False, spl=0.0,
                dtg_m=float("nan"), path_length_m=0.0, shortest_path_m=float("nan"), steps=0, sim_time_s=0.0,
                wall_time_s=wall_time_s, collisions=0, hazard_entries=0, triggers=0, latency_per_trigger_s=0.0,
                wait_ratio=0.0, waypoint_change_rate=0.0, message=message)



class _ArgumentParser(argparse.ArgumentParser):
    """Reports a bad command line as an exception (it becomes an "error" result)."""

    def error(self, message):
        raise UsageError(f"command line: {message}")


def check_args(args) -> tuple[int, int]:
    """The command line's checks that need no scenario (UsageError); returns the resolution."""
    resolution = parse_resolution(args.resolution)
    if args.max_steps is not None and args.max_steps <= 0:
        raise UsageError(f"--max-steps must be > 0 (got {args.max_steps})")
    check_scenario_spec(args.scenario, args.hm3d_scenes)
    check_collision_monitor(args.collision_monitor)
    if args.world_model == "learned":  # missing / corrupt weights: one line before any work
        from systems.imagination.world_models.registry import check_available
        try:
            check_available(args.world_model)
        except ValueError as e:
            raise UsageError(f"--world-model learned: {e}") from None
    return resolution


def _usage_error(argv, name: str, variant: str, message: str, wall_time_s: float) -> int:
    """A bad command line: one line on stderr, the error result line on stdout and in --out, exit 2."""
    fail("simulate.py", message)
    result = error_result(name, variant, one_line(message), wall_time_s)
    print(summary_line(result), flush=True)
    raw = sys.argv[1:] if argv is None else list(argv)
    if "--out" in raw[:-1]:
        _write_result(raw[raw.index("--out") + 1], result)
    return 2


def _write_result(path: str, result: dict) -> bool:
    try:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(json.dumps(json_safe(result), indent=2) + "\n")
        return True
    except OSError as e:
        print(f"cannot write {path}: {e}", file=sys.stderr)
        return False


def _recording_metadata(args, scenario, cfg) -> dict:
    """header.json's run description of a --record-data recording (systems/robot/recording.py)."""
    return dict(scenario=scenario.name, scenario_file=args.scenario if Path(args.scenario).exists() else "",
                target=scenario.target, instruction=scenario.instruction, variant=cfg.variant,
                world_model=cfg.world_model, seed=cfg.seed, latency=cfg.latency, wait=cfg.wait,
                segmenter=cfg.segmenter, resolution=f"{cfg.width}x{cfg.height}", station="simulation")


def main(argv=None) -> int:
    ap = _ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", required=True, help="scenario YAML file, FAMILY:SEED or hm3d:EPISODES.json.gz[#INDEX]")
    ap.add_argument("--hm3d-scenes", default="", metavar="DIR", help="hm3d: the folder the episode's scene_id is "
                    "relative to (habitat's scenes_dir)")
    ap.add_argument("--variant", default="no_imagination", choices=list(VARIANTS),
                    help="navigator variant (scripted = ground-truth demo, not a navigator)")
    ap.add_argument("--policy", choices=["scripted"], help="alias: --policy scripted = --variant scripted")
    ap.add_argument("--segmenter", default="ground_truth", choices=["ground_truth", "noisy"],
                    help="label source: the sensor's ground-truth labels, or them with a noise model")
    ap.add_argument("--seed", type=int, default=0, help="seed of the random policy / noise models")
    ap.add_argument("--world-model", default="layout", choices=list(WORLD_MODELS),
                    help="imagination backend for the imagination variants (oracle = simulation upper bound)")
    ap.add_argument("--latency", default="modelled",
                    help="imagination latency in sim time: modelled (the backend's bench figure, deterministic; "
                         "default) | flashworld (the paper's 3 s per trajectory) | fixed:SECONDS per trajectory | "
                         "measured (this host's wall time)")
    ap.add_argument("--wait", dest="wait", action="store_true", default=True,
                    help="wait for fresh future evidence (paper's simulation protocol; default)")
    ap.add_argument("--no-wait", dest="wait", action="store_false",
                    help="keep executing the previous waypoint while imagining (real-robot protocol)")
    ap.add_argument("--meshcat", action="store_true", help="serve Meshcat on localhost, print URL")
    ap.add_argument("--record", metavar="OUT.html", help="write a self-contained Meshcat replay")
    ap.add_argument("--out", metavar="RESULT.json", help="write the metrics as JSON")
    ap.add_argument("--trace", metavar="TRACE.npz", help="write the per-decision trace (evaluation/trace.py; "
                    "load with evaluation.trace.load_trace)")
    ap.add_argument("--trace-png", metavar="FIG.png", help="draw the episode inspector figure from the trace "
                    "(evaluation/inspect.py; 1600 x 1200 px)")
    ap.add_argument("--record-data", metavar="DIR", help="record frames, poses and commands (systems/robot/recording.py; "
                    "replay with scripts/replay.py)")
    ap.add_argument("--max-steps", type=int, default=None, help="default: the scenario's max_steps")
    ap.add_argument("--resolution", default="320x240", help="camera WxH (default 320x240)")
    ap.add_argument("--color-scale", type=float, default=1.0,
                    help="render colour/labels at this fraction of the resolution (0.5: ~2x faster sim)")
    ap.add_argument("--color-mode", default="shaded_labels", choices=("shaded_labels", "render"),
                    help="colour image: shaded from labels + depth (default, ~2x faster) or VTK's render")
    ap.add_argument("--collision-monitor", default="", metavar="on|off|FILE.yaml",
                    help="the collision monitor before the robot (systems/control/collision_monitor.py); "
                         "default: the navigator config's (off)")
    ap.add_argument("--realtime", type=float, default=0.0,
                    help="target real-time rate when watching live (0 = as fast as possible)")
    wall0 = time.perf_counter()
    try:
        args = ap.parse_args(argv)
    except UsageError as e:
        return _usage_error(argv, "", "", str(e), time.perf_counter() - wall0)
    try:
        resolution = check_args(args)
    except UsageError as e:
        return _usage_error(argv, args.scenario, args.variant, str(e), time.perf_counter() - wall0)

    name = args.scenario
    try:
        scenario = resolve_scenario(args.scenario, args.hm3d_scenes)
        name = world_scenario(scenario).name
        meshcat = None
        if args.meshcat:
            meshcat = MakeLocalMeshcat()
            print(f"Meshcat: {meshcat.web_url()}", flush=True)
        variant = "scripted" if args.policy == "scripted" else args.variant
        cfg = EpisodeConfig(variant=variant, max_steps=args.max_steps, width=resolution[0],
                            height=resolution[1], seed=args.seed, segmenter=args.segmenter,
                            world_model=args.world_model, latency=args.latency, wait=args.wait,
                            color_scale=args.color_scale, color_mode=args.color_mode,
                            trace=bool(args.trace or args.trace_png), collision_monitor=args.collision_monitor)
        if args.record_data:
            cfg = dataclasses.replace(cfg, record_data=args.record_data,
                                      record_metadata=_recording_metadata(args, world_scenario(scenario), cfg))
        result = run_episode(scenario, cfg, meshcat=meshcat, record=args.record, realtime_rate=args.realtime)
    except (ScenarioError, Hm3dError) as e:
        result = error_result(name, args.variant, f"scenario rejected: {e}", time.perf_counter() - wall0)
    except KeyboardInterrupt:
        result = error_result(name, args.variant, "interrupted", time.perf_counter() - wall0)
    except Exception as e:  # noqa: BLE001 - the contract: nothing escapes, errors become results
        traceback.print_exc(file=sys.stderr)
        result = error_result(name, args.variant, f"{type(e).__name__}: {e}", time.perf_counter() - wall0)
    trace = result.pop("trace", None)
    if args.trace:
        if trace is None:
            print(f"no trace written to {args.trace}: {result.get('trace_error') or 'the episode did not start'}",
                  file=sys.stderr)
        else:
            try:
                trace.save(args.trace)
                result["trace"] = str(args.trace)
            except OSError as e:
                print(f"cannot write {args.trace}: {e}", file=sys.stderr)
                result["trace_error"] = str(e)
    if args.trace_png and trace is not None:
        try:
            from evaluation.inspect import inspect_figure  # noqa: PLC0415 (matplotlib only when asked for)

            inspect_figure(scenario, trace, result, args.trace_png)
            result["trace_png"] = str(args.trace_png)
        except Exception as e:  # noqa: BLE001 - the figure never changes the episode's result
            print(f"cannot draw {args.trace_png}: {type(e).__name__}: {e}", file=sys.stderr)
    elif args.trace_png:
        print(f"no figure written to {args.trace_png}: {result.get('trace_error') or 'the episode did not start'}",
              file=sys.stderr)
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
