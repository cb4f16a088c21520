"""Local planner goal and parameters: the ``goal`` port's ``NavigationGoal``, the ``LocalPlannerConfig``
and the planner's status names (``STATUSES``). The lowest module of the local planner (see
``systems.control.local_planner``); the others import it.
"""


import dataclasses
import math

import numpy as np

STATUSES = ("tracking", "reached", "unreachable", "blocked", "fault", "idle")


@dataclasses.dataclass(kw_only=True)
class NavigationGoal:
    """The waypoint selector's decision, carried on the planner's ``goal`` port."""

    # World xy (m) of the goal waypoint p*; None means "no goal" (decelerate to zero, idle).
    xy: np.ndarray | None = None
    # True when the navigator issued STOP: decelerate to zero and hold (xy is ignored).
    stop: bool = False
    # Time (s) the goal was issued; a new timestamp or xy triggers an immediate re-plan.
    timestamp: float = -1.0
    # A final-approach goal (the selector's target / closest-point goal, issue 14): a blocked goal
    # snaps to the nearest reachable cell whether or not the box can turn there, and it counts as
    # reached within ``LocalPlannerConfig.final_goal_tolerance`` instead of ``goal_tolerance``.
    tight: bool = False


@dataclasses.dataclass(kw_only=True)
class LocalPlannerConfig:
    """Local planner parameters (Go2 kinematic limits come from go2.yaml, not from here)."""

    # s, period of the command update (20 Hz) and of the planner's tick.
    control_period: float = 0.05
    # s, periodic re-plan of the path with an unchanged goal and map.
    replan_period: float = 0.5
    # s, minimum time between re-plans triggered by a map change or an invalidated path
    # (a goal change re-plans at once).
    min_replan_interval: float = 0.2
    # s, while the goal is unreachable, re-plans (periodic or on a map change) wait this long:
    # a failed search explores the whole map.
    unreachable_replan_period: float = 2.0
    # m, resolution of the search grid (fine cells are grouped; <= map resolution means no
    # downsampling). A coarse cell is blocked if any of its fine cells is, so passages narrower
    # than about 2 * (radius + margin) + 1.5 fine cells can be missed at 0.1 m.
    planning_resolution: float = 0.1
    # If the downsampled search finds no path, search again at the map resolution (inside the
    # first, smallest ellipse, then those of fine_fallback_detour_factors).
    fine_fallback: bool = True
    # Further detour factors (x the straight distance, + the same slack as search_detour_factors)
    # of the fine fallback's ellipses, tried in turn when the fine search inside the first one
    # fails too. A pocket of passage cells that the coarse grid closes is left through passage
    # cells at passage_cost per metre, so its way out may cost several times the straight
    # distance (issue 14: a robot that started in such a pocket, beside a cabinet and a turned
    # chair, found no path for 300 steps and never moved). Only failed searches pay for them.
    fine_fallback_detour_factors: list[float] = dataclasses.field(default_factory=lambda: [2.0, 5.0])
    # m, added to Go2Params.planning_radius (the footprint's circumscribed radius, 0.383 m: the
    # box may turn in place wherever that disc fits) for the planner's inflation; it covers the
    # grid discretisation so that the look-ahead test and the hard safety filter (exact disc of
    # planning_radius) accept every planned path (raised to 0.83 * resolution + 5 mm if smaller;
    # see clearance_margins).
    inflation_margin: float = 0.05
    # deg, narrow passages (issue 14: the leading failure class was doorways and gaps that the
    # 0.383 m turning disc plus margins cannot pass, though the 0.70 x 0.31 m box fits them
    # lengthwise). Cells where the turning disc does not fit but the strip the box sweeps moving
    # at most this far off its own heading does (Footprint.half_extent_across: 0.265 m at 20 deg)
    # are passable, at passage_cost extra per metre; the oriented-box safety filter holds the
    # robot to it (a turn that would hit is refused, the tracker aligns first). None: the
    # turning disc everywhere (the behaviour before this option).
    passage_heading_tolerance_deg: float | None = 20.0
    # Extra cost per metre through passage cells (a FREE metre costs 1): passages only where they are
    # needed (a doorway's ~0.5 m of passage cells adds ~5 m; a detour through open space up to 11x
    # as long is preferred). Calibration occlusion 5000-5059: 43/60 at 10 vs 41/59 at 1.0 (the robot
    # squeezed past furniture it then could not turn beside).
    passage_cost: float = 10.0
    # m, the oriented-box safety filter's clearance beyond the 0.70 x 0.31 m box (hazard cells are
    # taken as their circumscribed discs, up to res (1/sqrt(2) - 1/2) = 1 cm more conservative).
    # It covers the base's response lag: a zeroed command still coasts v * tau = 0.5 m/s * 0.1 s
    # = 5 cm (at 0.02 m the calibration runs counted twice the contacts of the disc filter).
    box_safety_margin: float = 0.06
    # With the box: when a command, its turn alone and its translation alone are all refused (or the
    # command stalls, stall_time), a held maneuver (systems.control.maneuvers): slide to the
    # look-ahead point without turning, else step to more clearance.
    # Slides and escapes move the robot where its camera does not look (sideways, backwards).
    slide_fallback: bool = True
    # m/s, speed of the last-resort step straight away from the nearest hazard when the box can
    # neither follow its command, nor turn, nor slide to the look-ahead (hemmed in).
    escape_speed: float = 0.15
    # s, a fallback maneuver (systems.control.maneuvers: slide, escape) is held this long
    # at most once chosen, so that the jerk-limited command builds up (a fallback chosen afresh each
    # tick restarted from rest and never passed 5 mm/s: calibration occlusion:5000, 5012).
    maneuver_hold: float = 1.5
    # m, a slide or escape needs at least this much clear travel for the box.
    maneuver_min_length: float = 0.1
    # m, length of an escape step (away from the hazards, so that the box can turn afterwards).
    escape_distance: float = 0.3
    # m of clearance gain an escape gives up per unit fraction of UNKNOWN cells around its end point
    # (0.5 > escape_distance: a step into space the camera has not seen only when no other helps).
    escape_unknown_penalty: float = 0.5
    # Where no direction gains clearance, a `retreat` walks escape_distance along the direction
    # that keeps it (within 5 mm) and ends over the most seen floor (systems.control.maneuvers).
    retreat_enabled: bool = True
    # The turn towards the look-ahead refused, a `reverse_turn` to face away from it (then slide
    # there backwards) where that sweep is clear and shorter; done within reverse_turn_tolerance.
    reverse_turn_enabled: bool = True
    # Report where the box could turn (PlannerStatus.room_xy: the escape maneuver's end) whenever a
    # turn in place is not clear here; costs one escape search per tick while it is not. Off by
    # default (runs as before); on with the collision monitor's obstacle layer (diagrams.navigator).
    room_search: bool = False
    reverse_turn_tolerance: float = 0.1  # rad
    # s, m/s, rad/s: a tracking command below both speeds for this long, with the look-ahead point
    # farther than goal_tolerance, counts as refused (the robot creeps at the edge of the safe set).
    stall_time: float = 1.0
    stall_speed: float = 0.02
    stall_yaw_rate: float = 0.05
    # m, clearance beyond planning_radius that the path's corners and the look-ahead chord keep
    # where space allows (room for tracking errors before the safety filter would fire).
    path_clearance_margin: float = 0.15
    # Extra cost per metre through UNKNOWN cells (a FREE metre costs 1).
    unknown_cost: float = 2.0
    # Cost bounds L = factor * straight distance + slack of the successive ellipse-bounded
    # searches before the whole map is searched (a path found within its bound is optimal).
    search_detour_factors: list[float] = dataclasses.field(default_factory=lambda: [1.25, 2.0])
    # m, a blocked or unreachable goal is moved to the nearest reachable cell within this radius.
    goal_snap_radius: float = 1.0
    # m, a start inside the inflation is connected to the nearest clear cell within this radius.
    start_snap_radius: float = 0.6
    # m, when no clear cell lies within start_snap_radius (the map grew around a robot standing
    # close to an obstacle), the start connects to the nearest clear cell within this radius
    # instead of reporting start_blocked forever (issue 14: never wait forever in `blocked`).
    start_escape_radius: float = 1.2
    # m, distance along the path of the look-ahead point handed to the tracker.
    lookahead_distance: float = 1.0
    # m, the goal counts as reached within this distance of the base centre.
    goal_tolerance: float = 0.2
    # m, the same for a final-approach goal (NavigationGoal.tight). Calibration (occlusion
    # 5000-5099, issue 14 v7): robots reported `reached` 0.15-0.33 m short of a target goal,
    # snapped to a turnable cell and inside goal_tolerance, 1.05 m from the target points, where
    # the goal itself was within the STOP distance.
    final_goal_tolerance: float = 0.05
    # m, added to Go2Params.planning_radius (the footprint's circumscribed radius): UNKNOWN cells
    # this close to the base centre count as free for the look-ahead test, since the robot's body
    # stands or has turned there. OCCUPIED/NEGATIVE cells are never exempt.
    footprint_free_margin: float = 0.0
    # m, a look-ahead cut short by unknown space stops this far (along the path) before it.
    boundary_stop_margin: float = 0.05
    # m, below this distance to the look-ahead point the heading target is not re-aimed.
    heading_min_distance: float = 0.3
    # deg, heading error beyond which the robot turns in place before translating.
    turn_in_place_angle_deg: float = 60.0
    # m/s, largest backwards speed the tracker may use (overshoot corrections only).
    max_reverse_speed: float = 0.2
    # m/s, smallest per-axis velocity limit handed to ruckig (keeps every target reachable).
    velocity_limit_floor: float = 0.03
    # s, look-ahead of the safety filter and of the speed governor.
    safety_horizon: float = 0.5
    # Speed governor: translational speed <= gain * (free distance ahead) / safety_horizon.
    speed_governor_gain: float = 0.8
    # m/s, |measured - reference| translational velocity that re-synchronises the tracker.
    resync_velocity_threshold: float = 0.3
    # rad/s, |measured - reference| yaw rate that re-synchronises the tracker.
    resync_yaw_rate_threshold: float = 0.6
    # m, a robot farther than this from its path triggers a re-plan.
    max_path_deviation: float = 0.75


def passage_radius(config: LocalPlannerConfig, params) -> float:
    """m, the clearance radius (before margins) the planner and the look-ahead require: the
    half-extent of the box moving at most ``passage_heading_tolerance_deg`` off its heading, or the
    circumscribed (turning) radius when narrow passages are off. ``params``: Go2Params."""
    if config.passage_heading_tolerance_deg is None:
        return float(params.planning_radius)
    return float(min(params.footprint.half_extent_across(math.radians(config.passage_heading_tolerance_deg)),
                     params.planning_radius))
