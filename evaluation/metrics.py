"""Ground-truth episode metrics (DESIGN.md section 6): outcome, SPL, DTG, path length.

The success region, geodesic fields and ``GroundTruth`` live in scenes.ground_truth (the
generator and the scripted demo use them too). Everything here reads the ground-truth scene;
only evaluation code may call it, never the navigator.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from scenes.ground_truth import GroundTruth, in_success_region


def path_length(xy_history: np.ndarray) -> float:
    xy = np.asarray(xy_history, float).reshape(-1, 2)
    if len(xy) < 2:
        return 0.0
    return float(np.sum(np.linalg.norm(np.diff(xy, axis=0), axis=1)))


def spl(success: bool, shortest: float, executed: float) -> float:
    """Success weighted by Path Length: S * l / max(p, l)."""
    if not success or not math.isfinite(shortest):
        return 0.0
    denom = max(executed, shortest)
    return 1.0 if denom <= 0 else float(shortest / denom)


OUTCOMES = ("success", "false_stop", "timeout", "hazard", "error")


@dataclasses.dataclass(kw_only=True)
class EpisodeMetrics:
    scenario: str
    outcome: str  # one of OUTCOMES
    success: bool
    spl: float
    dtg_m: float
    path_length_m: float
    shortest_path_m: float
    steps: int
    sim_time_s: float
    collisions: int
    hazard_entries: int


def episode_metrics(gt: GroundTruth, *, xy_history, stopped: bool, ended_in_hazard: bool,
                    error: bool, steps: int, sim_time_s: float, collisions: int,
                    hazard_entries: int) -> EpisodeMetrics:
    """Outcome and metrics exactly as DESIGN.md section 6 defines them."""
    xy_history = np.asarray(xy_history, float).reshape(-1, 2)
    final = xy_history[-1]
    inside = bool(in_success_region(gt.scenario, final))
    if error:
        outcome = "error"
    elif ended_in_hazard:
        outcome = "hazard"
    elif stopped:
        outcome = "success" if inside else "false_stop"
    else:
        outcome = "timeout"
    success = outcome == "success"
    shortest = gt.geodesic_to_success(xy_history[0])
    executed = path_length(xy_history)
    return EpisodeMetrics(scenario=gt.scenario.name, outcome=outcome, success=success,
                          spl=spl(success, shortest, executed), dtg_m=gt.geodesic_to_success(final),
                          path_length_m=executed, shortest_path_m=shortest, steps=steps,
                          sim_time_s=sim_time_s, collisions=collisions, hazard_entries=hazard_entries)
