#!/usr/bin/env python
"""Which episodes of a run can be solved by a STOP on sight? (evaluation/view_points.py)

    python scripts/view_points.py docs/results/v10/occlusion_seeds100
    python scripts/view_points.py DIR --pair frontier=no_imagination     # paired, viewable episodes only
    python scripts/view_points.py DIR_A DIR_B --pair frontier=no_imagination   # groups of two runs

With several folders (runs of one manifest, e.g. two versions of the navigator) their results are
pooled, the latest line per (group, episode) kept; the cache lives in the first.

For every episode of RESULTS_DIR's manifest: the view points of its success region (cells from
which the target is seen), the fraction of the target visible from the reachable floor and the
nearest a reachable cell gets to that visible surface (``stop_gap_m``). Cached in
RESULTS_DIR/view_points.json (computed once per episode; a diagnostic, no result changes). Prints
per group: episodes, SR, how many have no view point, SR on the episodes with one, and the
failure classes of the episodes without; with ``--pair A=B`` the paired table (scripts/
compare_runs.py) on all episodes and on those with a view point.
"""

import argparse
import json
import sys
from collections import Counter, defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from evaluation.cli import ArgumentParser, UsageError, check_dir, fail  # noqa: E402
from evaluation.report import group_label, paired_runs, paired_runs_table  # noqa: E402
from evaluation.runner import latest_results, read_results  # noqa: E402

CACHE = "view_points.json"


def view_points_of(results_dir: Path, results: list[dict]) -> dict:
    """{episode_id: ViewPoints.as_dict()} for every episode of the results, from the cache when
    there (it is rewritten after every new episode: a stop loses nothing)."""
    from evaluation.inspect import scenario_of_result  # noqa: PLC0415 - heavy (Drake-free, but open3d)
    from evaluation.view_points import success_view_points  # noqa: PLC0415

    path = results_dir / CACHE
    cache = json.loads(path.read_text()) if path.is_file() else {}
    todo = {}
    for r in results:
        todo.setdefault(r["episode_id"], r)
    for ep, r in sorted(todo.items()):
        if ep in cache:
            continue
        cache[ep] = success_view_points(scenario_of_result(results_dir, r)).as_dict()
        path.write_text(json.dumps(cache, indent=1, sort_keys=True))
    return cache


def group_table(results: list[dict], vp: dict) -> str:
    groups = defaultdict(list)
    for r in results:
        groups[group_label(r)].append(r)
    lines = ["| group | episodes | SR | no view point | SR with a view point | classes without a view point |",
             "|---|---|---|---|---|---|"]
    for g, rs in sorted(groups.items()):
        sr = sum(bool(r.get("success")) for r in rs) / len(rs)
        with_vp = [r for r in rs if vp[r["episode_id"]]["viewable"]]
        without = [r for r in rs if not vp[r["episode_id"]]["viewable"]]
        sr_vp = sum(bool(r.get("success")) for r in with_vp) / len(with_vp) if with_vp else float("nan")
        cls = Counter(str(r.get("failure_class", "?")) for r in without)
        lines.append(f"| {g} | {len(rs)} | {sr:.2f} | {len(without)} | {sr_vp:.2f} (n {len(with_vp)}) | "
                     + ", ".join(f"{k} {v}" for k, v in sorted(cls.items())) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = ArgumentParser(prog="view_points.py", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("results_dirs", nargs="+", help="evaluate.py output folders (results.jsonl + manifest.json)")
    ap.add_argument("--pair", action="append", default=[], metavar="A_LABEL=B_LABEL",
                    help="paired table of group B against group A, all episodes and viewable ones (repeatable)")
    args = ap.parse_args(argv)
    try:
        dirs = [check_dir(text, "results folder") for text in args.results_dirs]
        lines = []
        for dk in dirs:
            if not (dk / "results.jsonl").is_file():
                raise UsageError(f"results folder {dk}: no results.jsonl")
            lines += read_results(dk / "results.jsonl")
        results = [r for r in latest_results(lines) if "episode_id" in r]
        labels = {group_label(r) for r in results}
        pairs = []
        for text in args.pair:
            a, sep, b = text.partition("=")
            if not sep or a not in labels or b not in labels:
                raise UsageError(f"--pair {text!r}: expected A_LABEL=B_LABEL of groups in the run "
                                 f"({', '.join(sorted(labels))})")
            pairs.append((a, b))
    except UsageError as e:
        return fail("view_points.py", e)
    from evaluation.inspect import InspectError  # noqa: PLC0415

    try:
        vp = view_points_of(dirs[0], results)
    except InspectError as e:  # an episode the manifest does not hold, a scene that will not rebuild
        return fail("view_points.py", e)
    print(f"{len(vp)} episodes: {sum(not v['viewable'] for v in vp.values())} without a view point in the success "
          f"region, {sum(not v['stoppable'] for v in vp.values())} where no reachable cell is within the STOP "
          f"distance of visible target surface\n")
    print(group_table(results, vp))
    for a, b in pairs:
        viewable = [r for r in results if vp[r["episode_id"]]["viewable"]]
        print(f"\n{b} against {a}, all episodes:\n" + paired_runs_table(paired_runs(results, results, [(a, b)])))
        print(f"\n{b} against {a}, episodes with a view point:\n"
              + paired_runs_table(paired_runs(viewable, viewable, [(a, b)])))
    return 0


if __name__ == "__main__":
    sys.exit(main())
