#!/usr/bin/env python
"""Run a suite of episodes for several variants, in worker processes, with resumable results.

    python scripts/evaluate.py --suite apartment --seeds 0-19 --variants no_imagination,frontier,random \
        --workers 2 --out out/apartment

Writes DIR/results.jsonl (one line per finished episode), DIR/summary.json and DIR/summary.md.
Suites are procedural families (apartment | objectnav (= apartment) | occlusion | unknown_risk)
with a seed range, or a folder of scenario files.
"""

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from evaluation.runner import EpisodeSpec, read_results, run_specs  # noqa: E402
from evaluation.summary import markdown_table, summarize  # noqa: E402

FAMILY_ALIASES = {"objectnav": "apartment", "apartment": "apartment", "occlusion": "occlusion",
                  "unknown_risk": "unknown_risk"}


def parse_seeds(text: str) -> list[int]:
    out = []
    for part in text.split(","):
        if "-" in part:
            a, b = part.split("-")
            out.extend(range(int(a), int(b) + 1))
        elif part:
            out.append(int(part))
    return out


def build_specs(args) -> list[EpisodeSpec]:
    variants = [v for v in args.variants.split(",") if v]
    wms = [w for w in args.world_model.split(",") if w]
    specs = []
    if Path(args.suite).is_dir():
        episodes = [(p.stem, str(p)) for p in sorted(Path(args.suite).glob("*.yaml"))]
        suite = Path(args.suite).name
    else:
        if args.suite not in FAMILY_ALIASES:
            raise SystemExit(f"unknown suite {args.suite!r}; known: {', '.join(FAMILY_ALIASES)} or a folder")
        fam = FAMILY_ALIASES[args.suite]
        episodes = [(f"{fam}_{s:04d}", f"{fam}:{s}") for s in parse_seeds(args.seeds)]
        suite = args.suite
    for eid, scen in episodes:
        for v in variants:
            for wm in wms:
                specs.append(EpisodeSpec(suite=suite, episode_id=eid, scenario=scen, variant=v, world_model=wm,
                                         max_steps=args.max_steps, width=args.width, height=args.height,
                                         seed=args.seed, extra=(("color_scale", args.color_scale),
                                                                ("color_mode", args.color_mode),
                                                                ("latency", args.latency))))
    return specs


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--suite", required=True)
    ap.add_argument("--seeds", default="0-49")
    ap.add_argument("--variants", default="no_imagination")
    ap.add_argument("--world-model", default="none")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--out", required=True)
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--timeout", type=float, default=1800.0, help="per-episode timeout (s)")
    ap.add_argument("--max-steps", type=int, default=None)
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--height", type=int, default=240)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--color-scale", type=float, default=1.0, help="colour/label render scale (0.5 ~2x faster)")
    ap.add_argument("--color-mode", default="shaded_labels", choices=("shaded_labels", "render"),
                    help="colour image source (systems/rgbd_sensor.SensorConfig.color_mode)")
    ap.add_argument("--latency", default="measured", help="measured | fixed:SECONDS (imagination variants)")
    args = ap.parse_args(argv)
    specs = build_specs(args)
    out = Path(args.out)
    t0 = time.time()
    n = [0]

    def progress(r):
        n[0] += 1
        print(f"[{n[0]}/{len(specs)}] {r.get('key')} outcome={r.get('outcome')} spl={r.get('spl')} "
              f"steps={r.get('steps')} wall={r.get('wall_time_s')}", flush=True)

    run_specs(specs, out, workers=args.workers, timeout_s=args.timeout, resume=args.resume, progress=progress)
    results = read_results(out / "results.jsonl")
    summary = summarize(results)
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    (out / "summary.md").write_text(markdown_table(summary) + "\n")
    print(markdown_table(summary))
    print(f"total wall {time.time() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
