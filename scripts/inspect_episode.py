#!/usr/bin/env python
"""Draw the episode inspector figure (evaluation/inspect.py) of one result of a results folder.

    python scripts/inspect_episode.py docs/results/v2/occlusion50 occlusion_0007/full/layout --out fig.png
    python scripts/inspect_episode.py docs/results/v2/occlusion50 --all-failures out/failures/ [KEY]

KEY is a result key (``suite/episode_id/variant/world_model[condition]``) or a unique substring of
one; an ambiguous substring lists the matching keys (stdout) and exits 2. ``--all-failures OUTDIR``
writes one figure per non-success episode (named after its key; KEY, if given, filters them as a
substring) and ``OUTDIR/index.md`` (key, failure class, outcome, file). The scenario comes from
the folder's manifest.json (its scene hash is checked), the trace from ``traces/``.

Exit codes: 0 written; 1 some figures of --all-failures could not be drawn (each named on
stderr); 2 bad input (missing folder, results, manifest, key or trace), one line on stderr.
"""

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from evaluation.cli import ArgumentParser, fail as _cli_fail  # noqa: E402
from evaluation.inspect import (InspectError, failure_class_of, figure_file_name, find_results,  # noqa: E402
                                inspect_figure, load_result_trace, load_results, scenario_of_result)

PROG = "inspect_episode.py"


def _fail(message: str) -> int:
    return _cli_fail(PROG, message)


def _one(results_dir: Path, results: list[dict], key: str, out: Path) -> int:
    found = find_results(results, key)
    if not found:
        return _fail(f"no result key in {results_dir / 'results.jsonl'} is or contains {key!r}")
    if len(found) > 1:
        for r in found:
            print(r["key"])
        return _fail(f"{key!r} matches {len(found)} result keys (listed on stdout): give more of the key")
    r = found[0]
    trace = load_result_trace(results_dir, r)
    inspect_figure(scenario_of_result(results_dir, r), trace, r, out, key=r["key"])
    print(f"wrote {out} ({r['key']}: {r.get('outcome')}, {failure_class_of(r, trace)})")
    return 0


def _all_failures(results_dir: Path, results: list[dict], key: str | None, outdir: Path) -> int:
    from evaluation.failures import with_failure_classes
    from evaluation.suites import SuiteError, load_manifest

    try:
        manifest = load_manifest(results_dir / "manifest.json")
    except SuiteError as e:
        return _fail(str(e))
    classified = with_failure_classes(results, results_dir)
    todo = [r for r in classified if r.get("failure_class") != "success" and (not key or key in r["key"])]
    outdir.mkdir(parents=True, exist_ok=True)
    rows, failed, scenarios = [], 0, {}
    for r in sorted(todo, key=lambda r: (str(r.get("failure_class")), r["key"])):
        name = figure_file_name(r["key"])
        try:
            trace = load_result_trace(results_dir, r)
            if r.get("episode_id") not in scenarios:  # the variants of an episode share its scenario
                scenarios[r.get("episode_id")] = scenario_of_result(results_dir, r, manifest)
            inspect_figure(scenarios[r.get("episode_id")], trace, r, outdir / name, key=r["key"])
        except InspectError as e:
            print(f"{PROG}: skipped {r['key']}: {e}", file=sys.stderr)
            failed += 1
            continue
        rows.append(f"| {r['key']} | {r.get('failure_class')} | {r.get('outcome')} | [{name}]({name}) |")
    index = outdir / "index.md"
    header = f"# Failed episodes of {results_dir}\n\n| key | failure class | outcome | figure |\n|---|---|---|---|\n"
    index.write_text(header + "\n".join(rows) + "\n")
    print(f"wrote {len(rows)} figures of {len(todo)} non-success episodes to {outdir} (index: {index})")
    return 1 if failed else 0


def main(argv=None) -> int:
    ap = ArgumentParser(prog=PROG, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("results_dir", help="an output folder of scripts/evaluate.py (results.jsonl, manifest.json, "
                    "traces/)")
    ap.add_argument("key", nargs="?", help="result key or a unique substring of it (with --all-failures: a filter)")
    ap.add_argument("--out", metavar="FIG.png", help="the figure (1600 x 1200 px)")
    ap.add_argument("--all-failures", metavar="OUTDIR", help="one figure per non-success episode, into OUTDIR")
    args = ap.parse_args(argv)
    if not args.all_failures and not (args.key is not None and args.out):
        return _fail("give KEY and --out FIG.png, or --all-failures OUTDIR")
    results_dir = Path(args.results_dir)
    try:
        results = load_results(results_dir)
        if args.all_failures:
            return _all_failures(results_dir, results, args.key, Path(args.all_failures))
        return _one(results_dir, results, args.key, Path(args.out))
    except InspectError as e:
        return _fail(str(e))
    except OSError as e:
        return _fail(f"{e.filename or ''}: {e.strerror or e}")


if __name__ == "__main__":
    sys.exit(main())
