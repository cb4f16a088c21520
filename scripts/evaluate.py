#!/usr/bin/env python
"""Run a suite of episodes for several variants, in worker processes, with resumable results.

    python scripts/evaluate.py --suite occlusion --episodes 50 --variants no_imagination,full,frontier \
        --world-model layout,oracle --workers 2 --out out/occlusion [--resume]
    python scripts/evaluate.py --suite occlusion --variants full --sweep --workers 2 --out out/sweep
    python scripts/evaluate.py --suite objectnav --executor ray --ray-address auto --out out/objectnav

Suites (evaluation/suites.py): objectnav (= apartment), occlusion, unknown_risk (seeds 0-49, or
--seeds within the range of --purpose, scenes/seeds.py: evaluation 0-999 by default, calibration
5000-5999, training 10000 and up), a folder of scenario files, or hm3d:EPISODES.json.gz (with --hm3d-scenes). The episode list
is written once to DIR/manifest.json (or taken from --manifest) and reused by every later run
into DIR, so every variant sees the same episodes; --episodes N runs the first N.

Variants: the navigator variants of evaluation/episode.py (frontier, random, no_imagination, full,
n1, n5, beta02, beta08, no_E, no_S, no_R). --world-model (default auto: layout for the imagination
variants) applies to the imagination variants only; the others do not use a world model and run
once. --sweep runs the imagination variants with noisy_oracle over a grid of its miss (drop) and
hallucination rates (default miss_rate=0,0.3,0.6;hallucination_rate=0,0.5,1).

Writes DIR/runs.jsonl (one line per invocation: time, arguments, code commit and whether the
checkout was modified), DIR/results.jsonl (one line per finished episode; --resume skips what is there),
DIR/summary.json, DIR/summary.md, DIR/report.md and DIR/plots/ (evaluation/report.py;
regenerate with scripts/report.py DIR). Exit code 2 for bad arguments (unknown suite, variant,
world model, malformed seed list or manifest, Ray missing): one line on stderr, and the options
that need no manifest are checked before anything is written into DIR (evaluation/cli.py).
"""

import argparse
import dataclasses
import datetime
import itertools
import json
import os
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from evaluation.cli import ArgumentParser, UsageError, check_collision_monitor, fail  # noqa: E402
from evaluation.runner import (EXECUTORS, EpisodeSpec, ExecutorError, import_ray, read_results,  # noqa: E402
                               run_specs)
from evaluation.suites import (HM3D_PREFIX, SUITES, SuiteError, manifest_for_seeds, parse_seeds,  # noqa: E402
                               resolve_manifest, select_episodes)

FAMILY_ALIASES = dict(SUITES)  # kept for callers of the old module
DEFAULT_SWEEP = "miss_rate=0,0.3,0.6;hallucination_rate=0,0.5,1"
SWEEP_WORLD_MODEL = "noisy_oracle"


def parse_sweep(text: str) -> list[tuple]:
    """"miss_rate=0,0.3;hallucination_rate=0,0.5" -> the grid's world_model_config tuples."""
    from systems.imagination.world_models.oracle import NoisyOracleConfig

    fields = {f.name: f for f in dataclasses.fields(NoisyOracleConfig)}
    numeric = sorted(n for n, f in fields.items() if f.type in (float, int, "float", "int"))
    axes = []
    for part in [p for p in text.split(";") if p.strip()]:
        if "=" not in part:
            raise UsageError(f"--sweep {text!r}: expected NAME=V1,V2;NAME=... (e.g. {DEFAULT_SWEEP})")
        name, values = (s.strip() for s in part.split("=", 1))
        if name not in numeric:
            raise UsageError(f"--sweep: {name!r} is not a numeric noisy_oracle parameter; known: {', '.join(numeric)}")
        try:
            vals = [float(v) for v in values.split(",") if v.strip()]
        except ValueError:
            raise UsageError(f"--sweep: {name}: values must be numbers (got {values!r})") from None
        if not vals:
            raise UsageError(f"--sweep: {name}: no values")
        if name.endswith("_rate") and not all(0.0 <= v <= 1.0 for v in vals):
            raise UsageError(f"--sweep: {name}: rates must lie in [0, 1] (got {vals})")
        if fields[name].type in (int, "int"):
            vals = [int(v) for v in vals]
        axes.append([(name, v) for v in dict.fromkeys(vals)])
    if not axes:
        raise UsageError("--sweep: empty grid")
    if len({a[0][0] for a in axes}) != len(axes):
        raise UsageError("--sweep: a parameter is given twice")
    return [tuple(sorted(p)) for p in itertools.product(*axes)]


def _split(text: str) -> list[str]:
    return [v.strip() for v in str(text).split(",") if v.strip()]


@dataclasses.dataclass(frozen=True)
class RunOptions:
    """The checked --variants / --world-model / --latency / --sweep / --instruction / --segmenter of a run."""

    variants: list
    world_models: list
    latencies: list
    grid: list
    modes: list
    segmenters: list = dataclasses.field(default_factory=lambda: ["ground_truth"])


def check_run_options(args) -> RunOptions:
    """Checks the options that say what runs (no suite or episode needed); UsageError names the
    first bad value. evaluate.py calls it before it writes anything into --out."""
    from evaluation.episode import IMAGINATION_VARIANTS, VARIANTS, WORLD_MODELS, parse_latency
    from evaluation.instructions import INSTRUCTION_MODES

    variants = _split(args.variants)
    if not variants:
        raise UsageError("--variants: none given")
    bad = [v for v in variants if v not in VARIANTS]
    if bad:
        raise UsageError(f"unknown variant(s) {', '.join(bad)}; known: {', '.join(VARIANTS)}")
    wm_text = getattr(args, "world_model", "auto")
    sweep_text = getattr(args, "sweep", None)
    if wm_text == "auto":
        wms = [] if sweep_text else ["layout"]
    else:
        wms = _split(wm_text)
        bad = [w for w in wms if w not in WORLD_MODELS]
        if bad or not wms:
            raise UsageError(f"unknown world model(s) {', '.join(bad) or '(none)'}; known: auto, {', '.join(WORLD_MODELS)}")
        if "learned" in wms:  # missing / corrupt weights: one line before any work
            from systems.imagination.world_models.registry import check_available
            try:
                check_available("learned")
            except ValueError as e:
                raise UsageError(f"--world-model learned: {e}") from None
    latencies = _split(getattr(args, "latency", "modelled")) or ["modelled"]
    for lat in latencies:
        try:
            parse_latency(lat)
        except ValueError as e:
            raise UsageError(f"--latency: {e}") from None
    grid = parse_sweep(DEFAULT_SWEEP if sweep_text == "default" else sweep_text) if sweep_text else []
    imag = [v for v in variants if v in IMAGINATION_VARIANTS]
    if grid and not imag:
        raise UsageError(f"--sweep needs an imagination variant in --variants ({', '.join(IMAGINATION_VARIANTS)})")
    modes = _split(getattr(args, "instruction", "manifest")) or ["manifest"]
    bad = [m for m in modes if m not in INSTRUCTION_MODES]
    if bad:
        raise UsageError(f"--instruction: unknown mode(s) {', '.join(bad)}; known: {', '.join(INSTRUCTION_MODES)}")
    check_collision_monitor(getattr(args, "collision_monitor", ""))
    from evaluation.episode import EPISODE_SEGMENTERS as EVAL_SEGMENTERS  # noqa: PLC0415

    segs = _split(getattr(args, "segmenter", "ground_truth")) or ["ground_truth"]
    bad = [s for s in segs if s not in EVAL_SEGMENTERS]
    if bad:
        raise UsageError(f"--segmenter: unknown segmenter(s) {', '.join(bad)}; known: {', '.join(EVAL_SEGMENTERS)}")
    return RunOptions(variants, wms, latencies, grid, list(dict.fromkeys(modes)), list(dict.fromkeys(segs)))


def build_specs(args, episodes=None) -> list[EpisodeSpec]:
    """The (episode, variant, world model, condition) specs of a run, episode-major so that an
    interrupted run has every variant at about the same count."""
    from evaluation.episode import IMAGINATION_VARIANTS

    opts = check_run_options(args)
    variants, wms, latencies, grid = opts.variants, opts.world_models, opts.latencies, opts.grid
    if episodes is None:
        episodes = _episodes_from_seeds(args)

    runs = []  # (variant, world model, world-model config, latency)
    for v in variants:
        if v not in IMAGINATION_VARIANTS:
            runs.append((v, "none", (), "modelled"))
            continue
        for lat in latencies:
            runs += [(v, wm, (), lat) for wm in wms]
            runs += [(v, SWEEP_WORLD_MODEL, point, lat) for point in grid]
    runs = list(dict.fromkeys(runs))
    suite = getattr(args, "suite_name", None) or args.suite
    cm = getattr(args, "collision_monitor", "") or ""  # only when given: the specs of other runs are unchanged
    specs = []
    for ep, (v, wm, point, lat), mode, seg in itertools.product(episodes, runs, opts.modes, opts.segmenters):
        specs.append(EpisodeSpec(
            suite=suite, episode_id=ep.episode_id, scenario=ep.scenario, variant=v, world_model=wm,
            max_steps=args.max_steps, width=args.width, height=args.height, seed=args.seed,
            extra=(("color_scale", args.color_scale), ("color_mode", args.color_mode), ("latency", lat))
            + ((("collision_monitor", cm),) if cm else ())
            + ((("segmenter", seg),) if seg != "ground_truth" else ()),
            start_xy=tuple(ep.start_xy), start_yaw_deg=ep.start_yaw_deg, target=ep.target,
            instruction=ep.instruction, scene_sha=ep.scene_sha, world_model_config=point,
            scenes_dir=getattr(args, "hm3d_scenes", "") if ep.scenario.startswith(HM3D_PREFIX) else "",
            instruction_mode=mode))
    return specs


def code_version(repo: Path = REPO) -> dict:
    """The checkout's commit and whether tracked files differ from it ("" / None outside git)."""
    def git(*a):
        return subprocess.run(["git", "-C", str(repo), *a], capture_output=True, text=True, timeout=10)

    try:
        head = git("rev-parse", "HEAD")
        dirty = git("status", "--porcelain", "--untracked-files=no")
    except (OSError, subprocess.SubprocessError):
        return dict(commit="", modified=None)
    if head.returncode != 0:
        return dict(commit="", modified=None)
    return dict(commit=head.stdout.strip(), modified=bool(dirty.stdout.strip()) if dirty.returncode == 0 else None)


def log_invocation(out: Path, args, n_specs: int, n_todo: int) -> None:
    """Appends this run's provenance to OUT/runs.jsonl (which results came from which code)."""
    doc = dict(started_utc=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
               args={k: v for k, v in vars(args).items() if k != "suite_name"}, specs=n_specs, to_run=n_todo,
               cpus=os.cpu_count(), **code_version())
    with open(Path(out) / "runs.jsonl", "a") as f:
        f.write(json.dumps(doc, default=str) + "\n")


def _episodes_from_seeds(args):
    """Episodes without a manifest on disk (callers of the old build_specs(args))."""
    from evaluation.suites import build_manifest

    seeds = parse_seeds(args.seeds) if getattr(args, "seeds", None) else None
    m = build_manifest(args.suite, seeds, getattr(args, "purpose", "evaluation"))
    return select_episodes(m, getattr(args, "episodes", None))


# --------------------------------------------------------------------------------------------
# Progress: a tqdm bar (stderr) with the running SR of every variant.

class Progress:
    """Counts results and keeps the running SR per group; ``postfix`` is what the bar shows."""

    def __init__(self, total: int, prior: list[dict] = (), *, bar: bool | None = None, stream=None):
        from evaluation.report import group_label

        self._label = group_label
        self.total, self.done = total, 0
        self.counts: dict[str, list[int]] = {}
        for r in prior:
            self._count(r)
        self.stream = stream or sys.stdout
        self.bar = None
        err = sys.stderr
        use_bar = err.isatty() if bar is None else bar
        if use_bar:
            from tqdm import tqdm
            self.bar = tqdm(total=total, file=err, unit="ep", dynamic_ncols=True, smoothing=0.1)
            self.bar.set_postfix_str(self.postfix)

    def _count(self, r: dict) -> None:
        c = self.counts.setdefault(self._label(r), [0, 0])
        c[0] += 1 if r.get("success") else 0
        c[1] += 1

    @property
    def postfix(self) -> str:
        return " | ".join(f"{k} SR {s / n:.2f} ({n})" for k, (s, n) in sorted(self.counts.items()))

    def __call__(self, r: dict) -> None:
        self.done += 1
        self._count(r)
        wall = r.get("wall_time_s")
        line = (f"[{self.done}/{self.total}] {r.get('key')} outcome={r.get('outcome')} spl={_f3(r.get('spl'))} "
                f"steps={r.get('steps')} wall={_f3(wall)}s" + (f" message={r['message']!r}" if r.get("outcome") == "error" and r.get("message") else ""))
        if self.bar is not None:
            self.bar.write(line, file=sys.stderr)
            self.bar.set_postfix_str(self.postfix, refresh=False)
            self.bar.update(1)
        else:
            print(f"{line}  | {self.postfix}", file=self.stream, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _f3(x) -> str:
    return f"{x:.3f}" if isinstance(x, (int, float)) and not isinstance(x, bool) else str(x)


# --------------------------------------------------------------------------------------------

def make_parser() -> argparse.ArgumentParser:
    ap = ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--suite", default=None, help=f"{', '.join(SUITES)}, a folder of scenario files, or "
                    f"{HM3D_PREFIX}EPISODES.json.gz (not needed with --manifest)")
    ap.add_argument("--seeds", default=None, help="seed list of a named suite, e.g. 0-49 (default: the suite's 50)")
    ap.add_argument("--purpose", default="evaluation", choices=("evaluation", "calibration", "training"),
                    help="the seed range --seeds must lie in (scenes/seeds.py): evaluation 0-999, calibration "
                    "5000-5999, training 10000 and up")
    ap.add_argument("--episodes", type=int, default=None, help="run the first N episodes of the suite")
    ap.add_argument("--manifest", default=None, help="use this suite manifest (copied to DIR/manifest.json)")
    ap.add_argument("--manifest-only", action="store_true", help="write DIR/manifest.json and exit")
    ap.add_argument("--hm3d-scenes", default="", metavar="DIR",
                    help="HM3D suites: the folder the episodes' scene_id is relative to (habitat's "
                    "scenes_dir, e.g. data/scene_datasets); default: next to the episode file")
    ap.add_argument("--variants", default="no_imagination")
    ap.add_argument("--world-model", default="auto", help="auto | comma list of layout, learned, oracle, noisy_oracle, none, "
                    "remote (imagination variants only)")
    ap.add_argument("--sweep", nargs="?", const="default", default=None, metavar="GRID",
                    help=f"noisy_oracle fidelity grid for the imagination variants (default {DEFAULT_SWEEP})")
    ap.add_argument("--latency", default="modelled", help="modelled | flashworld | measured | fixed:SECONDS, or a "
                    "comma list of them; modelled (the backend's bench figure) keeps episodes deterministic "
                    "(imagination variants)")
    ap.add_argument("--instruction", default="manifest", help="manifest | plain | hinted, or a comma list: the "
                    "manifest's instructions, the target only ('find a chair'), or a landmark hint ('find the chair "
                    "near the desk'; evaluation/instructions.py); a mode other than manifest is a condition of the run")
    ap.add_argument("--workers", type=int, default=None, help="parallel episodes (local default 1; ray default: "
                    "the cluster's CPUs)")
    ap.add_argument("--executor", default="local", choices=EXECUTORS)
    ap.add_argument("--ray-address", default=None, help="Ray cluster address (e.g. auto, ray://HOST:10001); "
                    "default: a local Ray")
    ap.add_argument("--episodes-per-worker", type=int, default=8,
                    help="local executor: episodes a worker process serves before it is replaced (default 8: "
                    "the ~2.5 s interpreter + pydrake start-up was +25-30 %% of the run with a fresh process per "
                    "episode, +4-7 %% with 8; a raise, crash or timeout still costs only that episode; 1: a fresh "
                    "process per episode)")
    ap.add_argument("--segmenter", default="ground_truth", metavar="ground_truth|noisy",
                    help="the labels the navigator maps: the renderer's ground truth (default) or the simulated "
                         "noisy segmenter at its documented default (systems/perception/segmentation."
                         "NoisySegmenterConfig: misses by range and size, confusions, spurious blobs); a comma list "
                         "runs each; noisy is a condition of the run (segmenter=noisy, part of its key)")
    ap.add_argument("--collision-monitor", default="", metavar="on|off|FILE.yaml",
                    help="the collision monitor before the robot (systems/control/collision_monitor.py); default: "
                         "the navigator config's (off); results then carry collision_monitor {stops, slows, faults}")
    ap.add_argument("--out", required=True)
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--retry-errors", action="store_true", help="with --resume, run episodes recorded as error again")
    ap.add_argument("--timeout", type=float, default=1800.0, help="per-episode timeout (s)")
    ap.add_argument("--max-steps", type=int, default=None)
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--height", type=int, default=240)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--color-scale", type=float, default=1.0, help="colour/label render scale (0.5 ~2x faster)")
    ap.add_argument("--color-mode", default="shaded_labels", choices=("shaded_labels", "render"),
                    help="colour image source (systems/rgbd_sensor.SensorConfig.color_mode)")
    ap.add_argument("--no-report", action="store_true", help="skip report.md and the plots (summary.json only)")
    ap.add_argument("--progress", default="auto", choices=("auto", "bar", "lines"),
                    help="tqdm bar on stderr (auto: when stderr is a terminal) or one line per episode")
    return ap


def _check_args(args) -> None:
    """Every check of the command line that needs no manifest: run before anything is written."""
    if args.suite is None and args.manifest is None:
        raise UsageError("--suite or --manifest is required")
    for name in ("workers", "episodes"):
        v = getattr(args, name)
        if v is not None and v < (0 if name == "workers" and args.executor == "ray" else 1):
            raise UsageError(f"--{name} must be >= 1 (got {v})")
    if args.episodes_per_worker < 1:
        raise UsageError(f"--episodes-per-worker must be >= 1 (got {args.episodes_per_worker})")
    if args.timeout <= 0:
        raise UsageError("--timeout must be > 0")
    if args.max_steps is not None and args.max_steps < 1:
        raise UsageError("--max-steps must be >= 1")
    if args.retry_errors and not args.resume:
        raise UsageError("--retry-errors needs --resume")
    if args.hm3d_scenes and not Path(args.hm3d_scenes).is_dir():
        raise UsageError(f"--hm3d-scenes {args.hm3d_scenes}: not a folder")
    check_run_options(args)
    if args.executor == "ray":
        import_ray()  # fail before any work, with the install hint


def run(args) -> int:
    _check_args(args)
    out = Path(args.out)
    seeds = parse_seeds(args.seeds) if args.seeds else None
    manifest, how = resolve_manifest(out, args.suite, seeds, purpose=args.purpose,
                                     manifest_path=Path(args.manifest) if args.manifest else None,
                                     resume=args.resume)
    version = f", scene generator version {manifest.generator_version}" if manifest.generator_version else ""
    print(f"manifest {out / 'manifest.json'} ({how}): suite {manifest.suite}, {len(manifest.episodes)} episodes, "
          f"{manifest.source}{version}", flush=True)
    if args.manifest_only:
        return 0
    episodes = manifest_for_seeds(manifest, args.suite or "", seeds)
    if args.episodes is not None:
        episodes = select_episodes(type(manifest)(suite=manifest.suite, source=manifest.source,
                                                  episodes=tuple(episodes)), args.episodes)
    args.suite_name = args.suite if args.suite in SUITES else manifest.suite
    specs = build_specs(args, episodes)
    keys = {s.key for s in specs}
    prior = [r for r in read_results(out / "results.jsonl") if r.get("key") in keys] if args.resume else []
    done = {r.get("key") for r in prior if not (args.retry_errors and r.get("outcome") == "error")}
    todo = len([s for s in specs if s.key not in done])
    print(f"{len(specs)} episodes x variants, {len(specs) - todo} already in {out / 'results.jsonl'}, {todo} to run "
          f"({args.executor} executor)", flush=True)
    prog = Progress(todo, [r for r in prior if r.get("key") in done],
                    bar={"auto": None, "bar": True, "lines": False}[args.progress])
    log_invocation(out, args, len(specs), todo)
    t0 = time.time()
    try:
        run_specs(specs, out, workers=args.workers, timeout_s=args.timeout, resume=args.resume, progress=prog,
                  executor=args.executor, ray_address=args.ray_address, episodes_per_worker=args.episodes_per_worker,
                  retry_errors=args.retry_errors)
    except KeyboardInterrupt:
        prog.close()
        print(f"\ninterrupted: finished episodes are in {out / 'results.jsonl'}; rerun with --resume", file=sys.stderr)
        return 130
    prog.close()
    from evaluation.report import write_report

    try:
        paths = write_report(out, plots=not args.no_report, markdown=not args.no_report)
    except Exception as e:  # noqa: BLE001 - the results are safe; say how to retry the report
        print(f"evaluate.py: the report failed ({type(e).__name__}: {e}); the results are in "
              f"{out / 'results.jsonl'}: rerun scripts/report.py {out}", file=sys.stderr)
        return 1
    print((out / "summary.md").read_text())
    print(f"total wall {time.time() - t0:.0f} s; " + ", ".join(str(p) for p in paths))
    return 0


def main(argv=None) -> int:
    args = make_parser().parse_args(argv)
    try:
        return run(args)
    except (UsageError, SuiteError, ExecutorError) as e:
        return fail("evaluate.py", e)


if __name__ == "__main__":
    sys.exit(main())
