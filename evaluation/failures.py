"""Failure taxonomy (issue 14): why an episode ended the way it did, from its result line and trace.

Every episode gets exactly one class. The definitions and thresholds were fixed before looking at
the results they classify (BUILD_NOTES "Failure taxonomy"); each threshold is a field of
:class:`FailureParams`. Outcomes other than a timeout classify directly:

* ``success``  -- STOP inside the success region;
* ``error``    -- the episode did not run to an end (an exception, a bad scenario);
* ``hazard``   -- the base centre entered a hazard;
* ``wrong_stop`` -- STOP outside the success region (outcome ``false_stop``).

A timeout is, in this order (the first that applies):

* ``never_moved`` -- the base never got farther than ``never_moved_m`` from its start;
* ``collision_stuck`` -- in contact with the scene in at least ``contact_fraction`` of the last
  ``end_window_steps`` steps;
* ``no_stop_near_target`` -- the target was seen, and after the first sighting the base came
  within ``near_target_m`` (geodesic) of the success region, without a STOP there;
* ``stuck`` -- a stretch of at least ``stuck_steps`` steps (holds for imagination excluded) in
  which the base stayed within ``stuck_radius_m`` of where the stretch began, or in which the goal
  stayed within ``same_goal_m`` of one point and the straight-line distance to it shrank by less
  than ``progress_m``;
* ``wander_never_seen`` -- the target was never seen;
* ``seen_not_reached`` -- the target was seen, the robot kept moving, and never got near it.

Without a trace (results from before issue 13) a timeout is ``wander_never_seen`` when the result
line says the target was never sighted and the path is long, ``never_moved`` when the path is
shorter than ``never_moved_m``, else ``no_trace``.
"""

import dataclasses

import numpy as np

from evaluation.trace import TraceError, load_trace, result_trace_path

FAILURE_CLASSES = ("success", "error", "hazard", "wrong_stop", "never_moved", "collision_stuck",
                   "no_stop_near_target", "stuck", "wander_never_seen", "seen_not_reached", "no_trace")


@dataclasses.dataclass(kw_only=True)
class FailureParams:
    never_moved_m: float = 0.5  # m: a timeout whose base never left this disc around the start
    end_window_steps: int = 40  # steps (20 s) at the end of the episode examined for contact
    contact_fraction: float = 0.5  # in contact this often in that window: collision_stuck
    near_target_m: float = 1.5  # m of geodesic distance to the success region that counts as "near"
    stuck_steps: int = 60  # steps (30 s of sim time) without progress that count as stuck
    stuck_radius_m: float = 0.5  # m: staying within this of the stretch's first position
    same_goal_m: float = 0.5  # m: goals this close are "the same held goal"
    progress_m: float = 0.3  # m of straight-line approach to the held goal that counts as progress


def classify(result: dict, trace=None, params: FailureParams | None = None) -> str:
    """The failure class (one of FAILURE_CLASSES) of one episode's result line and trace (an
    evaluation.trace.EpisodeTrace, or None)."""
    p = params or FailureParams()
    outcome = result.get("outcome", "error")
    direct = {"success": "success", "error": "error", "hazard": "hazard", "false_stop": "wrong_stop"}
    if outcome in direct:
        return direct[outcome]
    if trace is None or len(trace) == 0:
        path = float(result.get("path_length_m", 0.0) or 0.0)
        if path < p.never_moved_m:
            return "never_moved"
        if int(result.get("first_target_sighting_step", -1)) < 0:
            return "wander_never_seen"
        return "no_trace"
    xy = np.stack([np.asarray(trace.x, float), np.asarray(trace.y, float)], 1)
    start = np.asarray(trace.meta.get("start_xy", xy[0]), float)
    if np.max(np.linalg.norm(xy - start, axis=1)) < p.never_moved_m:
        return "never_moved"
    tail = np.asarray(trace.in_contact, bool)[-p.end_window_steps:]
    if len(tail) and np.mean(tail) >= p.contact_fraction:
        return "collision_stuck"
    seen = np.asarray(trace.target_seen, bool) | (np.asarray(trace.n_verified) > 0)
    if seen.any():
        first = int(np.argmax(seen))
        after = np.asarray(trace.dist_to_success, float)[first:]
        if np.any(after <= p.near_target_m):
            return "no_stop_near_target"
    if longest_stuck_stretch(trace, p) >= p.stuck_steps:
        return "stuck"
    return "seen_not_reached" if seen.any() else "wander_never_seen"


def longest_stuck_stretch(trace, params: FailureParams | None = None) -> int:
    """Steps of the longest stretch without progress (holds for imagination excluded): the base
    within ``stuck_radius_m`` of the stretch's first position, or the same held goal not approached
    by ``progress_m``."""
    p = params or FailureParams()
    keep = ~np.asarray(trace.hold, bool)
    xy = np.stack([np.asarray(trace.x, float), np.asarray(trace.y, float)], 1)[keep]
    goal = np.stack([np.asarray(trace.goal_x, float), np.asarray(trace.goal_y, float)], 1)[keep]
    n = len(xy)
    best = 0
    i = 0
    while i < n:  # stationary stretches: greedy from each stretch start
        j = i + 1
        while j < n and np.linalg.norm(xy[j] - xy[i]) <= p.stuck_radius_m:
            j += 1
        best = max(best, j - i)
        i = j
    i = 0
    while i < n:  # one held goal, not approached
        if not np.all(np.isfinite(goal[i])):
            i += 1
            continue
        j = i + 1
        while j < n and np.all(np.isfinite(goal[j])) and np.linalg.norm(goal[j] - goal[i]) <= p.same_goal_m:
            j += 1
        d = np.linalg.norm(xy[i:j] - goal[i], axis=1)
        if j - i >= p.stuck_steps and d[0] - np.min(d) < p.progress_m:
            best = max(best, j - i)
        i = j
    return best


def failure_table(classes_by_group: dict) -> dict:
    """{group: {class: count}} with every class present (0 where none)."""
    return {g: {c: int(sum(1 for k in ks if k == c)) for c in FAILURE_CLASSES} for g, ks in classes_by_group.items()}


def with_failure_classes(results: list[dict], results_dir=None, params: FailureParams | None = None) -> list[dict]:
    """The result lines with ``failure_class`` (lines that have one keep it); the trace of a line is
    read from ``results_dir`` when the line points to one (an unreadable trace classifies as no trace)."""
    out = []
    for r in results:
        if not isinstance(r, dict) or r.get("failure_class") in FAILURE_CLASSES:
            out.append(r)
            continue
        trace = None
        path = result_trace_path(r, results_dir) if results_dir is not None else None
        if path is not None:
            try:
                trace = load_trace(path)
            except TraceError:
                trace = None
        out.append(dict(r, failure_class=classify(r, trace, params)))
    return out
