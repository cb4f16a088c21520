"""Progress monitor: a search that never waits forever (issue 14).

One pure update per decision, before the waypoint is selected. It watches the goal the
navigator handed the planner at the previous decision, the robot's pose and the planner's
status, and

* **blacklists** a goal that is not being approached: the planner reports it ``unreachable`` (or
  ``blocked``) for ``unreachable_decisions`` decisions in a row; or it has been held for
  ``stall_decisions`` decisions while the distance to it shrank by less than ``progress_m``; or a
  target approach point was reached (planner ``reached`` or within ``reached_radius``) and STOP did
  not follow. A blacklisted point (and its ``blacklist_radius``) is never chosen again while
  anything else is left (``BlacklistEntry.kind`` says whether it was an exploration or a target
  approach goal; the two are kept apart because they are chosen from different sets);
* detects **dwelling**: the robot's positions over the last ``dwell_decisions`` decisions all lie
  within ``dwell_radius_m`` of their mean (frozen, or ping-ponging between goals close together):
  every goal held in that window is blacklisted and a recovery starts;
* runs a **recovery** after ``recovery_after_stalls`` stalls without ``recovery_reset_m`` of
  displacement, or on dwelling: first a full turn in place (``recovery_spin_decisions``; it sees
  the robot's surroundings, which unsticks most ``unknown_ahead`` waits), then a back-off to the
  most recent own position at least ``backoff_distance_m`` away (a place the robot has stood, so
  the planner reaches it through observed free space) for at most ``backoff_decisions``.

Everything is a pure function of a frozen ``ProgressState`` (no clocks: decisions count time).
The monitor's cost per decision is a few small numpy operations (bench.py ``progress_monitor``).
"""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(kw_only=True)
class ProgressParams:
    enabled: bool = True  # False: the navigator of before issue 14 (no blacklist, no recovery)
    # Decisions (0.5 s each) a goal may be held without approaching it by progress_m.
    stall_decisions: int = 12
    progress_m: float = 0.25  # m of approach (straight line) that counts as progress
    # Consecutive decisions the planner may report the held goal unreachable / blocked.
    unreachable_decisions: int = 4
    blocked_decisions: int = 10  # blocked (e.g. unknown_ahead: waiting for the map) lasts longer
    same_goal_m: float = 0.5  # m: goals this close are the same held goal
    reached_radius: float = 0.3  # m: a target approach point this close is reached (planner tolerance 0.2 + 0.1)
    # m moved since the previous decision: below it (and with the planner no longer tracking the
    # goal, or reporting it reached), a robot at its target goal has settled there and
    # `reached_no_stop` may blacklist the goal. Calibration (issue 14 v7): goals were blacklisted
    # while the robot still drove into them, 0.15 m short and 1.05 m from the target.
    settle_m: float = 0.05
    blacklist_radius: float = 0.6  # m around a blacklisted goal that is excluded
    max_blacklist: int = 96  # entries kept (oldest dropped)
    # Decisions after which a target / approach / closest-point entry is forgotten (None: never):
    # the map has grown since (calibration occlusion:5021: every approach point of a backpack behind
    # a divider was blacklisted by step 88; seen again from elsewhere at step 230, 1 m from the
    # success region, it was never approached again). Exploration entries stay.
    target_blacklist_ttl: int | None = 80
    dwell_decisions: int = 40  # window (20 s) of the dwelling test
    dwell_radius_m: float = 0.6  # m: all positions of the window within this of their mean = dwelling
    recovery_after_stalls: int = 2  # stalls without recovery_reset_m of displacement start a recovery
    recovery_reset_m: float = 1.0  # m of displacement since the first stall resets the stall count
    recovery_spin_decisions: int = 14  # one full turn at the navigator's spin rate (0.9 rad/s, 7 s)
    backoff_distance_m: float = 1.0  # m: the back-off goal is an own position at least this far
    backoff_decisions: int = 8  # the back-off goal is held at most this long
    trail_spacing_m: float = 0.3  # m between the own positions remembered for the back-off
    max_trail: int = 64


@dataclasses.dataclass(kw_only=True, frozen=True)
class BlacklistEntry:
    xy: tuple  # (x, y) world m
    kind: str  # "explore" | "target" (a target or approach goal) | "closest" (the closest-point hold)
    reason: str  # "unreachable" | "blocked" | "no_progress" | "reached_no_stop" | "dwell"
    at: int = 0  # ProgressState.decisions when it was blacklisted


@dataclasses.dataclass(kw_only=True, frozen=True)
class ProgressState:
    goal_xy: tuple | None = None  # the held goal being watched
    goal_kind: str = "none"
    held_decisions: int = 0  # decisions this goal has been held
    start_dist: float = np.inf  # distance to it when first held
    best_dist: float = np.inf  # the closest the robot got to it
    best_at: int = 0  # held_decisions when best_dist last improved by progress_m
    unreachable_streak: int = 0
    blocked_streak: int = 0
    blacklist: tuple = ()  # BlacklistEntry, oldest first
    recent_xy: tuple = ()  # positions of the last dwell_decisions decisions
    recent_goals: tuple = ()  # goals held at those decisions ((x, y, kind) or None)
    stalls: int = 0  # stalls since the last recovery / reset
    stall_anchor: tuple | None = None  # position at the first of those stalls
    recovery_spin: int = 0  # decisions of turning left
    decisions: int = 0  # decisions watched (the monitor's clock)
    backoff_goal: tuple | None = None
    backoff_left: int = 0
    trail: tuple = ()  # own positions, trail_spacing_m apart, newest last
    # Counters for the result line (how often each thing happened).
    blacklisted: int = 0
    recoveries: int = 0
    dwells: int = 0


@dataclasses.dataclass(kw_only=True, frozen=True)
class ProgressVerdict:
    """What the monitor asks of this decision."""

    spin: bool = False  # turn in place (recovery)
    backoff_xy: np.ndarray | None = None  # go here (recovery); None: select as usual
    reason: str = ""


def _push(seq: tuple, item, cap: int) -> tuple:
    return (seq + (item,))[-cap:]


def blacklist_mask(state: ProgressState, xy: np.ndarray, kind: str, radius: float) -> np.ndarray:
    """Which of the points ``xy`` (K, 2) lie within ``radius`` of a blacklisted goal of ``kind``."""
    xy = np.asarray(xy, float).reshape(-1, 2)
    pts = [e.xy for e in state.blacklist if e.kind == kind]
    if not pts or len(xy) == 0:
        return np.zeros(len(xy), bool)
    b = np.asarray(pts, float)
    # |p|^2 + |q|^2 - 2 p.q: no (K, B, 2) temporaries (600 x 96 in ~0.1 ms)
    d2 = (xy * xy).sum(1)[:, None] + (b * b).sum(1)[None, :] - 2.0 * (xy @ b.T)
    return d2.min(1) <= radius * radius + 1e-9


def _blacklist(state: ProgressState, xy, kind: str, reason: str, params: ProgressParams) -> ProgressState:
    kind = {"approach": "target", "target": "target", "closest": "closest"}.get(kind, "explore")
    entry = BlacklistEntry(xy=(float(xy[0]), float(xy[1])), kind=kind, reason=reason, at=state.decisions)
    return dataclasses.replace(state, blacklist=_push(state.blacklist, entry, params.max_blacklist),
                               blacklisted=state.blacklisted + 1)


def _start_recovery(state: ProgressState, robot_xy: np.ndarray, params: ProgressParams,
                    can_turn: bool = True) -> ProgressState:
    backoff = None
    for p in reversed(state.trail):
        if np.hypot(p[0] - robot_xy[0], p[1] - robot_xy[1]) >= params.backoff_distance_m:
            backoff = p
            break
    return dataclasses.replace(state, recovery_spin=params.recovery_spin_decisions if can_turn else 0,
                               backoff_goal=backoff,
                               backoff_left=params.backoff_decisions if backoff is not None else 0,
                               stalls=0, stall_anchor=None, recoveries=state.recoveries + 1,
                               recent_xy=(), recent_goals=())


def _stall(state: ProgressState, robot_xy: np.ndarray, reason: str, params: ProgressParams,
           can_turn: bool = True) -> ProgressState:
    """The held goal is blacklisted; a second stall close to the first starts a recovery."""
    st = _blacklist(state, state.goal_xy, state.goal_kind, reason, params)
    st = dataclasses.replace(st, goal_xy=None, goal_kind="none", held_decisions=0, unreachable_streak=0,
                             blocked_streak=0, start_dist=np.inf, best_dist=np.inf, best_at=0)
    if reason == "reached_no_stop":
        return st  # an exhausted approach point, not a stuck robot: try the next one, no recovery
    anchor = st.stall_anchor
    if anchor is None or np.hypot(robot_xy[0] - anchor[0], robot_xy[1] - anchor[1]) > params.recovery_reset_m:
        st = dataclasses.replace(st, stalls=1, stall_anchor=(float(robot_xy[0]), float(robot_xy[1])))
    else:
        st = dataclasses.replace(st, stalls=st.stalls + 1)
    if st.stalls >= params.recovery_after_stalls:
        st = _start_recovery(st, robot_xy, params, can_turn)
    return st


def update_progress(state: ProgressState, *, robot_xy, goal_xy, goal_kind: str, planner_status: str = "",
                    stopped: bool = False, can_turn: bool = True,
                    params: ProgressParams) -> tuple[ProgressState, ProgressVerdict]:
    """One decision of the monitor.

    ``goal_xy`` / ``goal_kind``: the goal of the previous decision (what the planner has been
    following; None / "none" for no goal); ``planner_status``: the planner's latest status name
    ("" when not connected); ``can_turn``: False while the footprint's disc is not clear of
    obstacles (the planner's start is blocked), so a recovery backs off without turning first.
    Returns the new state and what this decision must do."""
    if not params.enabled or stopped:
        return state, ProgressVerdict()
    robot_xy = np.asarray(robot_xy, float)
    if not np.all(np.isfinite(robot_xy)):
        return state, ProgressVerdict()
    rxy = (float(robot_xy[0]), float(robot_xy[1]))
    st = dataclasses.replace(state, decisions=state.decisions + 1)
    ttl = params.target_blacklist_ttl
    if ttl is not None and any(e.kind != "explore" and st.decisions - e.at > ttl for e in st.blacklist):
        st = dataclasses.replace(st, blacklist=tuple(e for e in st.blacklist
                                                     if e.kind == "explore" or st.decisions - e.at <= ttl))
    if not st.trail or np.hypot(rxy[0] - st.trail[-1][0], rxy[1] - st.trail[-1][1]) >= params.trail_spacing_m:
        st = dataclasses.replace(st, trail=_push(st.trail, rxy, params.max_trail))
    # A recovery in progress: turn, then back off.
    if st.recovery_spin > 0:
        st = dataclasses.replace(st, recovery_spin=st.recovery_spin - 1)
        return st, ProgressVerdict(spin=True, reason="recovery: turn in place")
    if st.backoff_left > 0 and st.backoff_goal is not None:
        if np.hypot(rxy[0] - st.backoff_goal[0], rxy[1] - st.backoff_goal[1]) > params.reached_radius:
            st = dataclasses.replace(st, backoff_left=st.backoff_left - 1)
            return st, ProgressVerdict(backoff_xy=np.asarray(st.backoff_goal, float), reason="recovery: back off")
        st = dataclasses.replace(st, backoff_left=0, backoff_goal=None)
    # Watch the held goal.
    gxy = None if goal_xy is None or not np.all(np.isfinite(goal_xy)) else (float(goal_xy[0]), float(goal_xy[1]))
    moved = np.hypot(rxy[0] - st.recent_xy[-1][0], rxy[1] - st.recent_xy[-1][1]) if st.recent_xy else 0.0
    g_entry = None if gxy is None else (gxy[0], gxy[1], goal_kind)
    st = dataclasses.replace(st, recent_xy=_push(st.recent_xy, rxy, params.dwell_decisions),
                             recent_goals=_push(st.recent_goals, g_entry, params.dwell_decisions))
    if gxy is None or goal_kind not in ("explore", "target", "approach", "closest"):
        st = dataclasses.replace(st, goal_xy=None, goal_kind="none", held_decisions=0, unreachable_streak=0,
                                 blocked_streak=0)
    else:
        d = float(np.hypot(rxy[0] - gxy[0], rxy[1] - gxy[1]))
        same = st.goal_xy is not None and np.hypot(gxy[0] - st.goal_xy[0], gxy[1] - st.goal_xy[1]) <= params.same_goal_m
        if not same:
            st = dataclasses.replace(st, goal_xy=gxy, goal_kind=goal_kind, held_decisions=0, start_dist=d,
                                     best_dist=d, best_at=0, unreachable_streak=0, blocked_streak=0)
        st = dataclasses.replace(st, held_decisions=st.held_decisions + 1,
                                 unreachable_streak=st.unreachable_streak + 1 if planner_status == "unreachable" else 0,
                                 blocked_streak=st.blocked_streak + 1 if planner_status == "blocked" else 0)
        if d <= st.best_dist - params.progress_m:
            st = dataclasses.replace(st, best_dist=d, best_at=st.held_decisions)
        # Reached: the planner says so, or the robot stands within reached_radius, settled, and
        # the planner is not still tracking the goal (a robot creeping into a tight spot is left
        # to the no-progress rule below).
        settled_near = d <= params.reached_radius and moved <= params.settle_m and planner_status != "tracking"
        if goal_kind in ("target", "approach", "closest") and (planner_status == "reached" or settled_near) \
                and st.held_decisions >= 2:
            # The navigator stops within stop distance of the target; standing here, it did not.
            return _stall(st, robot_xy, "reached_no_stop", params, can_turn), ProgressVerdict(reason="target goal reached, no STOP")
        if st.unreachable_streak >= params.unreachable_decisions:
            return _stall(st, robot_xy, "unreachable", params, can_turn), ProgressVerdict(reason="goal unreachable")
        if st.blocked_streak >= params.blocked_decisions:
            return _stall(st, robot_xy, "blocked", params, can_turn), ProgressVerdict(reason="planner blocked")
        if st.held_decisions - st.best_at >= params.stall_decisions:
            return _stall(st, robot_xy, "no_progress", params, can_turn), ProgressVerdict(reason="no progress")
    # Dwelling: the robot stayed in a small disc for the whole window (whatever its goals were).
    if len(st.recent_xy) >= params.dwell_decisions:
        pts = np.asarray(st.recent_xy, float)
        if float(np.max(np.linalg.norm(pts - pts.mean(0), axis=1))) <= params.dwell_radius_m:
            for g in {g for g in st.recent_goals if g is not None}:
                st = _blacklist(st, g[:2], g[2], "dwell", params)
            st = dataclasses.replace(st, dwells=st.dwells + 1, goal_xy=None, goal_kind="none", held_decisions=0)
            st = _start_recovery(st, robot_xy, params, can_turn)
            if st.recovery_spin > 0:
                st = dataclasses.replace(st, recovery_spin=st.recovery_spin - 1)
                return st, ProgressVerdict(spin=True, reason="dwelling: recovery")
            return st, ProgressVerdict(reason="dwelling: recovery (back off)")
    return st, ProgressVerdict()


def bench_progress_monitor() -> list[dict]:
    """Per-decision cost of the monitor (scripts/bench.py): one update with a full window, trail
    and blacklist, plus the blacklist mask over 600 candidates; and the approach points around a
    target on a partly explored 40 m map."""
    import time  # noqa: PLC0415 - bench only

    from systems.control.benchmarks import make_bench_map  # noqa: PLC0415 - bench only
    from systems.decision.waypoint_selector import approach_cells  # noqa: PLC0415 - bench only

    rng = np.random.default_rng(0)
    params = ProgressParams(stall_decisions=10_000, dwell_decisions=40)
    st = ProgressState(blacklist=tuple(BlacklistEntry(xy=tuple(rng.uniform(0, 20, 2)), kind="explore", reason="x")
                                       for _ in range(params.max_blacklist)),
                       trail=tuple(tuple(p) for p in rng.uniform(0, 20, (params.max_trail, 2))))
    for k in range(params.dwell_decisions):  # fill the window (robot walking, never dwelling)
        st, _ = update_progress(st, robot_xy=np.array([0.1 * k, 0.0]), goal_xy=np.array([30.0, 0.0]),
                                goal_kind="explore", planner_status="tracking", params=params)
    cand = rng.uniform(0, 20, (600, 2))
    occ = make_bench_map()
    tp = np.array([[12.3, 7.4], [12.4, 7.5], [12.5, 7.4], [12.4, 7.3]])

    def timed(fn, n):
        ts = []
        for _ in range(n):
            t0 = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t0)
        return float(np.median(ts)), float(np.percentile(ts, 90))

    def decision():
        s, _ = update_progress(st, robot_xy=np.array([4.0, 0.0]), goal_xy=np.array([30.0, 0.0]), goal_kind="explore",
                               planner_status="tracking", params=params)
        blacklist_mask(s, cand, "explore", params.blacklist_radius)

    m, p90 = timed(decision, 300)
    rows = [dict(name="progress_monitor.decision", median_s=m, p90_s=p90, target_s=0.001,
                 notes="update (full window, trail, 96 blacklisted) + blacklist mask of 600 candidates")]
    m, p90 = timed(lambda: approach_cells(occ, tp, 0.6, 0.47, np.array([10.0, 7.0])), 50)
    rows.append(dict(name="progress_monitor.approach_cells", median_s=m, p90_s=p90,
                     notes="approach points around a seen target (only while one is seen and unreachable)"))
    return rows
