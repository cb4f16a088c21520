#!/usr/bin/env python
"""Planner-clearance diagnostics of a results folder (evaluation/feasibility.py).

    python scripts/planner_feasibility.py docs/results/v2/occlusion50 [--radii 0.383,0.433,0.483] [--json out.json]

Prints, per robot radius, how many episodes' success regions are unreachable from the start on the
ground-truth grid rebuilt at that radius, and how many of each variant's failures lie there.
Exit 2 on a missing folder / manifest / results.
"""

import argparse
import dataclasses
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from evaluation.feasibility import DEFAULT_RADII, feasibility, feasibility_table  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="planner_feasibility.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("results_dir", type=Path)
    ap.add_argument("--radii", default=",".join(f"{r:g}" for r in DEFAULT_RADII))
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args(argv)
    try:
        radii = tuple(float(x) for x in a.radii.split(",") if x.strip())
    except ValueError:
        print(f"planner_feasibility.py: error: --radii {a.radii!r}: expected numbers", file=sys.stderr)
        return 2
    if not (a.results_dir / "manifest.json").is_file():
        print(f"planner_feasibility.py: error: no manifest.json in {a.results_dir}", file=sys.stderr)
        return 2
    try:
        rows = feasibility(a.results_dir, radii)
    except Exception as e:  # noqa: BLE001 - one line for the user
        print(f"planner_feasibility.py: error: {type(e).__name__}: {e}", file=sys.stderr)
        return 2
    print(feasibility_table(rows), end="")
    if a.json is not None:
        a.json.write_text(json.dumps([dataclasses.asdict(r) for r in rows], indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
