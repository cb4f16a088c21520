"""The failure taxonomy (evaluation/failures.py) on synthetic traces whose class is known by construction."""

import numpy as np
import pytest

from evaluation.failures import FAILURE_CLASSES, FailureParams, classify, failure_table, longest_stuck_stretch
from evaluation.trace import COLUMNS, EpisodeTrace

N = 300  # steps of a synthetic timeout


def make_trace(xy, *, goal=None, seen_at=None, dist=None, contact=None, hold=None, start=None) -> EpisodeTrace:
    xy = np.asarray(xy, float)
    n = len(xy)
    cols = {name: np.zeros(n, dtype) for name, (dtype, _) in COLUMNS.items()}
    cols["t"] = 0.5 * (np.arange(n) + 1)
    cols["x"], cols["y"] = xy[:, 0], xy[:, 1]
    g = np.full((n, 2), np.nan) if goal is None else np.asarray(goal, float)
    cols["goal_x"], cols["goal_y"] = g[:, 0], g[:, 1]
    cols["target_x"] = cols["target_y"] = np.full(n, np.nan)
    if seen_at is not None:
        cols["target_seen"][seen_at] = True
        cols["n_verified"][seen_at:] = 1
    cols["dist_to_success"] = np.full(n, 5.0) if dist is None else np.asarray(dist, float)
    if contact is not None:
        cols["in_contact"] = np.asarray(contact, bool)
    if hold is not None:
        cols["hold"] = np.asarray(hold, bool)
    meta = {"start_xy": list(xy[0] if start is None else start)}
    return EpisodeTrace(**cols, meta=meta).validate()


def walk(n=N, speed=0.1):
    """A robot that keeps walking a big loop (never stationary, goal changes every 10 steps)."""
    a = np.arange(n) * speed / 3.0
    xy = np.stack([3 * np.cos(a), 3 * np.sin(a)], 1)
    goal = np.repeat(xy[::10] + 0.5, 10, axis=0)[:n]
    return xy, goal


TIMEOUT = {"outcome": "timeout", "path_length_m": 30.0, "first_target_sighting_step": -1}


@pytest.mark.parametrize("outcome, expected", [("success", "success"), ("error", "error"), ("hazard", "hazard"),
                                               ("false_stop", "wrong_stop")])
def test_outcomes_other_than_timeout_classify_directly(outcome, expected):
    xy, goal = walk(20)
    assert classify({"outcome": outcome}, make_trace(xy, goal=goal)) == expected
    assert classify({"outcome": outcome}) == expected


def test_never_moved():
    xy = np.zeros((N, 2)) + np.random.default_rng(0).normal(0, 0.05, (N, 2))
    assert classify(TIMEOUT, make_trace(xy, start=[0.0, 0.0])) == "never_moved"
    assert classify({"outcome": "timeout", "path_length_m": 0.28}) == "never_moved"  # no trace: path length


def test_collision_stuck_beats_stuck():
    xy, goal = walk()
    xy[-80:] = xy[-80]  # pressed against something for the last 40 s
    contact = np.zeros(N, bool)
    contact[-30:] = True
    assert classify(TIMEOUT, make_trace(xy, goal=goal, contact=contact)) == "collision_stuck"
    contact[-30:] = False
    contact[-15:] = True  # 15 of the last 40 steps: below the fraction
    assert classify(TIMEOUT, make_trace(xy, goal=goal, contact=contact)) == "stuck"


def test_no_stop_near_target():
    xy, goal = walk()
    dist = np.linspace(4.0, 2.0, N)
    dist[200:] = 0.1  # 0.1 m from the success region after the sighting at 150
    assert classify(TIMEOUT, make_trace(xy, goal=goal, seen_at=150, dist=dist)) == "no_stop_near_target"
    # near the region only before the sighting: not this class
    dist2 = np.full(N, 3.0)
    dist2[:50] = 0.5
    assert classify(TIMEOUT, make_trace(xy, goal=goal, seen_at=150, dist=dist2)) == "seen_not_reached"


def test_stuck_standing_at_a_reached_goal_or_pushing_at_a_blocked_one():
    xy, goal = walk()
    xy[100:200] = xy[100]  # 100 steps on the spot
    assert classify(TIMEOUT, make_trace(xy, goal=goal)) == "stuck"
    # the same goal held for 120 steps while the robot shuffles 1 m sideways without approaching it
    xy2, goal2 = walk()
    goal2[100:220] = [10.0, 0.0]
    side = np.linspace(0, 1.0, 120)
    xy2[100:220] = np.stack([np.full(120, 0.0), side], 1)
    assert longest_stuck_stretch(make_trace(xy2, goal=goal2)) >= 120
    assert classify(TIMEOUT, make_trace(xy2, goal=goal2)) == "stuck"


def test_holding_for_imagination_is_not_stuck():
    xy, goal = walk()
    xy[100:180] = xy[100]
    hold = np.zeros(N, bool)
    hold[100:180] = True  # 80 steps held for imagination (e.g. a slow FlashWorld)
    assert classify(TIMEOUT, make_trace(xy, goal=goal, hold=hold)) == "wander_never_seen"


def test_wander_and_seen_not_reached():
    xy, goal = walk()
    assert classify(TIMEOUT, make_trace(xy, goal=goal)) == "wander_never_seen"
    assert classify(TIMEOUT, make_trace(xy, goal=goal, seen_at=40)) == "seen_not_reached"
    assert classify({"outcome": "timeout", "path_length_m": 20.0, "first_target_sighting_step": 12}) == "no_trace"


def test_thresholds_are_parameters():
    xy, goal = walk()
    xy[100:150] = xy[100]  # 50 steps on the spot: below the default 60
    assert classify(TIMEOUT, make_trace(xy, goal=goal)) == "wander_never_seen"
    assert classify(TIMEOUT, make_trace(xy, goal=goal), FailureParams(stuck_steps=40)) == "stuck"


def test_failure_table_lists_every_class():
    t = failure_table({"a": ["success", "stuck", "stuck"], "b": []})
    assert t["a"]["stuck"] == 2 and t["a"]["success"] == 1 and set(t["b"]) == set(FAILURE_CLASSES)
    assert sum(t["b"].values()) == 0
