"""Waypoint selection: p*_t = argmax_{p ∈ P_t} m_aff(p), with hysteresis and the STOP rule.

    m_aff(p) = β · m̄(p) + (1 − β) · m_FA(p)       (paper Eq. affordance fusion)

Without a valid FAVM (no imagination, or none fresh enough) m_aff = m̄. The waypoint change
rate counts decisions where argmax m_aff differs from argmax m̄ (paper Table 2).

STOP is decided from observed, verified target evidence only: imagined evidence can move the
waypoint but can never stop the robot.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

import cv2

from systems.nputil import column_max, column_min
from systems.types import NEGATIVE, OCCUPIED, OccupancyMap


@dataclasses.dataclass(kw_only=True)
class SelectorParams:
    beta: float = 0.5  # β: observation/future balance (paper Table 4)
    hysteresis: float = 0.10  # keep the current waypoint unless another beats it by this margin
    # m: commitment (issue 14, calibration occlusion 5100-5199). An exploration waypoint not yet
    # reached is kept, whatever the values say, while a choosable candidate (not excluded: not
    # reached, not blacklisted, still revealing) lies this close to it: the same frontier, its
    # centroid moved as it was seen. The min-max normalised values move by 0.1-0.15 between two
    # decisions from the robot's own motion (travel discount, heading prior), which beat the
    # hysteresis and sent the robot 4-6 m away from a frontier 1 m ahead. None: hysteresis only.
    # Off by default: on calibration homes 5100-5131 it cost SPL (-0.063 [-0.128, -0.003], 2 W /
    # 3 L) while it gained SR on occlusion rooms (BUILD_NOTES "Version 11").
    explore_commit_radius: float | None = None
    reach_radius: float = 0.5  # m, an exploration waypoint this close counts as reached
    # m, STOP when the base is this close (horizontal) to observed target points. Those lie on the
    # target's surface, i.e. inside its footprint, so this is within success_distance (1.0 m of
    # the footprint) with 5 cm of margin (voxel centroids, depth noise). 0.9 until issue 14: the
    # robot then stood inside the success region at 0.91-0.99 m without a STOP (occlusion50).
    stop_distance: float = 0.95
    # m, target goal: a reachable point this close to the target (with the planner's 0.2 m goal
    # tolerance the base then ends within stop_distance). None: derived from the Go2 footprint,
    # see target_goal_radius_for: the nearest a reachable cell gets to an obstacle (the value map's
    # clearance: circumscribed radius 0.383 m + the planner's margins = 0.468 m at 0.05 m cells)
    # plus target_goal_margin (0.598 m); diagrams.navigator sets it from the configured planner.
    target_goal_radius: float | None = None
    # m, beyond that nearest reachable clearance (room for the target points' spread).
    target_goal_margin: float = 0.13
    target_approach_radius: float = 3.0  # m, else the reachable point nearest to the target within this
    # m: standing at that approach goal (within approach_reached_radius), no reachable point gets
    # closer, so STOP if the target points are within this distance. Observed target points lie
    # on the object, i.e. inside its footprint, so <= 1.0 m from them is within ObjectNav's
    # 1.0 m success distance; 2 cm cover the voxel centroids' quantisation.
    stop_distance_exhausted: float = 0.98
    # m: a STOP vote already cast (NavigatorParams.stop_confirm_decisions > 1) is confirmed while
    # the target points stay this close (the same 2 cm argument as stop_distance_exhausted). The
    # robot brakes after the first vote and drifts on: calibration occlusion 5000-5099 (issue 14
    # v7) saw a vote at 0.94 m reset at 0.97 m, inside the success region, while braking from 0.5 m/s.
    stop_confirm_distance: float = 0.98
    # Goal kinds handed to the planner as final approaches (NavigationGoal.tight: no turnable-cell
    # preference when snapped, reached within final_goal_tolerance): the ones chosen for standing
    # within the STOP distance.
    tight_goal_kinds: tuple = ("target", "closest")
    approach_reached_radius: float = 0.3  # m, the planner's 0.2 m goal tolerance + 0.1 m
    match_radius: float = 0.5  # m, previous goal ↔ candidate association for hysteresis
    # Approach points on every side (issue 14): when no reachable observed-free point lies within
    # the target goal radius, a point within it that is not an observed obstacle's neighbour (known
    # free *or unknown*: the planner plans through unknown space and walks up to its boundary, so the
    # map grows on the way) and lies outside the target points' hull (+ approach_clearance) is
    # the goal. None: the reachable clearance (diagrams.navigator sets it from the footprint).
    approach_points: bool = True
    approach_clearance: float | None = None
    # m around a blacklisted target goal (ProgressMonitor) where no approach point is taken again.
    approach_exclusion_radius: float = 0.4
    # Target and closest-point goals may stand in passage cells (ValueMapOutput.reachable_passage:
    # the box fits lengthwise, it cannot turn there) as well as where the robot can turn: a target
    # beside furniture is often nearer than the turning clearance allows (calibration occlusion
    # 5000-5099: 10 episodes ended 0.0-0.2 m outside the success region, holding the closest
    # turnable point). The planner backs out of such a spot with its slide maneuver.
    target_in_passages: bool = True


@dataclasses.dataclass(kw_only=True)
class SelectorState:
    goal_xy: np.ndarray | None = None
    # "explore" | "target" (a reachable point within the goal radius) | "approach" (a point on any
    # side, through unknown space) | "closest" (the reachable point nearest the target) |
    # "recovery" (the progress monitor's back-off) | "none"
    goal_kind: str = "none"
    stop: bool = False
    decisions: int = 0
    favm_decisions: int = 0  # decisions where a valid FAVM was fused
    waypoint_changes: int = 0  # of those, argmax m_aff != argmax m̄
    no_candidate_decisions: int = 0


@dataclasses.dataclass(kw_only=True)
class Decision:
    goal_xy: np.ndarray | None
    goal_kind: str
    stop: bool
    m_aff: np.ndarray  # (P,)
    best_index: int  # argmax m_aff (−1 if no candidates)
    best_index_obs: int  # argmax m̄
    changed_by_favm: bool
    reason: str


def target_goal_radius_for(params: SelectorParams, resolution: float, reachable_clearance: float | None = None) -> float:
    """The target goal radius (m): ``params.target_goal_radius`` if set, else the reachable clearance
    (given, or the default planner's on a map of ``resolution``, from the Go2 footprint) plus
    ``params.target_goal_margin``."""
    if params.target_goal_radius is not None:
        return float(params.target_goal_radius)
    if reachable_clearance is None:
        from models.go2.params import load_go2_params
        from systems.control.grid_search import reachable_clearance as clearance_of
        from systems.control.planner_config import LocalPlannerConfig

        reachable_clearance = clearance_of(load_go2_params().planning_radius, resolution, LocalPlannerConfig())
    return float(reachable_clearance + params.target_goal_margin)


def fuse_affordance(m_bar: np.ndarray, m_fa: np.ndarray | None, beta: float) -> np.ndarray:
    if m_fa is None:
        return np.asarray(m_bar, float).copy()
    m_fa = np.asarray(m_fa, float)
    if m_fa.shape != np.shape(m_bar) or not np.all(np.isfinite(m_fa)):
        raise ValueError("FAVM scores must be finite and match the candidate set")
    return beta * np.asarray(m_bar, float) + (1.0 - beta) * m_fa


def _nearest_in_mask(mask: np.ndarray, occ: OccupancyMap, points_xy: np.ndarray, radius: float,
                     robot_xy: np.ndarray) -> np.ndarray | None:
    """The mask cell within `radius` of any of the points that is nearest to those points
    (ties: nearest to the robot)."""
    pts = np.asarray(points_xy, float).reshape(-1, 2)
    if len(pts) == 0:
        return None
    lo = column_min(pts) - radius
    hi = column_max(pts) + radius
    r0, c0 = occ.world_to_cell(lo)
    r1, c1 = occ.world_to_cell(hi)
    r0, c0 = max(0, int(r0)), max(0, int(c0))
    r1, c1 = min(mask.shape[0] - 1, int(r1)), min(mask.shape[1] - 1, int(c1))
    if r0 > r1 or c0 > c1:
        return None
    rr, cc = np.nonzero(mask[r0:r1 + 1, c0:c1 + 1])
    if len(rr) == 0:
        return None
    cells = occ.cell_to_world(rr + r0, cc + c0)
    if len(pts) > 256:  # bound the cost: a subsample of target points is enough
        pts = pts[np.linspace(0, len(pts) - 1, 256).astype(int)]
    d = np.sqrt(((cells[:, None, :] - pts[None, :, :]) ** 2).sum(-1)).min(1)
    ok = d <= radius
    if not ok.any():
        return None
    cells, d = cells[ok], d[ok]
    score = d + 1e-3 * np.linalg.norm(cells - robot_xy, axis=1)
    return cells[int(np.argmin(score))]


def approach_cells(occ: OccupancyMap, points_xy: np.ndarray, radius: float, clearance: float,
                   robot_xy: np.ndarray, excluded_xy: np.ndarray | None = None,
                   excluded_radius: float = 0.0) -> np.ndarray:
    """Approach points around observed target points, nearest to the robot first: cells within
    ``radius`` of a point, farther than ``clearance`` from every observed OCCUPIED / NEGATIVE cell
    and from the points' convex hull (the object's unseen inside is no place to stand), and not
    within ``excluded_radius`` of ``excluded_xy``. UNKNOWN cells count: the other side of the
    object is often unseen. Returns (K, 2) world xy."""
    pts = np.asarray(points_xy, float).reshape(-1, 2)
    if len(pts) == 0:
        return np.zeros((0, 2))
    res = occ.resolution
    pad = radius + clearance + 2 * res
    r0, c0 = occ.world_to_cell(column_min(pts) - pad)
    r1, c1 = occ.world_to_cell(column_max(pts) + pad)
    H, W = occ.cells.shape
    r0, c0, r1, c1 = max(0, int(r0)), max(0, int(c0)), min(H - 1, int(r1)), min(W - 1, int(c1))
    if r0 > r1 or c0 > c1:
        return np.zeros((0, 2))
    sub = occ.cells[r0:r1 + 1, c0:c1 + 1]
    blocked = ((sub == OCCUPIED) | (sub == NEGATIVE)).astype(np.uint8)
    # The hull of the target points (in window cells) joins the obstacles.
    pr, pc = occ.world_to_cell(pts)
    hull_pts = np.stack([pc - c0, pr - r0], 1).astype(np.int32)
    if len(hull_pts) >= 3:
        cv2.fillConvexPoly(blocked, cv2.convexHull(hull_pts), 1)
    else:
        ok_p = (hull_pts[:, 0] >= 0) & (hull_pts[:, 1] >= 0) & (hull_pts[:, 0] < blocked.shape[1]) & \
            (hull_pts[:, 1] < blocked.shape[0])
        blocked[hull_pts[ok_p, 1], hull_pts[ok_p, 0]] = 1
    if not blocked.any():
        return np.zeros((0, 2))
    dist = cv2.distanceTransform(1 - blocked, cv2.DIST_L2, 5) * res
    rr, cc = np.nonzero(dist > clearance)
    if len(rr) == 0:
        return np.zeros((0, 2))
    cells = occ.cell_to_world(rr + r0, cc + c0)
    if len(pts) > 256:
        pts = pts[np.linspace(0, len(pts) - 1, 256).astype(int)]
    from systems.decision.value_map import pairwise_sq_dist  # noqa: PLC0415 - same layer, avoids a cycle
    near = pairwise_sq_dist(cells, pts).min(1) <= radius * radius
    cells = cells[near]
    if excluded_xy is not None and len(excluded_xy) and len(cells):
        far = pairwise_sq_dist(cells, np.asarray(excluded_xy, float).reshape(-1, 2)).min(1) > excluded_radius ** 2
        cells = cells[far]
    if len(cells) == 0:
        return np.zeros((0, 2))
    order = np.argsort(np.linalg.norm(cells - np.asarray(robot_xy, float), axis=1), kind="stable")
    return cells[order]


def _mask_without(mask: np.ndarray, occ: OccupancyMap, excluded_xy: np.ndarray | None, radius: float) -> np.ndarray:
    """``mask`` with the cells within ``radius`` of the excluded points cleared."""
    if excluded_xy is None or len(excluded_xy) == 0:
        return mask
    out = mask.copy()
    stamp = np.zeros(mask.shape, np.uint8)
    rad = max(1, int(round(radius / occ.resolution)))
    r, c = occ.world_to_cell(np.asarray(excluded_xy, float).reshape(-1, 2))
    for rr, cc in zip(r, c):
        if occ.in_bounds(rr, cc):
            cv2.circle(stamp, (int(cc), int(rr)), rad, 1, thickness=-1)
    out &= stamp == 0
    return out


def select_waypoint(state: SelectorState, *, candidates_xy: np.ndarray, m_bar: np.ndarray,
                    m_fa: np.ndarray | None, robot_xy, target_points_xy: np.ndarray | None,
                    reachable: np.ndarray, occ: OccupancyMap,
                    params: SelectorParams, excluded: np.ndarray | None = None,
                    target_excluded_xy: np.ndarray | None = None, closest_exhausted: bool = False,
                    is_frontier: np.ndarray | None = None,
                    target_reachable: np.ndarray | None = None,
                    stop_pending: bool = False, stop_allowed: bool = True,
                    evidence: str = "verified", commit: bool = True) -> tuple[SelectorState, Decision]:
    """One decision. Pure: returns the new selector state and the decision.

    ``excluded``: candidates not to choose (reached or blacklisted exploration goals; their m
    values are already lowered by the caller); ``target_excluded_xy``: blacklisted target goals
    (ProgressMonitor), around which no target or approach goal is taken; ``closest_exhausted``:
    a "closest" goal was reached without STOP before (then exploring towards the target beats
    walking to the next-closest point); ``is_frontier``: frontier candidates (preferred when
    exploring towards a target); ``target_reachable``: where target and closest-point goals may
    stand (default ``reachable``); ``stop_pending``: the previous decision voted STOP (then the
    vote is confirmed within ``stop_confirm_distance``); ``stop_allowed`` False: the target points
    are a glimpse not yet verified (go and look again; never STOP on them), ``evidence`` names them
    in the decision's reason; ``commit`` False: no commitment this decision
    (``explore_commit_radius``; the navigator passes False for the frontier policy, whose
    nearest-frontier choice has no value jitter, and when a future arrived since the last
    decision: new evidence re-decides, with hysteresis, as the paper's argmax does)."""
    robot_xy = np.asarray(robot_xy, float)
    st = dataclasses.replace(state, decisions=state.decisions + 1)
    cand = np.asarray(candidates_xy, float).reshape(-1, 2)
    m_aff = fuse_affordance(m_bar, m_fa, params.beta) if len(cand) else np.zeros(0)
    best = int(np.argmax(m_aff)) if len(cand) else -1
    best_obs = int(np.argmax(m_bar)) if len(cand) else -1
    changed = False
    if m_fa is not None and len(cand):
        st.favm_decisions += 1
        changed = best != best_obs
        st.waypoint_changes += int(changed)

    # 1) Verified target: STOP if close enough, else go to it.
    if target_points_xy is not None and len(target_points_xy):
        tp = np.asarray(target_points_xy, float).reshape(-1, 2)
        stop_at = max(params.stop_distance, params.stop_confirm_distance) if stop_pending else params.stop_distance
        if stop_allowed and float(np.min(np.linalg.norm(tp - robot_xy, axis=1))) <= stop_at:
            st.stop, st.goal_kind, st.goal_xy = True, "target", robot_xy.copy()
            return st, Decision(goal_xy=robot_xy.copy(), goal_kind="target", stop=True, m_aff=m_aff,
                                best_index=best, best_index_obs=best_obs, changed_by_favm=changed,
                                reason="target within stop distance")
        d_tp = float(np.min(np.linalg.norm(tp - robot_xy, axis=1)))
        goal_radius = target_goal_radius_for(params, occ.resolution)
        t_reach = reachable if target_reachable is None else target_reachable
        reach_ok = _mask_without(t_reach, occ, target_excluded_xy, params.approach_exclusion_radius)
        goal = _nearest_in_mask(reach_ok, occ, tp, goal_radius, robot_xy)
        kind, reason = "target", f"{evidence} target"
        if goal is None and stop_allowed:
            # No reachable observed-free point within the goal radius yet. Standing at the
            # reachable point nearest the target, STOP if the target is within the relaxed distance.
            nearest = _nearest_in_mask(t_reach, occ, tp, params.target_approach_radius, robot_xy)
            if (nearest is not None and np.linalg.norm(nearest - robot_xy) <= params.approach_reached_radius
                    and d_tp <= params.stop_distance_exhausted):
                st.stop, st.goal_kind, st.goal_xy = True, "target", robot_xy.copy()
                return st, Decision(goal_xy=robot_xy.copy(), goal_kind="target", stop=True, m_aff=m_aff,
                                    best_index=best, best_index_obs=best_obs, changed_by_favm=changed,
                                    reason="target within the relaxed stop distance; no reachable point closer")
        if goal is None and params.approach_points:
            clearance = params.approach_clearance
            if clearance is None:
                clearance = goal_radius - params.target_goal_margin
            pts = approach_cells(occ, tp, goal_radius, clearance, robot_xy, target_excluded_xy,
                                 params.approach_exclusion_radius)
            if len(pts):
                goal, kind = pts[0], "approach"
                reason = f"{evidence} target (approach point on another side, through unknown space)"
        if goal is None and not closest_exhausted:
            goal = _nearest_in_mask(reach_ok, occ, tp, params.target_approach_radius, robot_xy)
            kind, reason = "closest", f"{evidence} target (closest reachable point: none within the goal radius yet)"
        if goal is not None:
            st.goal_kind, st.goal_xy = kind, goal
            return st, Decision(goal_xy=goal, goal_kind=kind, stop=False, m_aff=m_aff, best_index=best,
                                best_index_obs=best_obs, changed_by_favm=changed, reason=reason)
        if len(cand):
            # Every approach is exhausted: explore towards the target (the candidate nearest to it).
            ok = np.ones(len(cand), bool) if excluded is None else ~np.asarray(excluded, bool)
            if is_frontier is not None and (ok & np.asarray(is_frontier, bool)).any():
                ok &= np.asarray(is_frontier, bool)  # frontiers nearest the target first
            if ok.any():
                centre = tp.mean(0)
                d_c = np.where(ok, np.linalg.norm(cand - centre, axis=1), np.inf)
                j = int(np.argmin(d_c))
                st.goal_kind, st.goal_xy = "explore", cand[j].copy()
                return st, Decision(goal_xy=st.goal_xy, goal_kind="explore", stop=False, m_aff=m_aff, best_index=j,
                                    best_index_obs=best_obs, changed_by_favm=changed,
                                    reason=f"{evidence} target unreachable so far: explore towards it")

    # 2) Exploration: argmax m_aff with hysteresis.
    if best < 0:
        st.no_candidate_decisions += 1
        keep = st.goal_xy if st.goal_kind == "explore" else None
        return st, Decision(goal_xy=keep, goal_kind="explore" if keep is not None else "none", stop=False,
                            m_aff=m_aff, best_index=-1, best_index_obs=-1, changed_by_favm=False,
                            reason="no candidates")
    choice = best
    reason = "argmax"
    if st.goal_kind == "explore" and st.goal_xy is not None:
        if np.linalg.norm(st.goal_xy - robot_xy) > params.reach_radius:
            d = np.linalg.norm(cand - st.goal_xy, axis=1)
            j = int(np.argmin(d))
            if params.explore_commit_radius is not None and commit:
                ok = d <= params.explore_commit_radius
                if excluded is not None:
                    ok &= ~np.asarray(excluded, bool)
                if ok.any():
                    choice = int(np.flatnonzero(ok)[np.argmin(d[ok])])
                    reason = "committed"
            elif d[j] <= params.match_radius and m_aff[j] >= m_aff[best] - params.hysteresis:
                choice = j
    # Never choose a waypoint already reached when something else exists.
    if np.linalg.norm(cand[choice] - robot_xy) <= params.reach_radius and len(cand) > 1:
        far = np.linalg.norm(cand - robot_xy, axis=1) > params.reach_radius
        if far.any():
            masked = np.where(far, m_aff, -np.inf)
            choice, reason = int(np.argmax(masked)), "argmax"
    if reason == "argmax" and choice != best:
        reason = "hysteresis"
    st.goal_kind, st.goal_xy = "explore", cand[choice].copy()
    return st, Decision(goal_xy=st.goal_xy, goal_kind="explore", stop=False, m_aff=m_aff, best_index=best,
                        best_index_obs=best_obs, changed_by_favm=changed,
                        reason=reason)


def waypoint_change_rate(state: SelectorState) -> float:
    return state.waypoint_changes / state.favm_decisions if state.favm_decisions else 0.0


def heading_to(xy_from, xy_to) -> float:
    d = np.asarray(xy_to, float) - np.asarray(xy_from, float)
    return math.atan2(d[1], d[0])
