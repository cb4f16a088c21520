"""Fallback maneuvers of the local planner (issue 14, the ``stuck`` class): what the oriented box does
when its tracking command is refused, or creeps without getting anywhere.

Calibration occlusion:5000 / 5012 (no_imagination, 300 steps): the robot stood for 150-200 steps
beside furniture, its clearance 0.42-0.44 m, just under the 0.44 m that turning in place needs.
Each tick the tracker asked for the turn towards the look-ahead (refused: a corner sweeps into the
wall), then a slide or a step away (accepted, but restarted from rest by the jerk-limited tracker
every tick, so it never passed 5 mm/s), then the tracker again, which crept by a few mm at the edge
of the safe set. A fallback chosen per tick never builds up speed.

So a fallback is a *maneuver*, chosen once and held for ``LocalPlannerConfig.maneuver_hold`` s
(while its own command stays safe and the goal is unchanged), in this order:

* ``slide`` -- walk to the look-ahead point without turning, where at least
  ``maneuver_min_length`` of that line is clear for the box;
* ``reverse_turn`` -- the turn towards the look-ahead refused, turn the other way to face *away*
  from it (its bearing + 180 deg), where that whole, shorter sweep is clear, so that the next
  slide reaches it walking backwards (calibration occlusion 5080: nose-first between a bed and a
  wall, the look-ahead 130 deg behind, the turn towards it refused, the turn of 50 deg the other
  way to line up with the way out clear; ``reverse_turn_enabled``); held through the turn and then
  as a slide, so that the walk backwards follows the turn at once;
* ``escape`` -- walk ``escape_distance`` along the body direction (of 16) that gains the most
  clearance from hazards, preferring directions that end over cells the robot has seen (the camera
  looks forwards: sideways and backwards steps into unseen space hit low objects), so that the
  box can turn at the next tick;
* ``retreat`` -- where no direction gains clearance (the box nose-first in a pocket as wide as
  itself everywhere: calibration occlusion 5080, 200 steps of safety stops between a bed and a
  wall), walk the full ``escape_distance`` along the direction that keeps the clearance and ends
  over the most seen floor, i.e. back out the way the robot came, one step per maneuver, until the
  box can turn (``retreat_enabled``).

A command that creeps -- below ``stall_speed`` and ``stall_yaw_rate`` for ``stall_time`` s while
the look-ahead point is farther than the goal tolerance -- counts as refused. Pure functions on the
planner's MapView; ``systems.control.local_planner`` calls them.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from models.go2.params import Go2Params
from systems.control.grid_search import MapView, box_footprint_ok, hazard_distance
from systems.control.planner_config import LocalPlannerConfig
from systems.control.tracking import free_arc_length, motion_is_safe, track_command, wrap_angle

MANEUVERS = ("slide", "reverse_turn", "escape", "retreat")
# (No "turn the long way round": the box is symmetric under a half turn, so a turn of 180 deg or more
# sweeps the whole circumscribed disc, a superset of what the short turn sweeps.)
ESCAPE_DIRECTIONS = 16  # body directions tried by the escape (every 22.5 deg)


@dataclasses.dataclass(kw_only=True, frozen=True)
class Maneuver:
    """A fallback held over several ticks (immutable; part of PlannerMemory)."""

    kind: str  # one of MANEUVERS
    until: float  # s, held until this time at most
    goal_key: tuple | None  # (timestamp, x, y) of the goal it was chosen for (see same_goal)
    point: tuple = (0.0, 0.0)  # world xy to walk to without turning
    yaw: float = 0.0  # rad, the heading a reverse_turn turns to


def same_goal(a: tuple | None, b: tuple | None) -> bool:
    """Whether two planner goal keys (timestamp, x, y) name the same goal point. A held maneuver
    ends when the goal moves, not when the navigator re-issues the same point with a new
    timestamp at its next decision: that re-issue used to end every reverse turn half-way, and the
    plain tracker then turned the box back (calibration seed 5108: 180 steps frozen in place)."""
    return a is not None and b is not None and tuple(a[1:]) == tuple(b[1:])


def _body(p: np.ndarray, yaw: float, q) -> np.ndarray:
    d = np.asarray(q, float) - p
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])


def _unknown_fraction(view: MapView, xy: np.ndarray, radius: float) -> float:
    """Fraction of the cells within ``radius`` of ``xy`` that are UNKNOWN (outside the map counts)."""
    res = view.resolution
    k = int(math.ceil(radius / res))
    r, c = view.cell_of(xy)
    rr, cc = np.mgrid[r - k:r + k + 1, c - k:c + k + 1]
    keep = (rr - r) ** 2 + (cc - c) ** 2 <= k * k
    rr, cc = rr[keep], cc[keep]
    inside = view.in_bounds(rr, cc)
    unknown = np.ones(len(rr), bool)
    unknown[inside] = view.unknown[rr[inside], cc[inside]]
    return float(unknown.mean())


def choose_maneuver(view: MapView, pose: np.ndarray, lookahead, time: float, goal_key,
                    config: LocalPlannerConfig, params: Go2Params,
                    box: tuple[float, float, float]) -> Maneuver | None:
    """The first maneuver (slide, escape) that is possible here, or None (stop)."""
    p, yaw = np.asarray(pose[:2], float), float(pose[2])
    until = float(time) + config.maneuver_hold
    r = params.planning_radius
    if lookahead is not None:
        tb = _body(p, yaw, lookahead)
        if np.hypot(*tb) > config.goal_tolerance:
            free = free_arc_length(view, pose, np.array([tb[0], tb[1], 0.0]), config.maneuver_min_length + 0.01, r, box)
            if free >= config.maneuver_min_length:
                return Maneuver(kind="slide", until=until, goal_key=goal_key, point=(float(lookahead[0]),
                                                                                     float(lookahead[1])))
    if lookahead is not None and config.reverse_turn_enabled:
        turn = _reverse_turn(view, pose, lookahead, config, params, box)
        if turn is not None:
            # Held for the turn (at the jerk-limited yaw rate) and then a slide's hold: lined up, it
            # walks to the look-ahead backwards at once (a tracker given the tick back would turn
            # towards the look-ahead again: calibration 5024 / 5039 / 5057 turned back and forth).
            t_turn = abs(wrap_angle(turn - yaw)) / max(params.limits.wz_max, 1e-3) + 1.0
            return Maneuver(kind="reverse_turn", until=until + t_turn, goal_key=goal_key, yaw=turn,
                            point=(float(lookahead[0]), float(lookahead[1])))
    reach = r + config.box_safety_margin + config.escape_distance
    c0 = float(hazard_distance(view, p[None], reach)[0])
    # The retreat is for a box that cannot turn (inside the turning disc's clearance), not for open
    # space, where no direction gains clearance either.
    hemmed = config.retreat_enabled and c0 < r + config.box_safety_margin
    best, best_score = None, -math.inf
    level = []  # the retreat's candidates: full length, clearance kept
    for ang in np.arange(ESCAPE_DIRECTIONS) * (2.0 * math.pi / ESCAPE_DIRECTIONS):
        u_b = np.array([math.cos(ang), math.sin(ang)])
        free = free_arc_length(view, pose, np.array([u_b[0], u_b[1], 0.0]), config.escape_distance, r, box)
        if free < config.maneuver_min_length:
            continue
        u_w = np.array([math.cos(yaw + ang), math.sin(yaw + ang)])
        end = p + free * u_w
        gain = float(hazard_distance(view, end[None], reach)[0]) - c0
        if gain <= 0.01:
            if hemmed and gain >= -0.005 and free >= config.escape_distance - 1e-6:
                level.append(end)
            continue
        score = gain - config.escape_unknown_penalty * _unknown_fraction(view, end, 0.5 * params.footprint.width)
        if score > best_score:
            best, best_score = end, score
    if best is not None:
        return Maneuver(kind="escape", until=until, goal_key=goal_key, point=(float(best[0]), float(best[1])))
    if level:  # the end over the most seen floor (first of equals, in direction order)
        end = min(level, key=lambda e: _unknown_fraction(view, e, 0.5 * params.footprint.width))
        return Maneuver(kind="retreat", until=until, goal_key=goal_key, point=(float(end[0]), float(end[1])))
    return None


def _reverse_turn(view: MapView, pose: np.ndarray, lookahead, config: LocalPlannerConfig, params: Go2Params,
                  box: tuple[float, float, float]) -> float | None:
    """The heading (bearing of the look-ahead + pi) a reverse_turn turns to, or None: only when the
    turn towards the look-ahead is refused and the whole sweep to the reverse heading is clear."""
    p, yaw = np.asarray(pose[:2], float), float(pose[2])
    d = np.asarray(lookahead, float) - p
    if np.hypot(*d) <= config.goal_tolerance:
        return None
    bearing = math.atan2(d[1], d[0])
    direct = wrap_angle(bearing - yaw)
    target = wrap_angle(bearing + math.pi)
    err = wrap_angle(target - yaw)
    if abs(err) < config.reverse_turn_tolerance or abs(err) >= abs(direct):
        return None  # already lined up, or no shorter than the turn the tracker asked for
    w = params.limits.wz_max
    if motion_is_safe(view, pose, np.array([0.0, 0.0, math.copysign(w, direct)]), config.safety_horizon,
                      params.planning_radius, box):
        return None  # the direct turn is not refused
    # Sampled so that a corner moves at most a quarter cell between samples.
    step = 0.25 * view.resolution / max(math.hypot(box[0], box[1]), 1e-9)
    sweep = yaw + np.linspace(0.0, err, max(2, int(math.ceil(abs(err) / step)) + 1))
    poses = np.column_stack([np.broadcast_to(p, (len(sweep), 2)), sweep])
    if not box_footprint_ok(view, poses, box[0], box[1], box[2]).all():
        return None
    return float(target)


def maneuver_command(m: Maneuver, view: MapView, pose: np.ndarray, ref_v: np.ndarray, ref_a: np.ndarray,
                     config: LocalPlannerConfig, params: Go2Params,
                     box: tuple[float, float, float]) -> tuple[np.ndarray, np.ndarray] | None:
    """(velocity, acceleration) of the maneuver's next tick before the safety filter, or None when it
    is over (arrived, or too little room left to move)."""
    p, yaw = np.asarray(pose[:2], float), float(pose[2])
    if m.kind == "reverse_turn":
        err = wrap_angle(m.yaw - yaw)
        if abs(err) >= config.reverse_turn_tolerance:
            ref_v, ref_a = np.array(ref_v, float), np.array(ref_a, float)
            if ref_v[2] * err < 0.0:
                # The tracker was creeping the other way (a maneuver starts from a refused or stalled
                # command, below stall_yaw_rate): turn from rest, not after braking that creep
                # (which the safety filter refuses, ending the maneuver: calibration 5024).
                ref_v[2] = ref_a[2] = 0.0
            return track_command(np.zeros(2), err, 0.0, ref_v, ref_a, config, params)
        # Lined up: walk to the look-ahead (behind) without turning, as a slide does.
    tb = _body(p, yaw, m.point)
    dist = float(np.hypot(*tb))
    if dist < 0.03:
        return None
    free = free_arc_length(view, pose, np.array([tb[0], tb[1], 0.0]), dist, params.planning_radius, box)
    cap = max(config.speed_governor_gain, 1e-3) * free / config.safety_horizon
    if m.kind in ("escape", "retreat"):
        cap = min(cap, config.escape_speed)
    if cap < 0.02:
        return None
    return track_command(tb, 0.0, cap, ref_v, ref_a, config, params)
