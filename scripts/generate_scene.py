#!/usr/bin/env python
"""Writes one procedurally generated scenario file.

    python scripts/generate_scene.py --family occlusion --seed 7 --out /tmp/occlusion_0007.yaml
"""

from __future__ import annotations

import sys

from evaluation.cli import ArgumentParser
from scenes.generator import FAMILIES, GenerationError, generate
from scenes.scenario import save_scenario


def main(argv=None) -> int:
    ap = ArgumentParser(prog="generate_scene.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--family", required=True, choices=FAMILIES)
    ap.add_argument("--seed", required=True, type=int)
    ap.add_argument("--out", required=True, help="scenario YAML file to write")
    args = ap.parse_args(argv)
    if args.seed < 0:
        ap.error(f"--seed must be >= 0 (got {args.seed})")
    try:
        sc = generate(args.family, args.seed)
    except GenerationError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    save_scenario(sc, args.out)
    print(f"wrote {args.out}: {sc.name}, target {sc.target}, {len(sc.rooms)} rooms, "
          f"{len(sc.objects)} objects, {len(sc.hazards)} hazards (scene generator version {sc.generator.version})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
