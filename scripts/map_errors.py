#!/usr/bin/env python
"""How wrong was the robot's final map? Phantom pits and obstacles per episode (evaluation/map_errors.py)

    python scripts/map_errors.py docs/results/v15/occlusion_seeds100
    python scripts/map_errors.py DIR --list 10      # also the 10 episodes with the most phantom pit cells

Reads each result's trace (its final observed occupancy) and rebuilds the episode's scene from the
run's manifest; an evaluator-side diagnostic (the navigator never sees the scene), no result
changes. Prints per group: episodes with a trace, how many final maps hold phantom pit cells
(NEGATIVE cells more than 0.2 m from every true pit) and phantom obstacle cells (OCCUPIED more
than 0.15 m from every true obstacle, > 20 cells), their totals, and the failure classes of the
episodes with phantom pits. Results without a trace (runs from before issue 13) are skipped and
counted.
"""

import argparse
import sys
from collections import Counter, defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from evaluation.cli import ArgumentParser, UsageError, check_dir, fail  # noqa: E402
from evaluation.report import group_label  # noqa: E402
from evaluation.runner import latest_results, read_results  # noqa: E402

OBSTACLE_REPORT_MIN = 20  # a final map with more phantom obstacle cells than this is counted


def errors_of(results_dir: Path, results: list[dict]) -> tuple[list[tuple[dict, dict]], int]:
    """[(result, MapErrors.as_dict())] for the results with a trace, and the number without."""
    from evaluation.inspect import MANIFEST_FILE, InspectError, load_result_trace, scenario_of_result  # noqa: PLC0415 - heavy
    from evaluation.map_errors import map_errors  # noqa: PLC0415
    from evaluation.suites import SuiteError, load_manifest  # noqa: PLC0415

    try:
        manifest = load_manifest(results_dir / MANIFEST_FILE)
    except SuiteError as e:
        raise InspectError(str(e)) from None
    rows, skipped = [], 0
    for r in results:
        if not r.get("trace"):
            skipped += 1
            continue
        trace = load_result_trace(results_dir, r)
        if trace.final_occupancy.size == 0:
            skipped += 1
            continue
        sc = scenario_of_result(results_dir, r, manifest)
        rows.append((r, map_errors(sc, trace.final_occupancy, trace.final_occupancy_frame).as_dict()))
    return rows, skipped


def group_table(rows: list[tuple[dict, dict]]) -> str:
    groups = defaultdict(list)
    for r, e in rows:
        groups[group_label(r)].append((r, e))
    lines = ["| group | episodes | maps with phantom pits | phantom pit cells | maps with > "
             f"{OBSTACLE_REPORT_MIN} phantom obstacle cells | classes of the episodes with phantom pits |",
             "|---|---|---|---|---|---|"]
    for g, items in sorted(groups.items()):
        with_pits = [(r, e) for r, e in items if e["phantom_pit_cells"] > 0]
        cls = Counter(str(r.get("failure_class", "?")) for r, _ in with_pits)
        lines.append(f"| {g} | {len(items)} | {len(with_pits)} | {sum(e['phantom_pit_cells'] for _, e in items)} | "
                     f"{sum(e['phantom_obstacle_cells'] > OBSTACLE_REPORT_MIN for _, e in items)} | "
                     + (", ".join(f"{k} {v}" for k, v in sorted(cls.items())) or "–") + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = ArgumentParser(prog="map_errors.py", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("results_dir", help="an evaluate.py output folder (results.jsonl, manifest.json, traces/)")
    ap.add_argument("--list", type=int, default=0, metavar="N",
                    help="also list the N episodes with the most phantom pit cells")
    args = ap.parse_args(argv)
    try:
        d = check_dir(args.results_dir, "results folder")
        if not (d / "results.jsonl").is_file():
            raise UsageError(f"results folder {d}: no results.jsonl")
        if args.list < 0:
            raise UsageError(f"--list {args.list}: expected a count >= 0")
        results = [r for r in latest_results(read_results(d / "results.jsonl")) if "episode_id" in r]
    except UsageError as e:
        return fail("map_errors.py", e)
    from evaluation.inspect import InspectError  # noqa: PLC0415

    try:
        rows, skipped = errors_of(d, results)
    except InspectError as e:  # a trace that will not load, a scene that will not rebuild
        return fail("map_errors.py", e)
    print(f"{len(rows)} episodes with a final map ({skipped} without a trace or map, skipped)\n")
    print(group_table(rows))
    if args.list:
        worst = sorted(rows, key=lambda re_: -re_[1]["phantom_pit_cells"])[:args.list]
        print("\n| episode | group | outcome | class | phantom pit cells | phantom obstacle cells |\n|---|---|---|---|---|---|")
        for r, e in worst:
            print(f"| {r['episode_id']} | {group_label(r)} | {r.get('outcome')} | {r.get('failure_class')} | "
                  f"{e['phantom_pit_cells']} | {e['phantom_obstacle_cells']} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
