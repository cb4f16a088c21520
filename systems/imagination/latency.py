"""Imagination latency in simulated time: per-backend figures, so no simulated result reads a clock.

In simulation (AsyncImagination ``mode = "sim_time"``) a job is computed at its trigger and its
result is published after a latency in simulated time. The models:

* ``modelled`` (the default): the backend's own figure below, per imagined trajectory. For this
  project's CPU backends it is their measured cost (backend + alignment, transfer and fusion),
  taken once from scripts/bench.py and written here with its provenance; for ``remote`` (a
  FlashWorld server) it is the paper's figure. Deterministic: an episode is a function of its
  inputs, whatever the machine's load.
* ``flashworld``: the paper's FlashWorld figure for every backend, 3 s per trajectory (Table 2:
  3 / 9 / 15 s per trigger for N = 1 / 3 / 5), to emulate the paper's runtime protocol.
* ``fixed``: a given number of seconds per trajectory.
* ``measured``: this host's wall time of the job. For latency studies only: the result then
  depends on the machine (the result line says ``latency_model = measured``).
"""

import dataclasses

LATENCY_MODELS = ("modelled", "flashworld", "fixed", "measured")


@dataclasses.dataclass(kw_only=True, frozen=True)
class BackendLatency:
    per_trajectory_s: float  # s of simulated time per imagined trajectory, pipeline included
    source: str  # where the figure comes from (command, machine, commit)


# The paper's FlashWorld runtime (Table 2: 3.0 / 9.0 / 15.0 s per trigger for N = 1 / 3 / 5).
FLASHWORLD = BackendLatency(per_trajectory_s=3.0, source="paper Table 2: 3 / 9 / 15 s per trigger for N = 1 / 3 / 5")

# Per-backend figures for ``modelled``: medians of
#   OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 taskset -c 1 scripts/bench.py --only bench_layout,bench_imagination
# on this project's 2-core build machine (2026-12-17, commit after the stage folders), per
# trajectory of an N = 3 trigger at 640x480: the backend's row (layout default: 57.3 ms thread
# CPU, 62.7 ms wall; oracle: 87.1 ms) plus the pipeline's alignment + transfer + fusion row
# (35.1 ms per 3 futures = 11.7 ms) — rounded up. BUILD_NOTES "Imagination latency" has the
# recipe; rerun it and update these when a backend changes.
MODELLED_LATENCY = {
    "layout": BackendLatency(per_trajectory_s=0.075, source="bench_layout (default, 62.7 ms) + bench_imagination "
                                                            "(11.7 ms) per trajectory, one core, 2026-12-17"),
    "oracle": BackendLatency(per_trajectory_s=0.100, source="bench_imagination oracle backend (87.1 ms) + pipeline "
                                                            "(11.7 ms) per trajectory, one core, 2026-12-17"),
    "noisy_oracle": BackendLatency(per_trajectory_s=0.100, source="as oracle (its noise is a cheap post-process)"),
    "learned": BackendLatency(per_trajectory_s=0.025, source="bench_learned (25.0 ms per N = 3 trigger = 8.3 ms) + "
                                                              "bench_imagination (11.7 ms) per trajectory, one core, "
                                                              "2026-12-18 (issue 16)"),
    "remote": FLASHWORLD,  # a FlashWorld server: the paper's figure
    "none": BackendLatency(per_trajectory_s=0.0, source="no imagination"),
}


def latency_per_trajectory(model: str, backend: str, fixed_s: float = 0.0) -> float | None:
    """Seconds of simulated time per trajectory under ``model`` for a backend named ``backend``;
    None for ``measured`` (the caller times the job). Raises ValueError for an unknown model, or a
    backend without a modelled figure (name it in MODELLED_LATENCY or use fixed / flashworld)."""
    if model not in LATENCY_MODELS:
        raise ValueError(f"unknown latency model {model!r}; known: {', '.join(LATENCY_MODELS)}")
    if model == "measured":
        return None
    if model == "fixed":
        if not fixed_s >= 0.0:
            raise ValueError(f"fixed latency must be a number >= 0 s per trajectory, got {fixed_s!r}")
        return float(fixed_s)
    if model == "flashworld":
        return FLASHWORLD.per_trajectory_s
    if backend not in MODELLED_LATENCY:
        raise ValueError(f"no modelled latency for world model {backend!r} (known: {', '.join(MODELLED_LATENCY)}); "
                         f"use latency fixed:SECONDS or flashworld")
    return MODELLED_LATENCY[backend].per_trajectory_s
