"""Benchmarks of the procedural generator (run by scripts/bench.py)."""

from __future__ import annotations

import time

import numpy as np

from scenes.generator import FAMILIES, generate


def bench_generator(seeds=range(10)) -> list[dict]:
    """Generation time per family (seconds): rows {name, median_s, p90_s} for scripts/bench.py."""
    rows = []
    for fam in FAMILIES:
        ts = []
        for s in seeds:
            t0 = time.perf_counter()
            generate(fam, s)
            ts.append(time.perf_counter() - t0)
        rows.append({"name": f"generator/{fam}", "median_s": float(np.median(ts)),
                     "p90_s": float(np.percentile(ts, 90)), "target_s": 1.0,
                     "notes": f"{len(ts)} seeds, one scene incl. its rejection sampling and checks"})
    return rows
