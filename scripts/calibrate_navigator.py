#!/usr/bin/env python
"""Calibration sweep of navigator settings on calibration seeds only (issue 14).

    .venv/bin/python scripts/calibrate_navigator.py --family occlusion --seeds 5000-5029 --max-steps 300 \\
        --configs '{"base": {}, "frontier": {"_variant": "frontier"}, "noheu": {"vm.w_heu": 0.0}}' \\
        --out docs/results/v3/calibration/sweep_value_map.jsonl [--workers 2]

Each config overrides fields of the variant's NavigatorConfig: ``vm.NAME`` (ValueMapParams),
``nav.NAME`` (NavigatorParams), ``sel.NAME`` (SelectorParams), ``prog.NAME`` (ProgressParams), ``plan.NAME`` (LocalPlannerConfig),
``cm.NAME`` (CollisionMonitorConfig; ``"cm.enabled": true`` turns the collision monitor on),
``_variant`` (default no_imagination). One JSON line per episode
(name, seed, outcome, steps, spl, first sighting, failure class); with --traces DIR each episode's
trace is kept there for the inspector; lines already in --out are skipped (resumable).
Seeds must lie in the calibration range (scenes/seeds.py, 5000-5999): tuning on evaluation seeds is
refused. Prints SR per config and paired wins / losses against the first config.
"""

import collections
import dataclasses
import json
import multiprocessing as mp
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


OVERRIDE_PREFIXES = ("vm.", "nav.", "sel.", "prog.", "look.", "plan.", "cm.", "_variant")


def navigator_config_of(overrides: dict):
    """(variant, NavigatorConfig) of one --configs entry; ValueError / TypeError name a bad variant
    or field."""
    from evaluation.episode import navigator_config_for_variant  # noqa: PLC0415

    overrides = dict(overrides)
    bad = [k for k in overrides if not k.startswith(OVERRIDE_PREFIXES)]
    if bad:
        raise ValueError(f"unknown override(s) {', '.join(map(repr, bad))}: expected vm.NAME, nav.NAME, sel.NAME, "
                         "prog.NAME, look.NAME, plan.NAME, cm.NAME or _variant")
    variant = overrides.pop("_variant", "no_imagination")
    nav = navigator_config_for_variant(variant)
    vm = dataclasses.replace(nav.value_map, **{k[3:]: v for k, v in overrides.items() if k.startswith("vm.")})
    prog = dataclasses.replace(nav.navigator.progress, **{k[5:]: v for k, v in overrides.items() if k.startswith("prog.")})
    sel = dataclasses.replace(nav.navigator.selector, **{k[4:]: v for k, v in overrides.items() if k.startswith("sel.")})
    look = dataclasses.replace(nav.navigator.look, **{k[5:]: v for k, v in overrides.items() if k.startswith("look.")})
    npar = dataclasses.replace(nav.navigator, progress=prog, selector=sel, look=look,
                               **{k[4:]: v for k, v in overrides.items() if k.startswith("nav.")})
    plan = dataclasses.replace(nav.planner, **{k[5:]: v for k, v in overrides.items() if k.startswith("plan.")})
    # cm.NAME: CollisionMonitorConfig (systems/control/collision_monitor.py); "cm.enabled": true turns it on.
    cm = dataclasses.replace(nav.collision_monitor, **{k[3:]: v for k, v in overrides.items() if k.startswith("cm.")})
    return variant, dataclasses.replace(nav, value_map=vm, navigator=npar, planner=plan, collision_monitor=cm)


def check_args(family: str, seeds_text: str, configs_text: str) -> tuple[list[int], dict]:
    """(seeds, configs) of the command line, every config built once; UsageError names a bad
    family, seed list, seed range, JSON, variant or override."""
    from evaluation.cli import UsageError, check_known  # noqa: PLC0415
    from evaluation.suites import SuiteError, parse_seeds  # noqa: PLC0415
    from scenes.generator import FAMILIES  # noqa: PLC0415
    from scenes.seeds import SeedRangeError, check_seeds  # noqa: PLC0415

    check_known("scenario family (--family)", family, FAMILIES)
    try:
        seeds = parse_seeds(seeds_text)
        check_seeds(seeds, "calibration")
    except (SuiteError, SeedRangeError) as e:
        raise UsageError(f"--seeds: {e}") from None
    try:
        configs = json.loads(configs_text)
    except json.JSONDecodeError as e:
        raise UsageError(f"--configs: not JSON ({e})") from None
    if not isinstance(configs, dict) or not configs or not all(isinstance(v, dict) for v in configs.values()):
        raise UsageError("--configs: expected a non-empty JSON object {name: {override: value}}")
    for name, overrides in configs.items():
        try:
            navigator_config_of(overrides)
        except (ValueError, TypeError) as e:
            raise UsageError(f"--configs {name!r}: {e}") from None
    return seeds, configs


def _run(job):
    fam, seed, name, overrides, steps, trace_dir = job
    import torch  # noqa: PLC0415 - worker process

    torch.set_num_threads(1)
    from evaluation.episode import EpisodeConfig, run_episode  # noqa: PLC0415
    from scenes.generator import generate  # noqa: PLC0415

    variant, nav = navigator_config_of(overrides)
    from evaluation.failures import classify  # noqa: PLC0415
    from evaluation.trace import write_atomic  # noqa: PLC0415

    r = run_episode(generate(fam, seed), EpisodeConfig(variant=variant, navigator=nav, max_steps=steps, trace=True))
    trace = r.pop("trace", None)
    line = dict(name=name, seed=seed, outcome=r["outcome"], steps=r["steps"], spl=r["spl"],
                seen=r["first_target_sighting_step"], message=r.get("message", ""),
                failure_class=classify(r, trace), collisions=r.get("collisions"),
                path_length_m=r.get("path_length_m"), maneuvers=r.get("planner_maneuvers"))
    if "collision_monitor" in r:
        line["collision_monitor"] = r["collision_monitor"]
    if trace_dir and trace is not None:
        write_atomic(Path(trace_dir) / trace_name(fam, name, seed), trace.to_bytes())
    return line


def trace_name(family: str, name: str, seed: int) -> str:
    """The file name of a calibration episode's trace under --traces."""
    return f"{family}_{seed:04d}__{name}.npz"


def summarise(lines: list[dict]) -> str:
    by = collections.defaultdict(dict)
    for r in lines:
        by[r["name"]][r["seed"]] = r
    names = list(by)
    out = []
    for n in names:
        v = by[n]
        classes = collections.Counter(r.get("failure_class") or "?" for r in v.values() if r["outcome"] != "success")
        out.append(f"{n}: n={len(v)} SR={sum(r['outcome'] == 'success' for r in v.values())}/{len(v)} "
                   f"false_stop={sum(r['outcome'] == 'false_stop' for r in v.values())} failures={dict(classes)}")
    ref = names[0] if names else None
    for n in names[1:]:
        common = set(by[n]) & set(by[ref])
        w = sum(by[n][s]["outcome"] == "success" and by[ref][s]["outcome"] != "success" for s in common)
        l_ = sum(by[n][s]["outcome"] != "success" and by[ref][s]["outcome"] == "success" for s in common)
        out.append(f"{n} vs {ref}: {len(common)} paired, wins {w}, losses {l_}")
    return "\n".join(out)


def main(argv=None) -> int:
    from evaluation.cli import ArgumentParser, UsageError, fail  # noqa: PLC0415

    ap = ArgumentParser(prog="calibrate_navigator.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--family", default="occlusion")
    ap.add_argument("--seeds", required=True, help="A-B (inclusive) or a comma list of seeds and ranges, calibration range")
    ap.add_argument("--max-steps", type=int, default=300)
    ap.add_argument("--configs", required=True, help="JSON {name: {override: value}}")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--traces", type=Path, default=None,
                    help="folder for each episode's trace (npz; figures: evaluation.inspect.inspect_figure)")
    a = ap.parse_args(argv)
    try:  # every argument before the first line of --out (evaluation/cli.py: one line, exit 2)
        seeds, configs = check_args(a.family, a.seeds, a.configs)
    except UsageError as e:
        return fail("calibrate_navigator.py", e)
    done = []
    if a.out.exists():
        done = [json.loads(line) for line in a.out.read_text().splitlines() if line.strip()]
    have = {(d["name"], d["seed"]) for d in done}
    jobs = [(a.family, s, n, ov, a.max_steps, str(a.traces) if a.traces else None) for n, ov in configs.items() for s in seeds if (n, s) not in have]
    a.out.parent.mkdir(parents=True, exist_ok=True)
    with mp.get_context("spawn").Pool(max(1, a.workers)) as pool, a.out.open("a") as f:
        for r in pool.imap_unordered(_run, jobs):
            f.write(json.dumps(r) + "\n")
            f.flush()
            done.append(r)
            print(r, flush=True)
    print(summarise([d for d in done if d["name"] in configs]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
