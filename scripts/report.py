#!/usr/bin/env python
"""Regenerate the benchmark report of an output folder from its results.jsonl alone.

    python scripts/report.py out/occlusion [--no-plots]

Writes DIR/summary.json, DIR/summary.md, DIR/report.md and DIR/plots/*.png (evaluation/report.py)
and prints report.md. Exit code 2 if DIR has no results.jsonl.
"""

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from evaluation.cli import ArgumentParser, fail  # noqa: E402
from evaluation.report import write_report  # noqa: E402


def main(argv=None) -> int:
    ap = ArgumentParser(prog="report.py", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dir", help="an output folder of scripts/evaluate.py (holds results.jsonl)")
    ap.add_argument("--no-plots", action="store_true")
    args = ap.parse_args(argv)
    out = Path(args.dir)
    try:
        paths = write_report(out, plots=not args.no_plots)
    except FileNotFoundError as e:
        return fail("report.py", e)
    print((out / "report.md").read_text())
    print("wrote " + ", ".join(str(p) for p in paths), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
