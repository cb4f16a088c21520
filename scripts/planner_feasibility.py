#!/usr/bin/env python
"""Planner-clearance diagnostics of a results folder (evaluation/feasibility.py).

    python scripts/planner_feasibility.py docs/results/v2/occlusion50 [--radii 0.383,0.433,0.483] [--json out.json]

Prints, per robot radius, how many episodes' success regions are unreachable from the start on the
ground-truth grid rebuilt at that radius, and how many of each variant's failures lie there.
Exit 2 on a missing folder / manifest / results.
"""

import dataclasses
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from evaluation.cli import ArgumentParser, fail  # noqa: E402
from evaluation.feasibility import DEFAULT_RADII, feasibility, feasibility_table  # noqa: E402


PROG = "planner_feasibility.py"


def main(argv=None) -> int:
    ap = ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0])
    ap.add_argument("results_dir", type=Path)
    ap.add_argument("--radii", default=",".join(f"{r:g}" for r in DEFAULT_RADII))
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args(argv)
    try:
        radii = tuple(float(x) for x in a.radii.split(",") if x.strip())
    except ValueError:
        return fail(PROG, f"--radii {a.radii!r}: expected numbers")
    if not (a.results_dir / "manifest.json").is_file():
        return fail(PROG, f"no manifest.json in {a.results_dir}")
    try:
        rows = feasibility(a.results_dir, radii)
    except Exception as e:  # noqa: BLE001 - one line for the user
        return fail(PROG, f"{type(e).__name__}: {e}")
    print(feasibility_table(rows), end="")
    if a.json is not None:
        a.json.write_text(json.dumps([dataclasses.asdict(r) for r in rows], indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
