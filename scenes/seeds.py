"""Fixed generator seed ranges per purpose (BUILD_NOTES.md, "Footprint and generator versions").

A seed belongs to one purpose for good, so that nothing tuned or trained on a scene is ever
evaluated on it:

- ``evaluation``  0-999: the benchmark suites (the default lists are 0-49 per family);
- ``calibration`` 5000-5999: choosing thresholds and parameters (anything hand- or auto-tuned);
- ``training``    10000 and up: learned components.

The tools enforce them: ``evaluation.suites.build_manifest`` / ``scripts/evaluate.py`` reject a
procedural suite with seeds outside the range of its ``--purpose`` (default ``evaluation``).
Seeds between the ranges (1000-4999, 6000-9999) are reserved and belong to no purpose.
"""

from __future__ import annotations

EVALUATION = range(0, 1000)
CALIBRATION = range(5000, 6000)
TRAINING = range(10000, 2 ** 31)  # "10000 and up" (numpy seeds are non-negative 32/64-bit ints)
PURPOSES = {"evaluation": EVALUATION, "calibration": CALIBRATION, "training": TRAINING}


class SeedRangeError(ValueError):
    """Seeds outside the range of the purpose they are used for."""


def describe(purpose: str) -> str:
    r = PURPOSES[purpose]
    return f"{r.start} and up" if r.stop >= 2 ** 31 else f"{r.start}-{r.stop - 1}"


def purpose_of(seed: int) -> str | None:
    """The purpose whose range holds ``seed`` (None: a reserved seed)."""
    for name, r in PURPOSES.items():
        if int(seed) in r:
            return name
    return None


def check_seeds(seeds, purpose: str = "evaluation") -> None:
    """Raises SeedRangeError unless every seed lies in ``purpose``'s range; the message names the
    offending seeds, the range and the option that selects another purpose."""
    if purpose not in PURPOSES:
        raise SeedRangeError(f"unknown seed purpose {purpose!r}; known: {', '.join(PURPOSES)}")
    r = PURPOSES[purpose]
    bad = [int(s) for s in seeds if int(s) not in r]
    if bad:
        shown = ", ".join(str(s) for s in bad[:5]) + (f" (+{len(bad) - 5} more)" if len(bad) > 5 else "")
        others = "; ".join(f"{p} {describe(p)}" for p in PURPOSES if p != purpose)
        raise SeedRangeError(f"seeds {shown} lie outside the {purpose} range {describe(purpose)} "
                             f"(scenes/seeds.py; {others}: pass --purpose to use another range)")
