#!/usr/bin/env python
"""Paired comparison of two runs (or two groups of one run), episode by episode.

    python scripts/compare_runs.py A_DIR B_DIR                       # every group both runs have
    python scripts/compare_runs.py A_DIR B_DIR --groups no_imagination,full@layout
    python scripts/compare_runs.py DIR DIR --pair "no_imagination=no_imagination[segmenter=noisy]"

A and B are output folders of scripts/evaluate.py (or their results.jsonl). Without ``--pair``,
each group label present in both (``variant``, ``variant@world_model``, ``...[condition]``;
``--groups`` keeps some) is compared with itself across the runs (e.g. the collision monitor off in
A, on in B). ``--pair A_LABEL=B_LABEL`` (repeatable) compares group B_LABEL of B with A_LABEL of A.
Prints a Markdown table (evaluation/report.py ``paired_runs``): paired episodes, SR, wins / losses
of B, the exact McNemar p, bootstrap 95 % intervals of ΔSR and ΔSPL, collision episodes and
contacts. Exit code 2 for a missing folder / results file or a group neither run has.
"""

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from evaluation.cli import ArgumentParser, UsageError, fail  # noqa: E402
from evaluation.report import group_label, paired_runs, paired_runs_table  # noqa: E402
from evaluation.runner import read_results  # noqa: E402


def results_of(path: str) -> list[dict]:
    p = Path(path)
    f = p / "results.jsonl" if p.is_dir() else p
    if not f.is_file():
        raise UsageError(f"{path}: no such results folder or results.jsonl")
    return read_results(f)


def split_pair(text: str) -> tuple[str, str]:
    """"A_LABEL=B_LABEL" at the one "=" outside brackets (labels may hold "[segmenter=noisy]")."""
    depth, cuts = 0, []
    for i, ch in enumerate(text):
        depth += (ch == "[") - (ch == "]")
        if ch == "=" and depth == 0:
            cuts.append(i)
    if len(cuts) != 1 or cuts[0] in (0, len(text) - 1):
        raise UsageError(f"--pair {text!r}: expected A_LABEL=B_LABEL")
    return text[:cuts[0]], text[cuts[0] + 1:]


def main(argv=None) -> int:
    ap = ArgumentParser(prog="compare_runs.py", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("a", help="reference run: an evaluate.py output folder or its results.jsonl")
    ap.add_argument("b", help="compared run (may be the same folder with --pair)")
    ap.add_argument("--groups", default="", help="comma list of group labels to compare across the runs")
    ap.add_argument("--pair", action="append", default=[], metavar="A_LABEL=B_LABEL",
                    help="compare group B_LABEL of B with A_LABEL of A (repeatable)")
    args = ap.parse_args(argv)
    try:
        a, b = results_of(args.a), results_of(args.b)
        la = {group_label(r) for r in a if "episode_id" in r}
        lb = {group_label(r) for r in b if "episode_id" in r}
        if args.pair:
            pairs = []
            for text in args.pair:
                x, y = split_pair(text)
                pairs.append((x, y))
        else:
            wanted = [g for g in args.groups.split(",") if g] or sorted(la & lb)
            pairs = [(g, g) for g in wanted]
        for x, y in pairs:
            if x not in la:
                raise UsageError(f"group {x!r} is not in {args.a} (it has: {', '.join(sorted(la)) or 'none'})")
            if y not in lb:
                raise UsageError(f"group {y!r} is not in {args.b} (it has: {', '.join(sorted(lb)) or 'none'})")
    except UsageError as e:
        return fail("compare_runs.py", e)
    rows = paired_runs(a, b, pairs)
    print(paired_runs_table(rows) or "no paired episodes")
    return 0


if __name__ == "__main__":
    sys.exit(main())
