"""Local planner core: grid shortest path + ruckig tracking + a final safety filter (pure numpy).

One control tick (``local_planner_update``, 20 Hz) goes:

1. **Inputs** are checked: a non-finite pose, velocity or goal, or an empty / malformed map, gives
   an exact zero command and a counted fault (``PlannerStatus.faults``).
2. **Planning** (only when the goal or the map changes, or every ``replan_period``): 8-connected
   Dijkstra (``scipy.sparse.csgraph``, C speed; no corner cutting) on the occupancy grid with
   OCCUPIED and NEGATIVE cells (and the outside of the map) inflated by ``planning_radius`` plus
   a discretisation margin (exact disk kernel, ``cv2.dilate``), downsampled to
   ``planning_resolution`` (a coarse cell is blocked if any of its fine cells is). UNKNOWN cells
   are allowed at ``1 + unknown_cost`` per metre. The search is restricted to the ellipse of
   paths of cost <= L (foci start and goal) for growing L, so a path found is optimal on the grid
   while a short route searches a small graph; then the whole map. A blocked goal is snapped to
   the nearest reachable cell within ``goal_snap_radius``. The path is shortened by line-of-sight
   string pulling on the fine grid and its corners are pushed away from hazards where there is
   room (``path_clearance_margin``).
3. **Look-ahead**: the point ``lookahead_distance`` ahead of the robot's projection on the path,
   cut back before the first sample that is not known FREE or too close to a hazard (the executed
   part of a path never enters unknown space: the robot stops ``boundary_stop_margin`` before the
   boundary and waits for the map to grow), and cut back further until the straight segment
   robot -> point is known free and clear (and does not cut a corner closer to a hazard than the
   path itself goes).
4. **Tracking**: ruckig (jerk-limited, time-optimal) from the last commanded body velocity and
   acceleration to the look-ahead point, planned in the body frame frozen at this tick
   (DOFs x_B, y_B, yaw; x/y time-synchronised, yaw independent). The target heading faces the
   look-ahead point; translation shrinks while the heading error is large (turn first, then walk
   forward). The command is the planned velocity ``control_period`` ahead. Re-planned every tick
   from the measured pose, so commands are continuous with bounded acceleration and jerk (the
   ruckig state is the previous reference; it is re-synchronised to the measured velocity only
   if they diverge). A speed governor lowers the speed limit so that the safety horizon ahead
   (straight line to the target, arc of the current twist) stays free.
5. **Safety filter** (always last): clamp to the Go2 limits and ``navigation_speed``; then
   forward-simulate the command for ``safety_horizon`` (0.5 s) as a constant body twist (exact
   arcs) and refuse it if the oriented 0.70 x 0.31 m box (+ ``box_safety_margin``; turns
   included) would enter an OCCUPIED or NEGATIVE cell (or a cell outside the map). A refused
   command keeps its turn alone or its translation alone where that is safe, else (and when the
   command creeps, ``stall_time``) a maneuver held for up to ``maneuver_hold`` s
   (``systems.control.maneuvers``): slide to the look-ahead point without turning, else step to
   more clearance; else it stops. (With
   ``passage_heading_tolerance_deg = None``: the circumscribed disc, ``planning_radius`` 0.383 m,
   which holds the box at every yaw, and the planner inflates by it everywhere; with passages on,
   step 2 inflates by the passage radius and charges ``passage_cost`` where the disc does not
   fit.) UNKNOWN cells are *not* hazards here (the robot's surroundings,
   including the ground under it, are often unseen; the look-ahead rule keeps the executed path
   in known free space instead). A footprint that already overlaps a hazard cell may back out
   but never push deeper into it, nor touch another one.

Everything the LeafSystem (``systems.control.local_planner_system``) keeps between ticks is one immutable
``PlannerMemory`` value.

Where the parts live (all in ``systems.control``):

- ``planner_config``: ``NavigationGoal``, ``LocalPlannerConfig``, ``STATUSES``;
- ``grid_search``: the map view (``MapView``, ``make_map_view``, ``map_key``), the hazard /
  footprint / inflation helpers, ``clearance_margins``, ``reachable_clearance`` and the search
  (``PathPlan``, ``plan_path``);
- ``lookahead``: ``LookAhead``, ``select_lookahead``;
- ``tracking``: the ruckig tracker (``brake_command``, ``track_command``) and the safety
  filter's checks (``clamp_command``, ``motion_is_safe``, ``free_arc_length``);
- this module: ``PlannerStatus``, ``PlannerMemory`` and the tick ``local_planner_update``;
- ``benchmarks``: ``bench_local_planner`` (run by scripts/bench.py).
"""


import dataclasses
import math

import numpy as np

from models.go2.params import Go2Params
from systems.control.grid_search import (MapView, PathPlan, hazard_distance, hazard_squares, make_map_view, map_key,
                                         plan_path)
from systems.control.lookahead import select_lookahead
from systems.control.maneuvers import Maneuver, choose_maneuver, maneuver_command, same_goal
from systems.control.planner_config import LocalPlannerConfig, NavigationGoal
from systems.control.tracking import (brake_command, clamp_command, free_arc_length, motion_is_safe, track_command,
                                      wrap_angle)
from systems.types import OccupancyMap


def frozen(a: np.ndarray | None) -> np.ndarray | None:
    if a is None:
        return None
    a = np.array(a, float)
    a.flags.writeable = False
    return a


@dataclasses.dataclass(kw_only=True)
class PlannerStatus:
    """What the planner did on its latest tick (the ``planner_status`` port)."""

    # "tracking" | "reached" | "unreachable" | "blocked" | "fault" | "idle" (see STATUSES).
    status: str = "idle"
    # Why: e.g. "unknown_ahead", "obstacle_ahead", "safety_stop", "goal_snapped",
    # "goal_unreachable", "start_blocked", or the fault kind ("nonfinite_pose", ...).
    detail: str = ""
    # (K, 2) current path in W (starts at the robot's position at planning time; empty if none).
    path: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 2)))
    # (2,) look-ahead point in W handed to the tracker, or None.
    lookahead: np.ndarray | None = None
    # (2,) goal the path leads to (the requested one, or snapped into free space), or None.
    goal_xy: np.ndarray | None = None
    # m, base centre to goal_xy (nan without a goal).
    distance_to_goal: float = math.nan
    # (3,) body-frame command (vx, vy, wz) issued on this tick.
    command: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))
    # Fault counts by kind (one count per tick with that fault): nonfinite_pose,
    # nonfinite_velocity, nonfinite_goal, bad_goal, empty_map, bad_map, missing_input,
    # ruckig_error, planner_exception.
    faults: dict = dataclasses.field(default_factory=dict)
    # Ticks on which the safety filter replaced the command by zero.
    safety_stops: int = 0
    # Whether a turn in place at this tick's pose keeps the box clear: no OCCUPIED / NEGATIVE cell
    # within the circumscribed radius + box_safety_margin (the navigator's look-around and
    # recovery turns bypass this planner, so they ask; True when unknown: no map or pose).
    turn_clear: bool = True
    # Where the box could turn (world xy), when turn_clear is False and LocalPlannerConfig.room_search:
    # the end of the escape (or retreat) maneuver from this pose; None otherwise. The navigator walks
    # there before a turn it cannot make here (NavigatorParams.make_room).
    room_xy: tuple | None = None
    # Ticks on which the tracker was re-synchronised to the measured velocity.
    resyncs: int = 0
    # Number of path searches so far.
    replans: int = 0
    # s, time of the latest path search (-1 before the first).
    last_replan_time: float = -1.0
    # s, time of this tick.
    time: float = -1.0
    # Fallback maneuvers started so far, by kind (systems.control.maneuvers.MANEUVERS).
    maneuvers: dict = dataclasses.field(default_factory=dict)
    # s, since when the tracking command has been creeping (nan: it is not).
    stall_since: float = math.nan


@dataclasses.dataclass(kw_only=True, frozen=True)
class PlannerMemory:
    """Everything the planner keeps between ticks (the LeafSystem's abstract state).

    Immutable value: every tick builds a new one, so copies (Context clones, the Simulator's
    scratch state) may share it and ``deepcopy`` returns it as is.
    """

    view: MapView | None = None  # the map's layers (rebuilt when map_key changes)
    goal_key: tuple | None = None  # (timestamp, x, y) of the goal the plan is for
    plan: PathPlan | None = None  # latest search result for goal_key
    plan_time: float = -math.inf  # s, time of that search
    replan_requested: bool = False  # the path was found invalid on the latest tick
    ref_velocity: np.ndarray = dataclasses.field(default_factory=lambda: frozen(np.zeros(3)))
    ref_acceleration: np.ndarray = dataclasses.field(default_factory=lambda: frozen(np.zeros(3)))
    status: PlannerStatus = dataclasses.field(default_factory=PlannerStatus)
    maneuver: Maneuver | None = None  # the fallback maneuver being held, if any

    def __deepcopy__(self, memo):
        return self

    @property
    def command(self) -> np.ndarray:
        return self.status.command


def _pose_ok(pose) -> bool:
    p = np.asarray(pose, float)
    return p.shape == (3,) and bool(np.all(np.isfinite(p)))


def _away_from_nearest_hazard(view: MapView, xy: np.ndarray, yaw: float, reach: float) -> np.ndarray | None:
    """Unit body-frame direction from the nearest hazard cell centre within ``reach`` to ``xy``."""
    x0, y0 = hazard_squares(view, xy[None], reach)
    if len(x0) == 0:
        return None
    c = np.column_stack([x0, y0]) + 0.5 * view.resolution
    k = int(np.argmin(np.linalg.norm(c - xy, axis=1)))
    d = xy - c[k]
    n = float(np.hypot(*d))
    if n < 1e-9:
        return None
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array([cy * d[0] + sy * d[1], -sy * d[0] + cy * d[1]]) / n


def local_planner_update(memory: PlannerMemory, *, occupancy: OccupancyMap | None, pose,
                         base_velocity, goal: NavigationGoal | None, time: float,
                         config: LocalPlannerConfig, params: Go2Params,
                         missing_input: str = "") -> PlannerMemory:
    """One control tick. ``pose`` = (x, y, yaw) of B in W; ``base_velocity`` = measured body
    (vx, vy, wz) or None (then the previous command stands in for it)."""
    st = memory.status
    faults = dict(st.faults)
    safety_stops, resyncs, replans = st.safety_stops, st.resyncs, st.replans
    plan, plan_time, goal_key = memory.plan, memory.plan_time, memory.goal_key
    last_replan = st.last_replan_time
    maneuvers = dict(st.maneuvers)

    def done(view, command, ref_a, status, detail, *, lookahead=None, replan_requested=False,
             fault="", maneuver=None, stall_since=math.nan):
        if fault:
            faults[fault] = faults.get(fault, 0) + 1
        cmd = frozen(command)
        has_plan = plan is not None and plan.status == "ok"
        goal_xy = plan.goal_xy if plan is not None and plan.goal_xy is not None else None
        dist = math.nan
        if goal_xy is not None and _pose_ok(pose):
            dist = float(np.hypot(*(np.asarray(pose, float)[:2] - goal_xy)))
        turn_clear = True
        if view is not None and _pose_ok(pose):
            reach = params.planning_radius + config.box_safety_margin
            p0 = np.asarray(pose, float)[None, :2]
            turn_clear = bool(hazard_distance(view, p0, reach + 0.01)[0] >= reach)
        room_xy = None
        if not turn_clear and config.room_search:
            box_ = ((0.5 * params.footprint.length, 0.5 * params.footprint.width, config.box_safety_margin)
                    if config.passage_heading_tolerance_deg is not None else None)
            m = choose_maneuver(view, np.asarray(pose, float), None, time, None, config, params, box_)
            if m is not None and m.kind in ("escape", "retreat"):
                room_xy = (float(m.point[0]), float(m.point[1]))
        status_out = PlannerStatus(
            status=status, detail=detail, turn_clear=turn_clear, room_xy=room_xy,
            path=frozen(plan.path) if has_plan else frozen(np.zeros((0, 2))),
            lookahead=frozen(lookahead), goal_xy=frozen(goal_xy), distance_to_goal=dist,
            command=cmd, faults=faults, safety_stops=safety_stops, resyncs=resyncs,
            replans=replans, last_replan_time=last_replan, time=float(time), maneuvers=maneuvers,
            stall_since=stall_since)
        return PlannerMemory(view=view, goal_key=goal_key, plan=plan, plan_time=plan_time,
                             replan_requested=replan_requested, ref_velocity=cmd,
                             ref_acceleration=frozen(ref_a), status=status_out, maneuver=maneuver)

    zero = np.zeros(3)
    # -- inputs ---------------------------------------------------------------------------
    if missing_input:
        return done(memory.view, zero, zero, "fault", missing_input, fault="missing_input")
    view, map_changed, map_fault = memory.view, False, ""
    try:
        key = map_key(occupancy) if occupancy is not None else None
    except Exception:  # noqa: BLE001 - e.g. a non-numeric timestamp
        key = None
    if key is None or view is None or view.key != key:
        view, map_fault = make_map_view(occupancy) if key is not None else (None, "bad_map")
        map_changed = True
    if map_fault == "empty_map" and float(getattr(occupancy, "timestamp", 0.0)) < 0:
        # No map published yet (the mapper has not integrated its first frame): wait, not a fault.
        return done(None, zero, zero, "idle", "no_map_yet")
    if map_fault:
        return done(None, zero, zero, "fault", map_fault, fault=map_fault)
    if not _pose_ok(pose):
        return done(view, zero, zero, "fault", "nonfinite_pose", fault="nonfinite_pose")
    pose = np.asarray(pose, float)
    v_meas = None
    if base_velocity is not None:
        v_meas = np.asarray(base_velocity, float).reshape(-1)
        if v_meas.shape != (3,) or not np.all(np.isfinite(v_meas)):
            return done(view, zero, zero, "fault", "nonfinite_velocity", fault="nonfinite_velocity")
    goal_xy = None
    if goal is not None and not goal.stop and goal.xy is not None:
        try:
            goal_xy = np.asarray(goal.xy, float).reshape(2)
            goal_t = float(goal.timestamp)
        except (TypeError, ValueError):
            return done(view, zero, zero, "fault", "bad_goal", fault="bad_goal")
        if not np.all(np.isfinite(goal_xy)):
            return done(view, zero, zero, "fault", "nonfinite_goal", fault="nonfinite_goal")

    ref_v = np.array(memory.ref_velocity, float)
    ref_a = np.array(memory.ref_acceleration, float)
    if v_meas is not None and (
            np.hypot(*(v_meas[:2] - ref_v[:2])) > config.resync_velocity_threshold
            or abs(v_meas[2] - ref_v[2]) > config.resync_yaw_rate_threshold):
        ref_v, ref_a = v_meas.copy(), np.zeros(3)
        resyncs += 1
    T = config.safety_horizon
    r = params.planning_radius
    box = None
    if config.passage_heading_tolerance_deg is not None:
        box = (0.5 * params.footprint.length, 0.5 * params.footprint.width, config.box_safety_margin)

    def filtered(v, a):
        """Clamp + forward-simulated footprint check; returns (command, acceleration, stopped).
        With the oriented box, a command whose translation would hit keeps its turn when the turn
        alone is safe (the robot aligns with a passage before entering it)."""
        cmd = clamp_command(v, params)
        if np.max(np.abs(cmd - v)) > 1e-6:  # a real cut: the reference restarts from rest
            a = np.zeros(3)
        if not motion_is_safe(view, pose, cmd, T, r, box):
            if box is not None and abs(cmd[2]) > 1e-6:
                # The box: keep the part of the command that is safe on its own, the turn first
                # (align with a passage, then enter it), else the translation (slide past the
                # corner the turn would sweep into).
                for part in ((0.0, 0.0, 1.0), (1.0, 1.0, 0.0)):
                    sub = cmd * np.array(part)
                    if np.abs(sub).max() > 1e-6 and motion_is_safe(view, pose, sub, T, r, box):
                        return sub, a * np.array(part), False
            return np.zeros(3), np.zeros(3), True
        return cmd, a, False

    # -- no goal / STOP: decelerate to zero ------------------------------------------------
    if goal_xy is None:
        plan, goal_key = None, None
        v, a = brake_command(ref_v, ref_a, config, params)
        cmd, a, stopped = filtered(v, a)
        safety_stops += int(stopped)
        return done(view, cmd, a, "idle", "stop" if goal is not None and goal.stop else "no_goal")

    # -- (re)plan --------------------------------------------------------------------------
    new_key = (goal_t, float(goal_xy[0]), float(goal_xy[1]))
    if new_key != goal_key:
        plan, goal_key = None, new_key
    since = time - plan_time
    failed = plan is not None and plan.status != "ok"
    period = config.unreachable_replan_period if failed else config.replan_period
    min_interval = config.unreachable_replan_period if failed else config.min_replan_interval
    if (plan is None or since >= period - 1e-9
            or ((map_changed or memory.replan_requested) and since >= min_interval - 1e-9)):
        try:
            plan = plan_path(view, pose[:2], goal_xy, config, params, tight=bool(getattr(goal, "tight", False)))
        except Exception:  # noqa: BLE001 - never crash the control loop
            plan = PathPlan(detail="planner_exception")
            faults["planner_exception"] = faults.get("planner_exception", 0) + 1
        if plan.path is not None:
            plan.path.flags.writeable = False
        plan_time, last_replan = float(time), float(time)
        replans += 1
    if plan.status != "ok":
        v, a = brake_command(ref_v, ref_a, config, params)
        cmd, a, stopped = filtered(v, a)
        safety_stops += int(stopped)
        return done(view, cmd, a, "unreachable", plan.detail)

    # -- look-ahead and tracking -------------------------------------------------------------
    p, yaw = pose[:2], float(pose[2])
    la = select_lookahead(view, plan.path, p, config, params)
    replan_requested = (la.point is None or la.truncated == "obstacle"
                        or la.deviation > config.max_path_deviation)
    c, s = math.cos(yaw), math.sin(yaw)
    if la.point is None:
        target_B = np.zeros(2)
    else:
        d = la.point - p
        target_B = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])
    yaw_err = 0.0 if la.heading is None else wrap_angle(la.heading - yaw)
    # Speed governor: keep the safety horizon free along the straight line to the target and
    # along the arc of the current reference twist, allowing for the jerk-limited braking lag.
    gain = max(config.speed_governor_gain, 1e-3)
    v_ref = float(np.hypot(*ref_v[:2]))
    lag = 0.5 * v_ref * params.limits.ax_max / params.limits.jerk_max
    reach = params.navigation_speed * T / gain + lag + 0.05
    twists = [np.array([target_B[0], target_B[1], 0.0])]
    if v_ref > 0.05:
        twists.append(ref_v)
    free = min(free_arc_length(view, pose, tw, reach, r, box) for tw in twists)
    speed_cap = gain * max(free - lag, 0.0) / T
    out = track_command(target_B, yaw_err, speed_cap, ref_v, ref_a, config, params)
    fault = ""
    if out is None:
        fault = "ruckig_error"
        out = brake_command(ref_v, ref_a, config, params)
    v, a = out
    goal_dist = float(np.hypot(*(p - plan.goal_xy)))
    lim = params.limits
    step = np.array([lim.ax_max, lim.ay_max, lim.alpha_max]) * config.control_period
    if (la.final and goal_dist < 0.03 and np.abs(v).max() < 0.01 and abs(yaw_err) < 0.02
            and np.all(np.abs(ref_v) <= step)):
        v, a = np.zeros(3), np.zeros(3)  # settled: exact zero instead of a creeping residual
    man = memory.maneuver
    if man is not None and (box is None or not same_goal(man.goal_key, goal_key) or time >= man.until - 1e-9):
        man = None
    if man is not None:  # a held fallback maneuver goes on while its command stays safe
        out_m = maneuver_command(man, view, pose, ref_v, ref_a, config, params, box)
        if out_m is not None:
            cmd, a_m, stopped_m = filtered(*out_m)
            if not stopped_m:
                return done(view, cmd, a_m, "tracking", man.kind, lookahead=la.point,
                            replan_requested=replan_requested, fault=fault, maneuver=man)
        man = None
    cmd, a, stopped = filtered(v, a)
    far = la.point is not None and np.hypot(*target_B) > config.goal_tolerance
    stall_since = math.nan
    if not stopped and far and np.hypot(*cmd[:2]) < config.stall_speed and abs(cmd[2]) < config.stall_yaw_rate:
        stall_since = st.stall_since if math.isfinite(st.stall_since) else float(time)
    stalled = math.isfinite(stall_since) and time - stall_since >= config.stall_time - 1e-9
    if (stopped or stalled) and box is not None and config.slide_fallback:
        # The box can neither follow its command nor its turn or translation alone (or creeps):
        # a held maneuver (systems.control.maneuvers): a slide to the look-ahead, else an escape.
        cand = choose_maneuver(view, pose, la.point, time, goal_key, config, params, box)
        out_m = maneuver_command(cand, view, pose, ref_v, ref_a, config, params, box) if cand is not None else None
        if out_m is not None:
            cmd_m, a_m, stopped_m = filtered(*out_m)
            if not stopped_m:
                maneuvers[cand.kind] = maneuvers.get(cand.kind, 0) + 1
                return done(view, cmd_m, a_m, "tracking", cand.kind, lookahead=la.point,
                            replan_requested=True, fault=fault, maneuver=cand)
    if stopped:
        safety_stops += 1
        return done(view, cmd, a, "blocked", "safety_stop", lookahead=la.point,
                    replan_requested=True, fault=fault)
    if goal_dist <= (config.final_goal_tolerance if getattr(goal, "tight", False) else config.goal_tolerance):
        status, detail = "reached", plan.detail
    elif la.point is None:
        status, detail = "blocked", f"{la.truncated}_ahead" if la.truncated else "no_free_lookahead"
    elif la.truncated and np.hypot(*(la.point - p)) <= config.goal_tolerance:
        status, detail = "blocked", f"{la.truncated}_ahead"
    else:
        status, detail = "tracking", f"{la.truncated}_ahead" if la.truncated else plan.detail
    return done(view, cmd, a, status, detail, lookahead=la.point,
                replan_requested=replan_requested, fault=fault, stall_since=stall_since)
