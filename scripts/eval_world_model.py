#!/usr/bin/env python3
"""Offline metrics of the `learned` world model on EVALUATION seeds (issue 16, item 4), against
`layout`'s rules on the same crops and a prior-only baseline counted on training seeds.

    .venv/bin/python scripts/eval_world_model.py --threads 1 [--families homes,occlusion] [--seeds 0-99] \\
        [--walks 3] [--prior-seeds 10000-10099] [--weights models/world_model/learned.pt] \\
        [--out docs/world_model_offline.md] [--json out/wm_offline.json]

Samples: per scene the start view and ``--walks``-1 random walks from the start (wm_net/data.py,
the training recipe with another sample seed); hidden cells only.  occlusion is a family the model
never trained on.  Metric definitions and the baselines: systems/imagination/world_models/wm_net/metrics.py.
Exit status 2 for a bad command line (evaluation/cli.py), e.g. missing weights.
"""

import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from evaluation.cli import ArgumentParser, UsageError, fail  # noqa: E402

PROG = "eval_world_model.py"
METRICS = (("occupancy_iou", "occupancy IoU"), ("target_recall", "target recall"),
           ("target_precision", "target precision"), ("target_auc", "target AUC"), ("ece_occupancy", "ECE (occupancy)"))


def _fmt(v) -> str:
    return "—" if v is None or v != v else f"{v:.3f}"


def main(argv=None) -> int:
    ap = ArgumentParser(prog=PROG, description=__doc__.split("\n")[1])
    ap.add_argument("--families", default="homes,occlusion")
    ap.add_argument("--seeds", default="0-99", help="evaluation seeds (scenes/seeds.py: 0-999)")
    ap.add_argument("--walks", type=int, default=3, help="samples per scene (the start view + walks-1 random walks)")
    ap.add_argument("--prior-seeds", default="10000-10099", help="training seeds (homes + apartment) the prior baseline is counted on")
    ap.add_argument("--weights", default=str(ROOT / "models/world_model/learned.pt"))
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--seed", type=int, default=7, help="sample seed (walks)")
    ap.add_argument("--out", default=str(ROOT / "docs/world_model_offline.md"))
    ap.add_argument("--json", default="")
    ap.add_argument("--target-threshold", type=float, default=None,
                    help="P(target) threshold of recall / precision (default: the backend's target_min_probability)")
    ap.add_argument("--choose-threshold", default="", metavar="SEEDS",
                    help="instead: print the F1-optimal target threshold on these TRAINING-range seeds (homes + "
                         "apartment; the backend's target_min_probability is chosen this way) and exit")
    args = ap.parse_args(argv)
    from evaluation.suites import parse_seeds
    from scenes.generator import FAMILIES
    from scenes.seeds import SeedRangeError, check_seeds
    try:
        fams = [f.strip() for f in args.families.split(",") if f.strip()]
        bad = [f for f in fams if f not in FAMILIES]
        if bad or not fams:
            raise UsageError(f"unknown family {', '.join(bad) or '(none)'} (known: {', '.join(FAMILIES)})")
        seeds = parse_seeds(args.seeds)
        check_seeds(seeds, "evaluation")
        prior_seeds = parse_seeds(args.prior_seeds)
        check_seeds(prior_seeds, "training")
        choose = parse_seeds(args.choose_threshold) if args.choose_threshold else []
        check_seeds(choose, "training")
        if args.walks < 1 or args.threads < 1:
            raise UsageError("--walks and --threads must be >= 1")
        from systems.imagination.world_models.wm_net.net import WeightsError, load_weights
        try:
            model, meta = load_weights(args.weights)
        except WeightsError as e:
            raise UsageError(str(e)) from None
    except (UsageError, SeedRangeError, ValueError) as e:
        return fail(PROG, e)

    import dataclasses

    import numpy as np
    import torch
    from tqdm import tqdm
    torch.set_num_threads(args.threads)
    from systems.imagination.observed_map import ObservedMapSpec
    from systems.imagination.world_models.learned import LearnedConfig
    from systems.imagination.world_models.wm_net import metrics as M
    from systems.imagination.world_models.wm_net.data import SampleConfig, camera_defaults, make_samples

    cfg = SampleConfig(walks_per_scene=args.walks, **camera_defaults())
    spec = ObservedMapSpec()
    t0 = time.perf_counter()
    if choose:
        s = make_samples(["homes", "apartment"], choose, dataclasses.replace(cfg, walks_per_scene=10), spec,
                         purpose="training", sample_seed=args.seed)
        out = M.learned_output(model, s)
        t, f1 = M.choose_target_threshold(s, out)
        print(json.dumps({"seeds": args.choose_threshold, "samples": len(s), "target_threshold": t, "f1": f1,
                          "at_0.2": M.metrics(s, dataclasses.replace(out, target_pred=out.target_score >= 0.2))}))
        return 0
    bar = tqdm(total=2 * len(prior_seeds) + len(fams) * len(seeds), desc="scenes", unit="scene", file=sys.stderr)
    prior_train = make_samples(["homes", "apartment"], prior_seeds, dataclasses.replace(cfg, walks_per_scene=6), spec,
                               purpose="training", sample_seed=args.seed, progress=bar.update)
    prior = M.PriorBaseline(prior_train)
    del prior_train
    results = {}
    for fam in fams:
        s = make_samples([fam], seeds, cfg, spec, purpose="evaluation", sample_seed=args.seed, progress=bar.update)
        start = np.arange(len(s)) % args.walks == 0  # the start view of each scene
        unseen = ~np.any(s.known & (s.obs_cls.astype(np.int64) == s.target_class.astype(np.int64)[:, None, None]),
                         axis=(1, 2))  # no cell of the target observed: what imagination is for
        thr = LearnedConfig().target_min_probability if args.target_threshold is None else args.target_threshold
        outs = {"learned": M.learned_output(model, s, target_threshold=thr), "prior": prior.output(s, thr),
                "layout (rules on the grid)": M.layout_grid_output(s, spec, hfov_deg=cfg.hfov_deg)}
        res = {}
        for name, out in outs.items():
            res[name] = M.metrics(s, out)
            for view, sel in (("start_view", start), ("target_unseen", unseen)):
                sub = s.__class__(**{f.name: (getattr(s, f.name)[sel] if f.name != "family"
                                             else [x for x, k in zip(s.family, sel) if k])
                                    for f in dataclasses.fields(s)})
                sub_out = M.MethodOutput(**{f.name: (None if getattr(out, f.name) is None else getattr(out, f.name)[sel])
                                            for f in dataclasses.fields(out)})
                res[name][view] = M.metrics(sub, sub_out)
                res[name][view]["samples"] = int(sel.sum())
        results[fam] = {"scenes": int(len(set(s.scene_seed))), "samples": len(s), "methods": res}
    bar.close()
    wall = time.perf_counter() - t0

    lines = ["# Learned world model: offline map-completion metrics (issue 16, item 4)", "",
             f"Written by `scripts/eval_world_model.py {' '.join(argv if argv is not None else sys.argv[1:])}` "
             f"(weights `{Path(args.weights).name}`, trained at commit {meta.get('git_commit', '?')}; "
             f"this table in {wall:.0f} s).",
             "",
             f"Evaluation seeds {args.seeds} of each family; per scene the start view and {args.walks - 1} random "
             "walks from the start (the training recipe, another sample seed); **hidden cells only**. "
             "`occlusion` is a family the model never trained on (trained on homes + apartment, seeds 10000+). "
             f"Prior baseline counted on training seeds {args.prior_seeds} (homes + apartment). "
             "Definitions and baselines: `systems/imagination/world_models/wm_net/metrics.py` "
             "(layout: its rules emulated on the grid — its target hypothesis placed every time, an upper bound "
             "of its recall; layout's confidences are not cell probabilities, so no ECE).", ""]
    titles = {"all": "All samples", "start_view": "Start views only",
              "target_unseen": "Samples whose target is entirely unseen (no target cell observed: what imagination is for)"}
    for view in ("all", "start_view", "target_unseen"):
        lines += [f"## {titles[view]}", "",
                  "| family | method | samples | hidden cells | " + " | ".join(h for _, h in METRICS) + " |",
                  "|---|---|---|---|" + "---|" * len(METRICS)]
        for fam, r in results.items():
            for name, m in r["methods"].items():
                mm = m if view == "all" else m[view]
                lines.append(f"| {fam} ({r['scenes']} scenes) | {name} | {mm.get('samples', r['samples'])} | {mm['hidden_cells']} | "
                             + " | ".join(_fmt(mm[k]) for k, _ in METRICS) + " |")
        lines.append("")
    thr = LearnedConfig().target_min_probability if args.target_threshold is None else args.target_threshold
    lines += [f"Target recall / precision: cells with P(target) ≥ {thr} (the "
              "backend's `target_min_probability`, chosen F1-optimal on training-range validation seeds with "
              "`--choose-threshold`, never on these seeds) against the hidden cells of the scene's target "
              "category; AUC is threshold-free.", ""]
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text("\n".join(lines) + "\n")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(results, indent=1) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
