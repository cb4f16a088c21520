#!/usr/bin/env python3
"""Trains the `learned` world model (issue 16, item 3) on procedural scenes of the TRAINING seed
range only (scenes/seeds.py: 10000 and up) and writes the weights + a model card.

    .venv/bin/python scripts/train_world_model.py --threads 1 --minutes 12 \\
        [--homes-seeds 10000-10299] [--apartment-seeds 10000-10299] [--val-seeds 19000-19019] \\
        [--walks 10] [--seed 0] [--out models/world_model/learned.pt] [--card models/world_model/MODEL_CARD.json]

Partial maps are made the way the robot makes them (wm_net/data.py: 2D visibility from poses of
random walks from the start, camera FOV or an in-place turn, 5 m), the loss is taken on hidden
cells only.  ``--minutes`` is the optimisation budget (data generation comes before it, about
0.5 s per scene).  Progress bars: tqdm on stderr.  Every seed is checked against the training
range before any work.  Exit status 2 for a bad command line (evaluation/cli.py).
"""

import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from evaluation.cli import ArgumentParser, UsageError, fail  # noqa: E402

PROG = "train_world_model.py"


def _git_commit() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True, timeout=10)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT,
                               capture_output=True, text=True, timeout=10).stdout.strip()
        return out.stdout.strip() + ("+dirty" if dirty else "")
    except Exception:  # noqa: BLE001
        return "unknown"


def main(argv=None) -> int:
    ap = ArgumentParser(prog=PROG, description=__doc__.split("\n")[1])
    ap.add_argument("--homes-seeds", default="10000-10299", help="homes generator seeds (training range)")
    ap.add_argument("--apartment-seeds", default="10000-10299", help="apartment generator seeds (training range)")
    ap.add_argument("--val-seeds", default="19000-19019", help="held-out seeds (training range, both families) for the validation loss")
    ap.add_argument("--walks", type=int, default=16, help="samples (random walks) per scene")
    ap.add_argument("--minutes", type=float, default=20.0, help="optimisation budget (wall minutes)")
    ap.add_argument("--cache", default="", help="an .npz of the generated samples: written after generation, "
                    "read instead of generating when it exists with the same seeds / walks / seed")
    ap.add_argument("--max-steps", type=int, default=100_000, help="optimiser step cap")
    ap.add_argument("--threads", type=int, default=2, help="torch threads (set explicitly)")
    ap.add_argument("--goal-weight", type=float, default=1.0, help="cross-entropy weight of the goal classes")
    ap.add_argument("--init", default="", help="weights to start from (fine-tuning; same architecture)")
    ap.add_argument("--seed", type=int, default=0, help="seed of sampling, initialisation and batches")
    ap.add_argument("--out", default=str(ROOT / "models/world_model/learned.pt"))
    ap.add_argument("--card", default=str(ROOT / "models/world_model/MODEL_CARD.json"))
    args = ap.parse_args(argv)
    from evaluation.suites import parse_seeds
    from scenes.seeds import SeedRangeError, check_seeds
    try:
        seeds = {k: parse_seeds(getattr(args, k)) for k in ("homes_seeds", "apartment_seeds", "val_seeds")}
        for k, s in seeds.items():
            check_seeds(s, "training")
        overlap = set(seeds["val_seeds"]) & (set(seeds["homes_seeds"]) | set(seeds["apartment_seeds"]))
        if overlap:
            raise UsageError(f"--val-seeds overlap the training seeds: {sorted(overlap)[:5]}")
        if args.walks < 1 or args.minutes <= 0 or args.threads < 1:
            raise UsageError("--walks and --threads must be >= 1 and --minutes > 0")
    except (UsageError, SeedRangeError, ValueError) as e:
        return fail(PROG, e)

    import torch
    from tqdm import tqdm
    torch.set_num_threads(args.threads)
    from systems.imagination.observed_map import ObservedMapSpec
    from systems.imagination.world_models.wm_net import classes as C
    from systems.imagination.world_models.wm_net.data import SampleConfig, camera_defaults, make_samples
    from systems.imagination.world_models.wm_net.net import NetConfig, count_parameters, save_weights
    from systems.imagination.world_models.wm_net.train import TrainConfig, evaluate_loss, train

    commit = _git_commit()  # at the start: the code that trains (later edits must not relabel it)
    cfg = SampleConfig(walks_per_scene=args.walks, **camera_defaults())
    spec = ObservedMapSpec()
    t0 = time.perf_counter()
    n_scenes = len(seeds["homes_seeds"]) + len(seeds["apartment_seeds"]) + 2 * len(seeds["val_seeds"])
    from systems.imagination.world_models.wm_net.data import load_samples, save_samples
    key = json.dumps({"seeds": [args.homes_seeds, args.apartment_seeds, args.val_seeds], "walks": args.walks,
                      "seed": args.seed, "cfg": __import__("dataclasses").asdict(cfg)}, sort_keys=True)
    cached = load_samples(args.cache, key) if args.cache else None
    if cached is not None:
        samples, val = cached
        print(f"samples read from {args.cache}", file=sys.stderr)
    else:
        bar = tqdm(total=n_scenes, desc="scenes", unit="scene", file=sys.stderr)
        samples = make_samples(["homes"], seeds["homes_seeds"], cfg, spec, sample_seed=args.seed, progress=bar.update)
        samples = samples.concat([samples, make_samples(["apartment"], seeds["apartment_seeds"], cfg, spec,
                                                        sample_seed=args.seed, progress=bar.update)])
        val = make_samples(["homes", "apartment"], seeds["val_seeds"], cfg, spec, sample_seed=args.seed + 1,
                           progress=bar.update)
        bar.close()
        if args.cache:
            save_samples(args.cache, key, samples, val)
    data_s = time.perf_counter() - t0
    print(f"{len(samples)} training samples, {len(val)} validation samples in {data_s:.0f} s", file=sys.stderr)

    tcfg = TrainConfig(max_steps=args.max_steps, goal_weight=args.goal_weight)
    ncfg = NetConfig()
    init = None
    if args.init:
        from systems.imagination.world_models.wm_net.net import load_weights
        init, init_meta = load_weights(args.init)
        ncfg = init.cfg
    pbar = tqdm(desc="train", unit="step", file=sys.stderr)

    def prog(step, loss):
        pbar.update(1)
        if step % 10 == 0:
            pbar.set_postfix(loss=f"{loss:.3f}")

    model, hist = train(samples, ncfg, tcfg, seed=args.seed, minutes=args.minutes, progress=prog,
                        val_samples=val, val_every=250, init=init)
    pbar.close()
    val_loss = evaluate_loss(model, val, tcfg)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    card = {
        "model": "learned world model: ensemble of small UNets over the egocentric observed-map crop (issue 16)",
        "weights": out.name,
        "git_commit": commit,
        "torch_version": torch.__version__,
        "threads": args.threads,
        "seed": args.seed,
        "seed_ranges": {"homes": args.homes_seeds, "apartment": args.apartment_seeds,
                        "validation (homes + apartment)": args.val_seeds,
                        "purpose": "training (scenes/seeds.py: 10000 and up); no evaluation, calibration or hand-written scene"},
        "n_scenes": {fam: int(len({s for s, f in zip(samples.scene_seed, samples.family) if f == fam}))
                     for fam in ("homes", "apartment")},
        "n_samples": len(samples), "n_val_samples": len(val),
        "sample_config": __import__("dataclasses").asdict(cfg),
        "crop": __import__("dataclasses").asdict(spec),
        "net": __import__("dataclasses").asdict(ncfg), "train": __import__("dataclasses").asdict(tcfg),
        "parameters": count_parameters(model),
        "classes": list(C.CLASS_NAMES),
        "steps": hist["steps"], "data_time_s": round(data_s, 1), "train_time_s": round(hist["train_time_s"], 1),
        "train_loss_first_50": float(sum(hist["loss"][:50]) / max(1, len(hist["loss"][:50]))),
        "train_loss_last_50": float(sum(hist["loss"][-50:]) / max(1, len(hist["loss"][-50:]))),
        "val_loss_hidden_cells": val_loss,
        "val_curve": [[s, round(v, 4)] for s, v in zip(hist["val_step"], hist["val_loss"])],
        "init": (f"fine-tuned from {args.init} (trained at {init_meta.get('git_commit', '?')})" if args.init else "none"),
        "offline_metrics": "docs/world_model_offline.md (scripts/eval_world_model.py on evaluation seeds)",
        "command": "scripts/train_world_model.py " + " ".join(argv if argv is not None else sys.argv[1:]),
    }
    save_weights(model, out, extra={"git_commit": commit, "seed_ranges": card["seed_ranges"]})
    card["weights_bytes"] = out.stat().st_size
    Path(args.card).write_text(json.dumps(card, indent=1) + "\n")
    print(f"wrote {out} ({out.stat().st_size / 1e6:.2f} MB) and {args.card}; val loss {val_loss:.4f}, "
          f"{hist['steps']} steps in {hist['train_time_s']:.0f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
