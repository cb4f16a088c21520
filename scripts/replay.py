#!/usr/bin/env python
"""Replay a recording (systems/robot/recording.py) through the navigator offline, at a desk.

    python scripts/replay.py out/run.rec [--variant no_imagination] [--world-model layout] [--out replay.json]

The recorded frames and poses are fed in place of the station (systems/recording.RecordingSource:
at each recorded Simulator step time the navigator sees exactly what it saw during the run)
and the navigator's command is logged at every step and compared with the recorded command at
the same times. With the same code and a deterministic variant (no_imagination, frontier,
random with its seed, an imagination variant with ``--latency fixed:S``) they agree to the bit;
a difference shows where the navigator's behaviour changed (a code change, or the wall-clock
measured latency of an imagination variant). The variant, seed, target and instruction default
to those in the recording's header.

Prints one JSON line (matched samples, max |command difference|, first divergence time, STOP).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from evaluation.cli import ArgumentParser, UsageError, check_known, fail  # noqa: E402

TOL = 1e-9


def replay(path, *, variant: str | None = None, world_model: str | None = None, latency: str | None = None,
           seed: int | None = None, until: float | None = None, allow_incomplete: bool = False) -> dict:
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder, TriggerType
    from pydrake.systems.primitives import LogVectorOutput

    from diagrams.navigator import AddNavigator, ConnectNavigator, make_task
    from evaluation.episode import navigator_config_for_variant
    from models.go2.params import load_go2_params
    from systems.robot.recording import RecordingSource, read_recording

    wall0 = time.perf_counter()
    rec = read_recording(path, allow_incomplete=allow_incomplete)
    meta = rec.metadata
    variant = variant or meta.get("variant", "no_imagination")
    world_model = world_model or meta.get("world_model", "layout")
    latency = latency or meta.get("latency", "measured")
    seed = int(meta.get("seed", 0) if seed is None else seed)
    scenario = None
    if world_model in ("oracle", "noisy_oracle") and meta.get("scenario_file"):
        from scenes.scenario import load_scenario
        scenario = load_scenario(meta["scenario_file"])  # the simulation-only oracle needs the scene
    task = make_task(meta.get("target"), meta.get("instruction"))
    nav_cfg = navigator_config_for_variant(variant, seed, world_model=world_model, latency=latency,
                                           wait=bool(meta.get("wait", True)))
    builder = DiagramBuilder()
    src = builder.AddNamedSystem("replay", RecordingSource(rec))
    nav = AddNavigator(builder, task, nav_cfg, load_go2_params(), None, name="nav", scenario=scenario)
    ConnectNavigator(builder, nav, rgbd=src.GetOutputPort("rgbd"), X_WB=src.GetOutputPort("X_WB"),
                     base_velocity=src.GetOutputPort("base_velocity"))
    log = LogVectorOutput(nav["mux"].GetOutputPort("velocity_command"), builder,
                          publish_triggers={TriggerType.kPerStep})
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    t_rec = rec.samples["sample_t"]
    t_end = float(t_rec[-1]) if len(t_rec) else 0.0
    if until is not None:
        t_end = min(t_end, float(until))
    simulator = Simulator(diagram, context)
    simulator.Initialize()
    sel, sel_ctx = nav["selector"], nav["selector"].GetMyContextFromRoot(context)
    stop_t = None
    t = 0.0
    while t < t_end - TOL:  # decision steps, to note the STOP time
        t = min(t_end, t + 0.5)
        simulator.AdvanceTo(t)
        if stop_t is None and sel.GetOutputPort("navigator_status").Eval(sel_ctx).stop:
            stop_t = t
    data = log.FindLog(context)
    t_rep, c_rep = data.sample_times(), data.data().T
    k = np.searchsorted(t_rec, t_rep - TOL, side="left")
    k = np.clip(k, 0, max(0, len(t_rec) - 1))
    matched = np.abs(t_rec[k] - t_rep) <= TOL if len(t_rec) else np.zeros(len(t_rep), bool)
    diff = np.abs(c_rep[matched] - rec.samples["velocity_command"][k[matched]])
    per = diff.max(axis=1) if len(diff) else np.zeros(0)
    bad = np.flatnonzero(per > 1e-9)
    status = sel.GetOutputPort("navigator_status").Eval(sel_ctx)
    summary = rec.index.get("summary", {})
    return dict(recording=str(path), variant=variant, world_model=world_model if nav_cfg.use_favm else None,
                complete=rec.complete, frames=rec.n_frames, recorded_samples=int(len(t_rec)),
                replayed_steps=int(len(t_rep)), matched_samples=int(matched.sum()),
                max_command_diff=float(per.max()) if len(per) else 0.0,
                diverging_samples=int(len(bad)),
                first_divergence_t=float(t_rep[matched][bad[0]]) if len(bad) else None,
                replay_stop_t=stop_t, replay_decisions=int(status.decisions),
                recorded_outcome=summary.get("outcome"), recorded_decisions=summary.get("decisions"),
                recorded_end_t=t_end, wall_time_s=time.perf_counter() - wall0)


def check_args(args) -> None:
    """The explicit --variant / --world-model / --latency (UsageError), before the recording is read."""
    from evaluation.episode import NAVIGATOR_VARIANTS, WORLD_MODELS, parse_latency

    if args.variant is not None:
        check_known("variant (--variant)", args.variant, NAVIGATOR_VARIANTS)
    if args.world_model is not None:
        check_known("world model (--world-model)", args.world_model, WORLD_MODELS)
    if args.latency is not None:
        try:
            parse_latency(args.latency)
        except ValueError as e:
            raise UsageError(f"--latency: {e}") from None


def main(argv=None) -> int:
    ap = ArgumentParser(prog="replay.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("recording")
    ap.add_argument("--variant", default=None, help="default: the recording's")
    ap.add_argument("--world-model", default=None)
    ap.add_argument("--latency", default=None)
    ap.add_argument("--seed", type=int, default=None)
    ap.add_argument("--until", type=float, default=None, help="replay only up to this time (s)")
    ap.add_argument("--allow-incomplete", action="store_true", help="read an unclosed recording's chunks")
    ap.add_argument("--out", default="")
    args = ap.parse_args(argv)
    from systems.robot.recording import RecordingError
    try:
        check_args(args)
        r = replay(args.recording, variant=args.variant, world_model=args.world_model, latency=args.latency,
                   seed=args.seed, until=args.until, allow_incomplete=args.allow_incomplete)
    except (UsageError, RecordingError) as e:
        return fail("replay.py", e)
    print(json.dumps(r), flush=True)
    if args.out:
        Path(args.out).write_text(json.dumps(r, indent=2) + "\n")
    return 0 if r["diverging_samples"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
