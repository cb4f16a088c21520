"""LeafSystems of the decision layer: observation value map, FAVM and waypoint selector.

    Mapper ─► ObservationValueMapSystem ─► value_map ─┬──────────────► WaypointSelectorSystem ─► goal
                                                     └► FavmSystem ─► favm ─┘
    AsyncImagination ─► imagined_future ─► FavmSystem

The candidates P_t are computed once, by the value-map system, and shared by the FAVM and the
selector, as the paper requires. All three run on the decision clock (NavigatorParams.
decision_period, 2 Hz): each stores its result for the decision in abstract state in a periodic
unrestricted update, and its output port only reads that state (nothing is computed in an
output calculation, so a visualiser or a trace that reads the ports never recomputes anything).

Event order within one decision at tick t (explicit offsets, because Drake runs simultaneous
events on the state from before all of them; BUILD_NOTES "Event order within a decision"):

    t + 0        mapper, trajectory history, AsyncImagination (and the sensor, planner, plant)
    t + 0.25 ms  ObservationValueMapSystem: m̄ over P_t from that tick's map, pose and future
    t + 0.5 ms   FavmSystem: m_FA over the same P_t                 (NavigatorParams.favm_offset_s)
    t + 1 ms     WaypointSelectorSystem: the decision (goal, STOP)  (NavigatorParams.decision_offset_s)
    t + 250 ms   NavigatorVisualizer publish (reads the ports: the state of decision t)

Persistent state (trajectory history, selector hysteresis) lives in the Context too.
"""

import copy
import dataclasses
import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import Context, LeafSystem, State

from scenes import categories
from systems.control.local_planner import PlannerStatus
from systems.control.planner_config import NavigationGoal
from systems.decision.favm import FavmParams, FavmResult, FusedPrimitives, compute_favm
from systems.decision.language_prior import LanguagePrior
from systems.decision.look import LookParams, look_turn
from systems.decision.progress import ProgressParams, ProgressState, blacklist_mask, update_progress
from systems.decision.value_map import (ObservationValueMap, ValueMapParams, bin_landmarks,
                                        imagined_candidates, make_candidates, observation_value_map, reachable_mask,
                                        geodesic_distances, thin_history, traversable_mask, with_imagined)
from systems.decision.waypoint_selector import Decision, SelectorParams, SelectorState, select_waypoint
from systems.gaussians import Gaussians
from systems.types import ImaginedFuture, OccupancyMap

POLICIES = ("value_map", "frontier", "random")


def pose2_from_X_WB(X_WB: RigidTransform) -> tuple[np.ndarray, float]:
    p = X_WB.translation()
    R = X_WB.rotation().matrix()
    return np.array([p[0], p[1]]), math.atan2(R[1, 0], R[0, 0])


# ---------------------------------------------------------------------------------------------
# Observation value map.

@dataclasses.dataclass(kw_only=True)
class ValueMapOutput:
    """What the value-map system publishes for one decision."""

    value_map: ObservationValueMap | None = None  # None: no map yet
    reachable: np.ndarray | None = None  # bool cells of the occupancy grid reachable from the robot
    # The same component at the passage clearance, without the turning-clearance cut (None: as
    # ``reachable``): where the robot may stand at a target, which it need not turn at.
    reachable_passage: np.ndarray | None = None
    occupancy: OccupancyMap | None = None
    robot_xy: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(2))
    robot_yaw: float = 0.0
    reason: str = "no map yet"
    time: float = -1.0  # s, the decision-clock time it was computed at (< 0: before the first decision)


@dataclasses.dataclass(frozen=True)
class DecisionResult:
    """One decision's result (ValueMapOutput, FavmOutput) as abstract state. Drake clones a
    system's abstract state on each of its updates; the result is never mutated after it is made
    (every update stores a new one), so a clone shares it instead of copying its arrays."""

    value: object

    def __deepcopy__(self, memo):
        return self


def landmark_relevance_by_label(prior: LanguagePrior, target_id: int, instruction_landmarks: list[int]) -> np.ndarray:
    """rel(target, label) for every label id (0 for structure, hazards, unknown and the target)."""
    rel = np.zeros(64)
    for c in categories.all_categories():
        if c.kind != "object" or c.id == target_id:
            continue
        try:
            rel[c.id] = prior.relevance(target_id, c.id)
        except Exception:  # noqa: BLE001 - a prior without this landmark gives it no weight
            rel[c.id] = 0.0
    for lid in instruction_landmarks:
        if 0 <= lid < len(rel) and lid != target_id:
            rel[lid] = max(rel[lid], 1.0)
    return rel


def compute_value_map(*, occ: OccupancyMap | None, X_WB: RigidTransform, frontiers: list, g_obs: Gaussians | None,
                      history_xy: np.ndarray, rel_by_label: np.ndarray, params: ValueMapParams,
                      direction_hint: np.ndarray | None = None, imagined: ImaginedFuture | None = None,
                      now: float = 0.0) -> ValueMapOutput:
    """m̄ over P_t. With a valid, recent ``imagined`` future (FAVM variants), P_t also holds the
    imagined navigable lattice points (value_map.imagined_candidates)."""
    robot_xy, yaw = pose2_from_X_WB(X_WB)
    if occ is None or occ.cells.size == 0:
        return ValueMapOutput(robot_xy=robot_xy, robot_yaw=yaw, reason="no map yet")
    if not (np.all(np.isfinite(robot_xy)) and math.isfinite(yaw)):
        return ValueMapOutput(occupancy=occ, robot_xy=robot_xy, robot_yaw=yaw, reason="non-finite pose")
    trav = traversable_mask(occ, params.robot_radius, visited_xy=history_xy)
    reach_passage = None
    if params.passage_radius is not None and params.passage_radius < params.robot_radius:
        # Connected through passages, standing where the robot can turn.
        reach_passage = reachable_mask(traversable_mask(occ, params.passage_radius, visited_xy=history_xy), occ,
                                       robot_xy)
        reach = reach_passage & trav
    else:
        reach = reachable_mask(trav, occ, robot_xy)
    f_xy = np.array([f.anchor_xy for f in frontiers], float).reshape(-1, 2)
    f_size = np.array([f.size for f in frontiers], float)
    if len(f_xy) and len(history_xy):
        # A frontier on the robot's own footprint (the camera never sees under itself) is no
        # frontier: that ground has been stood on.
        d = np.sqrt(((f_xy[:, None, :] - np.asarray(history_xy)[None, :, :]) ** 2).sum(-1)).min(1)
        keep = d > params.robot_radius + 0.1
        f_xy, f_size = f_xy[keep], f_size[keep]
    cand = make_candidates(occ, reach, robot_xy, f_xy, params)
    if (params.imagined_candidates and imagined is not None and imagined.valid
            and now - imagined.created_time <= params.imagined_max_age_s):
        g = imagined.gaussians
        extra = imagined_candidates(occ, reach, robot_xy, g.means, g.labels, g.confidences, params,
                                    hazard_categories=(categories.PIT, categories.CLUTTER))
        cand = with_imagined(cand, extra, robot_xy)
    if params.distance == "geodesic" and len(cand.xy):
        cand = dataclasses.replace(cand, distance=geodesic_distances(
            reach if reach_passage is None else reach_passage, occ, robot_xy, cand.xy, params.imagined_link_radius))
    if g_obs is not None and len(g_obs):
        lm_xy, lm_w, _ = bin_landmarks(g_obs.means[:, :2], g_obs.labels, rel_by_label, params.landmark_cell)
    else:
        lm_xy, lm_w = np.zeros((0, 2)), np.zeros(0)
    vm = observation_value_map(candidates=cand, robot_xy=robot_xy, robot_yaw=yaw, frontier_xy=f_xy,
                               frontier_size=f_size, landmark_xy=lm_xy, landmark_w=lm_w,
                               history_xy=thin_history(history_xy, params.history_stride),
                               direction_hint=direction_hint, params=params)
    return ValueMapOutput(value_map=vm, reachable=reach, reachable_passage=reach_passage, occupancy=occ,
                          robot_xy=robot_xy, robot_yaw=yaw, reason="ok" if len(cand.xy) else "no candidates")


@dataclasses.dataclass(kw_only=True)
class History:
    xy: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 2)))  # thinned base positions
    last_time: float = -1.0


class ObservationValueMapSystem(LeafSystem):
    """m̄ over the candidates P_t (paper Appendix D), once per decision.

    Input ports: X_WB (RigidTransform), occupancy (OccupancyMap), frontiers (list[Frontier]),
      gaussians_obs (Gaussians), imagined_future (ImaginedFuture; optional: unconnected in the
      observation-only variants, connected = imagined candidates join P_t)
    Output ports: value_map (ValueMapOutput; reads the state)
    State: the thinned trajectory history (for m_traj), appended at `history_period` (offset 0);
      the value map of the latest decision, computed at `period` + `offset_s` (module docstring).
    """

    def __init__(self, params: ValueMapParams, rel_by_label: np.ndarray, history_period: float = 0.5,
                 max_history: int = 4000, *, period: float | None = None, offset_s: float = 0.00025):
        super().__init__()
        self._params = params
        self._rel = np.asarray(rel_by_label, float)
        self._max_history = max_history
        self._X_WB = self.DeclareAbstractInputPort("X_WB", AbstractValue.Make(RigidTransform()))
        self._occ = self.DeclareAbstractInputPort("occupancy", AbstractValue.Make(OccupancyMap()))
        self._frontiers = self.DeclareAbstractInputPort("frontiers", AbstractValue.Make([]))
        self._g_obs = self.DeclareAbstractInputPort("gaussians_obs", AbstractValue.Make(Gaussians()))
        # Optional (FAVM variants): imagined navigable floor adds candidates to P_t.
        self._future = self.DeclareAbstractInputPort("imagined_future", AbstractValue.Make(ImaginedFuture()))
        self._history = self.DeclareAbstractState(AbstractValue.Make(History()))
        self._vm = self.DeclareAbstractState(AbstractValue.Make(DecisionResult(ValueMapOutput())))
        self.DeclarePeriodicUnrestrictedUpdateEvent(history_period, 0.0, self._update_history)
        self.DeclarePeriodicUnrestrictedUpdateEvent(history_period if period is None else period, offset_s,
                                                    self._update_value_map)
        self.DeclareAbstractOutputPort("value_map", lambda: AbstractValue.Make(ValueMapOutput()),
                                       lambda c, o: o.set_value(c.get_abstract_state(int(self._vm)).get_value().value),
                                       prerequisites_of_calc={self.abstract_state_ticket(self._vm)})

    def _update_history(self, context: Context, state: State) -> None:
        h = context.get_abstract_state(int(self._history)).get_value()
        xy, _ = pose2_from_X_WB(self._X_WB.Eval(context))
        if not np.all(np.isfinite(xy)):
            return
        pts = np.vstack([h.xy, xy[None]])
        pts = thin_history(pts, self._params.history_stride)[-self._max_history:]
        state.get_mutable_abstract_state(int(self._history)).set_value(History(xy=pts, last_time=context.get_time()))

    def _update_value_map(self, context: Context, state: State) -> None:
        h = context.get_abstract_state(int(self._history)).get_value()
        occ = self._occ.Eval(context)
        future = self._future.Eval(context) if self._future.HasValue(context) else None
        now = context.get_time()
        out = compute_value_map(occ=occ, X_WB=self._X_WB.Eval(context), frontiers=self._frontiers.Eval(context),
                                g_obs=self._g_obs.Eval(context), history_xy=h.xy, rel_by_label=self._rel,
                                params=self._params, imagined=future, now=now)
        out.time = now
        state.get_mutable_abstract_state(int(self._vm)).set_value(DecisionResult(out))


# ---------------------------------------------------------------------------------------------
# FAVM.

@dataclasses.dataclass(kw_only=True)
class FavmOutput:
    result: FavmResult | None = None  # None: no valid future (or too old)
    age_s: float = math.inf
    reason: str = "no future"  # human-readable, may carry details (the age, the error)
    fault: str = ""  # FAVM_FAULTS kind when the future could not be used; "" otherwise
    is_oracle: bool = False


# Fault kinds of the FAVM stage: one result-line key per kind ("favm.<kind>"), counted per decision;
# the details (an age, an error message) stay in FavmOutput.reason.
FAVM_FAULTS = ("future_too_old", "rejected")


def count_favm_fault(faults: dict, favm: "FavmOutput | None") -> dict:
    """``faults`` with the decision's FAVM fault (if any) counted under its kind."""
    if favm is None or not favm.fault:
        return faults
    return dict(faults, **{favm.fault: faults.get(favm.fault, 0) + 1})


@dataclasses.dataclass(kw_only=True)
class FavmSystemParams:
    favm: FavmParams = dataclasses.field(default_factory=FavmParams)
    max_age_s: float = 30.0  # s, a future older than this is not used (the paper: "most recent valid FAVM")
    use_S: bool = True  # ablation switches (paper Table 2: w/o S, w/o E, w/o R)
    use_E: bool = True
    use_R: bool = True
    per_trajectory: bool = False  # compute C^(v) for visualisation


class FavmSystem(LeafSystem):
    """m_FA over the shared candidates from G_fuse = G_obs ∪ G_img (paper Appendix D), once per
    decision, after the value map (module docstring).

    Input ports: value_map (ValueMapOutput), imagined_future (ImaginedFuture),
      gaussians_obs (Gaussians)
    Output ports: favm (FavmOutput; reads the state)
    State: the FAVM of the latest decision, computed at `period` + `offset_s`.
    """

    def __init__(self, params: FavmSystemParams, target_id: int, *, period: float = 0.5, offset_s: float = 0.0005):
        super().__init__()
        self._params = params
        self._target = target_id
        self._vm = self.DeclareAbstractInputPort("value_map", AbstractValue.Make(ValueMapOutput()))
        self._future = self.DeclareAbstractInputPort("imagined_future", AbstractValue.Make(ImaginedFuture()))
        self._g_obs = self.DeclareAbstractInputPort("gaussians_obs", AbstractValue.Make(Gaussians()))
        self._favm = self.DeclareAbstractState(AbstractValue.Make(DecisionResult(FavmOutput())))
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, offset_s, self._update)
        self.DeclareAbstractOutputPort("favm", lambda: AbstractValue.Make(FavmOutput()),
                                       lambda c, o: o.set_value(c.get_abstract_state(int(self._favm)).get_value().value),
                                       prerequisites_of_calc={self.abstract_state_ticket(self._favm)})

    def _update(self, context: Context, state: State) -> None:
        out = favm_for_decision(self._vm.Eval(context), self._future.Eval(context), self._g_obs.Eval(context),
                                self._target, context.get_time(), self._params)
        state.get_mutable_abstract_state(int(self._favm)).set_value(DecisionResult(out))


def favm_for_decision(vm: ValueMapOutput, future: ImaginedFuture, g_obs: Gaussians, target_id: int, now: float,
                      params: FavmSystemParams) -> FavmOutput:
    if vm.value_map is None or len(vm.value_map.candidates.xy) == 0:
        return FavmOutput(reason="no candidates")
    if not future.valid:
        return FavmOutput(reason="no valid future")
    age = now - future.created_time
    if age > params.max_age_s:
        return FavmOutput(age_s=age, reason=f"future too old ({age:.1f} s)", fault="future_too_old",
                          is_oracle=future.is_oracle)
    obs = FusedPrimitives.from_gaussians(g_obs) if g_obs is not None and len(g_obs) else None
    img = FusedPrimitives.from_gaussians(future.gaussians)
    prims = img if obs is None else FusedPrimitives(
        means=np.concatenate([obs.means, img.means]), labels=np.concatenate([obs.labels, img.labels]),
        confidences=np.concatenate([obs.confidences, img.confidences]),
        source=np.concatenate([obs.source, img.source]), traj_id=np.concatenate([obs.traj_id, img.traj_id]))
    try:
        res = compute_favm(vm.value_map.candidates.xy, vm.robot_xy, prims, target_id, vm.occupancy, params.favm,
                           use_S=params.use_S, use_E=params.use_E, use_R=params.use_R,
                           per_trajectory=params.per_trajectory)
    except ValueError as e:
        return FavmOutput(age_s=age, reason=f"rejected: {e}", fault="rejected", is_oracle=future.is_oracle)
    return FavmOutput(result=res, age_s=age, reason="ok", is_oracle=future.is_oracle)


# ---------------------------------------------------------------------------------------------
# Waypoint selector.

@dataclasses.dataclass(kw_only=True)
class NavigatorParams:
    policy: str = "value_map"  # value_map (the paper) | frontier (Yamauchi baseline) | random (floor)
    decision_period: float = 0.5  # s, one decision = one step (DESIGN.md §6)
    # s after each tick of the decision clock: the mapper, the history and AsyncImagination update
    # at the tick itself (offset 0) and Drake runs simultaneous events on the state from before all
    # of them, so the selector decides just after them and sees that tick's map, a hold raised by a
    # trigger at that tick, and a future published at it (BUILD_NOTES "Event order").
    decision_offset_s: float = 0.001
    # s after the tick: the value map, then the FAVM, store the decision's results before the
    # selector reads them (module docstring; 0 < value_map_offset_s < favm_offset_s < decision_offset_s)
    value_map_offset_s: float = 0.00025
    favm_offset_s: float = 0.0005
    selector: SelectorParams = dataclasses.field(default_factory=SelectorParams)
    random_seed: int = 0  # seed of the `random` policy
    random_hold_decisions: int = 10  # the random policy keeps a waypoint this many decisions
    # The random policy is a goal-blind sanity floor (like ObjectNav's random agents): it ignores
    # detections and issues STOP with this probability per decision (expected after 100 steps).
    random_stop_probability: float = 0.01
    initial_spin_decisions: int = 14  # decisions spent turning in place at the start (look around)
    spin_rate: float = 0.9  # rad/s of the look-around turn (≤ the Go2's |ωz| limit)
    recovery_spin_after: int = 4  # consecutive decisions without candidates before turning in place
    # m: candidates this close to an exploration waypoint already reached are not chosen again (a
    # frontier that does not clear when reached, e.g. under furniture, must not trap the robot)
    reached_exclusion_radius: float = 0.75
    max_reached_goals: int = 64
    # An exploration waypoint given up for another before it was reached this many times (within
    # reached_exclusion_radius) is not chosen again: two waypoints whose values flip as the robot
    # moves between them (issue 14, calibration occlusion:5004: 250 steps of ping-pong between two
    # frontiers 2.9 m apart) are a loop no progress monitor sees (the robot moves all the time).
    max_goal_abandons: int = 2
    # A base displacement between two decisions larger than this is a localisation fault (the Go2
    # moves ≤ 0.25 m per 0.5 s step): the decision is skipped (goal held, no STOP) and counted.
    pose_jump_threshold: float = 1.0  # m
    stop_confirm_decisions: int = 2  # STOP only after this many consecutive decisions agree
    # Exploration waypoints of the value_map policy: "all" of P_t (the reachable lattice, frontier
    # centroids, imagined floor) or "frontiers" (frontier centroids and imagined candidates only,
    # as in VLFM-style value maps; the lattice serves only when none is left).
    explore_candidates: str = "frontiers"
    # Glimpses (issue 14, calibration occlusion 5100-5199: 3 of 16 failures saw the target in one
    # frame only, never verified, and explored elsewhere for 150 steps): a target track not yet
    # verified (systems.perception.detections: seen in < detection_min_frames frames) is a goal to
    # look at again — approached like a verified target, never a STOP; within
    # glimpse_look_distance the robot turns in place to look (where the box can turn). Given up
    # after glimpse_give_up_decisions decisions without a verification; a track whose centroid
    # lies within glimpse_reject_radius of a given-up glimpse is ignored. Every policy but random.
    verify_glimpses: bool = True
    glimpse_look_distance: float = 1.2  # m, nearest glimpse point this close: turn to look
    glimpse_give_up_decisions: int = 30  # decisions (15 s) chasing one glimpse before it is rejected
    glimpse_reject_radius: float = 0.75  # m
    max_rejected_glimpses: int = 16
    # The progress monitor (issue 14): blacklists goals that are not approached and runs a
    # recovery (turn, back off) when the robot is stuck; serves every policy.
    progress: ProgressParams = dataclasses.field(default_factory=ProgressParams)
    # Arrival look (issue 14, calibration occlusion 5100-5199): on reaching an exploration
    # waypoint, turn in place towards the unknown side of the frontiers nearby when it lies outside
    # the camera's view (systems/decision/look.py). Every policy but random.
    look: LookParams = dataclasses.field(default_factory=LookParams)
    # Re-admission of excluded frontiers (issue 14, calibration occlusion 5100-5199: every one of
    # the 20 `wander_never_seen` timeouts of both policies spent 65-219 decisions with frontiers
    # left on the map but all of them excluded -- reached without clearing, abandoned twice or
    # blacklisted -- and chose among lattice points instead). For the policies named here, when
    # frontiers (or imagined candidates) remain and all are excluded, they are candidates again:
    # those excluded the fewest times first (reached + abandoned + blacklisted hits), never the one
    # the robot stands at; the one chosen is held until it is reached or blacklisted, and on arrival
    # the robot turns towards its unknown side (look_turn, whatever look.enabled says: readmit_look).
    # Frontier only (BUILD_NOTES "Version 12"): its lattice fallback is the argmax of all-zero
    # values, i.e. an arbitrary point (re-admission: 9 wins / 3 losses on 200 calibration
    # episodes), while the value map's lattice values (revisit term, landmarks, heading) make a
    # coverage walk that re-admission loses to (3 / 8).
    readmit_policies: tuple = ("frontier",)
    readmit_look: bool = True
    # Make room (issue 17, calibration with the collision monitor's obstacle layer): a turn in place
    # the navigator wants (the initial look-around, a recovery turn) where the box cannot turn is
    # not dropped: the robot first walks to the planner's room_xy (where it can) for at most
    # make_room_decisions decisions, then turns. Off by default (runs as before); on with the
    # obstacle layer (diagrams.navigator), whose near-field points make turn_clear honest.
    make_room: bool = False
    make_room_decisions: int = 8


@dataclasses.dataclass(kw_only=True)
class NavigatorState:
    selector: SelectorState = dataclasses.field(default_factory=SelectorState)
    last_decision: Decision | None = None
    last_value_map: ValueMapOutput | None = None
    last_favm: FavmOutput | None = None
    decision_count: int = 0
    spin_remaining: int = 0
    make_room_left: int = 0  # decisions left to walk to the planner's room_xy before a wanted turn
    make_rooms: int = 0  # make-room walks started (NavigatorParams.make_room)
    no_candidate_streak: int = 0
    stop: bool = False
    first_target_sighting_step: int = -1
    random_goal: np.ndarray | None = None
    random_goal_age: int = 0
    favm_faults: dict = dataclasses.field(default_factory=dict)
    last_robot_xy: np.ndarray | None = None
    pose_faults: int = 0
    stop_votes: int = 0
    last_goal: NavigationGoal | None = None
    hold_decisions: int = 0  # decisions spent waiting for imagination (wait mode)
    reached_goals: tuple = ()  # exploration waypoints reached so far (bounded); not chosen again
    abandoned_goals: tuple = ()  # exploration waypoints given up before they were reached (bounded)
    first_target_sighting_time: float = -1.0  # s of sim time the target was first verified
    progress: ProgressState = dataclasses.field(default_factory=ProgressState)
    glimpse_xy: tuple | None = None  # centroid (x, y) of the glimpse being chased, if any
    glimpse_decisions: int = 0  # decisions spent on it so far
    rejected_glimpses: tuple = ()  # centroids of glimpses given up (bounded)
    glimpse_decisions_total: int = 0  # decisions spent chasing glimpses (counted in the status)
    look_remaining: int = 0  # decisions left of the arrival look (systems.decision.look)
    look_sign: float = 1.0  # its turn direction (+1 counter-clockwise)
    looks: int = 0  # arrival looks started (counted in the status)
    readmit_xy: tuple | None = None  # the re-admitted frontier being held (readmit_frontiers)
    readmissions: int = 0  # decisions that chose among re-admitted frontiers (counted in the status)

    def __deepcopy__(self, memo):
        # Drake clones abstract state on every update. navigator_step is functional
        # (dataclasses.replace, then top-level assignments only; nested values are never
        # mutated in place), so a shallow copy is a faithful clone, and it does not copy the
        # last value map / FAVM arrays each time.
        return copy.copy(self)


@dataclasses.dataclass(kw_only=True)
class NavigatorStatus:
    stop: bool = False
    decisions: int = 0
    spinning: bool = False
    goal_kind: str = "none"
    reason: str = ""
    waypoint_changes: int = 0
    favm_decisions: int = 0
    first_target_sighting_step: int = -1
    first_target_sighting_time: float = -1.0
    no_candidate_decisions: int = 0
    favm_faults: dict = dataclasses.field(default_factory=dict)
    pose_faults: int = 0
    hold_decisions: int = 0  # decisions the robot held still waiting for imagination (wait mode)
    held_time_s: float = 0.0  # hold_decisions x the decision period: the time actually held
    # Progress monitor counts: goals blacklisted, recoveries run, dwelling detections.
    blacklisted: int = 0
    recoveries: int = 0
    dwells: int = 0
    glimpse_decisions: int = 0  # decisions spent chasing an unverified target glimpse
    glimpses_rejected: int = 0  # glimpses given up without a verification
    looks: int = 0  # arrival looks (turns towards a reached frontier's unknown side)
    make_rooms: int = 0  # walks to where the box can turn before a wanted turn (NavigatorParams.make_room)
    readmissions: int = 0  # decisions among re-admitted excluded frontiers (readmit_frontiers)


def readmitted_frontiers(cand_xy: np.ndarray, revealing: np.ndarray, robot_xy, *, reached_xy, abandoned_xy,
                         blacklist_xy, radius: float, blacklist_radius: float, held_xy=None,
                         held_radius: float = 0.5) -> np.ndarray:
    """(P,) bool: the re-admitted candidates when every revealing candidate is excluded. Revealing
    candidates farther than ``radius`` from the robot, excluded the fewest times (hits: reached and
    abandoned waypoints within ``radius``, blacklisted explore goals within ``blacklist_radius``);
    only the revealing candidate nearest ``held_xy`` when one lies within ``held_radius`` of it (the
    re-admitted frontier being held). All False when none qualifies."""
    cand_xy = np.asarray(cand_xy, float).reshape(-1, 2)
    ok = np.asarray(revealing, bool) & (np.linalg.norm(cand_xy - np.asarray(robot_xy, float), axis=1) > radius)
    if not ok.any():
        return ok
    if held_xy is not None:
        d = np.where(ok, np.linalg.norm(cand_xy - np.asarray(held_xy, float), axis=1), np.inf)
        j = int(np.argmin(d))
        if d[j] <= held_radius:
            out = np.zeros(len(cand_xy), bool)
            out[j] = True
            return out
    hits = np.zeros(len(cand_xy), int)
    for pts, r in ((reached_xy, radius), (abandoned_xy, radius), (blacklist_xy, blacklist_radius)):
        pts = np.asarray(pts, float).reshape(-1, 2)
        if len(pts):
            hits += (np.sqrt(((cand_xy[:, None, :] - pts[None, :, :]) ** 2).sum(-1)) <= r).sum(1)
    return ok & (hits == hits[ok].min())


def glimpse_points(detections, rejected=(), reject_radius: float = 0.75) -> np.ndarray | None:
    """(M, 2) xy of the most recently seen unverified target track whose centroid is not within
    ``reject_radius`` of a rejected glimpse, or None."""
    rej = np.asarray(rejected, float).reshape(-1, 2)
    best = None
    for d in detections or []:
        if getattr(d, "verified", False) or not len(d.points):
            continue
        c = np.asarray(d.centroid, float)[:2]
        if not np.all(np.isfinite(c)) or (len(rej) and float(np.min(np.linalg.norm(rej - c, axis=1))) <= reject_radius):
            continue
        if best is None or d.last_seen > best.last_seen:
            best = d
    return None if best is None else np.asarray(best.points, float)[:, :2]


def verified_target_points(detections) -> np.ndarray | None:
    pts = [np.asarray(d.points)[:, :2] for d in (detections or []) if getattr(d, "verified", False) and len(d.points)]
    return np.concatenate(pts) if pts else None


def _frontier_choice(vm: ValueMapOutput, excluded: np.ndarray | None = None) -> int:
    """Yamauchi: the nearest frontier (straight-line distance among reachable frontier candidates)."""
    c = vm.value_map.candidates
    ok = c.is_frontier if excluded is None else (c.is_frontier & ~excluded)
    idx = np.flatnonzero(ok)
    if len(idx) == 0:
        return -1
    return int(idx[np.argmin(c.distance[idx])])


def navigator_step(st: NavigatorState, *, vm: ValueMapOutput, favm: FavmOutput | None, detections,
                   params: NavigatorParams, time: float, hold: bool = False,
                   planner: PlannerStatus | None = None) -> tuple[NavigatorState, NavigationGoal, bool]:
    """One decision. Returns (new state, goal for the planner, spin-in-place flag).

    With `hold` (waiting for fresh future evidence, the paper's simulation protocol) the robot
    decelerates and waits; the decision is taken once the evidence is in. ``planner``: the local
    planner's latest status (the progress monitor reads it; None = not connected)."""
    if hold and not st.stop:
        st = dataclasses.replace(st, hold_decisions=st.hold_decisions + 1)
        return st, NavigationGoal(xy=None, stop=False, timestamp=time), False
    st = dataclasses.replace(st, decision_count=st.decision_count + 1, last_value_map=vm, last_favm=favm)
    if st.decision_count == 1:
        st.spin_remaining = params.initial_spin_decisions
        st.make_room_left = params.make_room_decisions
    targets = verified_target_points(detections)
    if params.policy == "random":
        rng_stop = np.random.default_rng([params.random_seed, st.decision_count, 7])
        if rng_stop.random() < params.random_stop_probability:
            st.stop = True
            return st, NavigationGoal(xy=None, stop=True, timestamp=time), False
    if targets is not None and st.first_target_sighting_step < 0:
        st.first_target_sighting_step = st.decision_count
        st.first_target_sighting_time = time
    if st.stop:
        return st, NavigationGoal(xy=None, stop=True, timestamp=time), False
    # Localisation sanity: a jump or a non-finite pose skips the decision (goal held).
    xy = vm.robot_xy
    if not np.all(np.isfinite(xy)) or (st.last_robot_xy is not None and
                                       np.linalg.norm(xy - st.last_robot_xy) > params.pose_jump_threshold):
        st.pose_faults += 1
        st.stop_votes = 0
        if np.all(np.isfinite(xy)):
            st.last_robot_xy = xy.copy()
        held = st.last_goal or NavigationGoal(xy=None, stop=False, timestamp=time)
        return st, dataclasses.replace(held, stop=False), False
    st.last_robot_xy = xy.copy()
    # Turns in place bypass the planner's safety filter: only where the box can turn (the planner
    # passes gaps lengthwise that it cannot turn in).
    turn_ok = planner is None or bool(getattr(planner, "turn_clear", True))
    if st.spin_remaining > 0 and targets is None and turn_ok:
        st.spin_remaining -= 1
        st.make_room_left = params.make_room_decisions
        return st, NavigationGoal(xy=None, stop=False, timestamp=time), True
    room = getattr(planner, "room_xy", None) if planner is not None else None
    if st.spin_remaining > 0 and targets is None and params.make_room and room is not None and st.make_room_left > 0:
        st.make_room_left -= 1
        st.make_rooms += int(st.make_room_left == params.make_room_decisions - 1)
        if st.last_goal is None or st.last_goal.xy is None or st.selector.goal_kind != "recovery" \
                or np.linalg.norm(np.asarray(st.last_goal.xy) - np.asarray(room)) > params.selector.reach_radius:
            st.last_goal = NavigationGoal(xy=np.asarray(room, float), stop=False, timestamp=time)
        st.selector = dataclasses.replace(st.selector, goal_kind="recovery", goal_xy=np.asarray(st.last_goal.xy))
        return st, st.last_goal, False
    st.spin_remaining = 0
    if st.look_remaining > 0 and targets is None and turn_ok:
        st.look_remaining -= 1
        st.last_goal = NavigationGoal(xy=None, stop=False, timestamp=time)
        return st, st.last_goal, st.look_sign
    st.look_remaining = 0
    # Progress monitor: blacklist a goal that is not approached; turn / back off when stuck.
    prev_goal = st.last_goal.xy if st.last_goal is not None and not st.last_goal.stop else None
    st.progress, verdict = update_progress(
        st.progress, robot_xy=xy, goal_xy=prev_goal, goal_kind=st.selector.goal_kind,
        planner_status=planner.status if planner is not None else "",
        stopped=st.stop_votes > 0 or params.policy == "random",
        can_turn=turn_ok and (planner is None or planner.detail not in ("start_blocked", "start_snapped")),
        params=params.progress)
    if verdict.spin:
        st.last_goal = NavigationGoal(xy=None, stop=False, timestamp=time)
        st.selector = dataclasses.replace(st.selector, goal_kind="recovery", goal_xy=None)
        return st, st.last_goal, True
    if verdict.backoff_xy is not None:
        st.last_goal = NavigationGoal(xy=verdict.backoff_xy.copy(), stop=False, timestamp=time)
        st.selector = dataclasses.replace(st.selector, goal_kind="recovery", goal_xy=verdict.backoff_xy.copy())
        return st, st.last_goal, False
    if vm.value_map is None:
        return st, NavigationGoal(xy=None, stop=False, timestamp=time), False
    cand = vm.value_map.candidates
    m_bar = vm.value_map.m_bar
    m_fa = None
    # Remember exploration waypoints once reached; they are excluded from later choices.
    prev = st.selector
    if prev.goal_kind == "explore" and prev.goal_xy is not None and \
            np.linalg.norm(prev.goal_xy - vm.robot_xy) <= params.selector.reach_radius:
        st.reached_goals = (st.reached_goals + (tuple(float(v) for v in prev.goal_xy),))[-params.max_reached_goals:]
        looks = targets is None and turn_ok and params.policy != "random"
        look_params = params.look
        if st.readmit_xy is not None and np.linalg.norm(prev.goal_xy - np.asarray(st.readmit_xy)) <= \
                params.selector.match_radius:
            st.readmit_xy = None  # the held re-admitted frontier is reached
            if params.readmit_look:
                look_params = dataclasses.replace(look_params, enabled=True)
        dyaw = look_turn(vm.occupancy, vm.robot_xy, vm.robot_yaw, look_params) if looks else 0.0
        if dyaw != 0.0:
            # Turn towards the unknown side of the frontier just reached (this decision and
            # look_remaining more), then decide again from what the camera saw.
            n = max(1, round(abs(dyaw) / (params.spin_rate * params.decision_period)))
            st.look_remaining, st.look_sign, st.looks = n - 1, math.copysign(1.0, dyaw), st.looks + 1
            st.last_goal = NavigationGoal(xy=None, stop=False, timestamp=time)
            st.selector = dataclasses.replace(st.selector, goal_kind="look", goal_xy=None)
            return st, st.last_goal, st.look_sign
    excluded = np.zeros(len(cand.xy), bool)
    if st.reached_goals and len(cand.xy):
        rg = np.asarray(st.reached_goals, float)
        d = np.sqrt(((cand.xy[:, None, :] - rg[None, :, :]) ** 2).sum(-1)).min(1)
        excluded = d <= params.reached_exclusion_radius
    if len(st.abandoned_goals) >= params.max_goal_abandons and len(cand.xy):
        ag = np.asarray(st.abandoned_goals, float)
        n_ab = (np.sqrt(((cand.xy[:, None, :] - ag[None, :, :]) ** 2).sum(-1)) <= params.reached_exclusion_radius).sum(1)
        excluded |= n_ab >= params.max_goal_abandons
    if st.progress.blacklist and len(cand.xy):
        excluded |= blacklist_mask(st.progress, cand.xy, "explore", params.progress.blacklist_radius)
    revealing = cand.is_frontier | cand.imagined_mask() if len(cand.xy) else np.zeros(0, bool)
    readmit = None
    if params.policy in params.readmit_policies and params.policy != "random" and revealing.any() and \
            not (revealing & ~excluded).any():
        bl = [e.xy for e in st.progress.blacklist if e.kind == "explore"]
        readmit = readmitted_frontiers(cand.xy, revealing, vm.robot_xy, reached_xy=st.reached_goals,
                                       abandoned_xy=st.abandoned_goals, blacklist_xy=bl,
                                       radius=params.reached_exclusion_radius,
                                       blacklist_radius=params.progress.blacklist_radius, held_xy=st.readmit_xy,
                                       held_radius=params.selector.match_radius)
        if readmit.any():
            excluded = ~readmit
            st.readmissions += 1
        else:
            readmit = None
    if readmit is None:
        st.readmit_xy = None
    if excluded.all():
        excluded[:] = False  # nothing left: allow revisits rather than stand still
    if params.policy == "value_map" and params.explore_candidates == "frontiers" and len(cand.xy):
        # Waypoints that can reveal something: frontiers and imagined floor behind occluders.
        if (revealing & ~excluded).any():
            excluded = excluded | ~revealing
    if favm is not None and favm.result is not None and params.policy == "value_map":
        m_fa = favm.result.terms.m_fa
    if params.policy == "frontier" and len(cand.xy):
        j = _frontier_choice(vm, excluded)
        m_bar = np.zeros(len(cand.xy))
        if j >= 0:
            m_bar[j] = 1.0
    if params.policy == "random" and len(cand.xy):
        rng = np.random.default_rng([params.random_seed, st.decision_count])
        if st.random_goal is None or st.random_goal_age >= params.random_hold_decisions or \
                np.linalg.norm(st.random_goal - vm.robot_xy) < params.selector.reach_radius:
            st.random_goal = cand.xy[rng.integers(len(cand.xy))].copy()
            st.random_goal_age = 0
        st.random_goal_age += 1
        m_bar = -np.linalg.norm(cand.xy - st.random_goal, axis=1)
        excluded[:] = False  # the random floor does not remember where it has been
    if excluded.any():
        m_bar = np.where(excluded, -1.0, m_bar)
        if m_fa is not None:
            m_fa = np.where(excluded, -1.0, m_fa)
    glimpse = None
    if targets is None and params.verify_glimpses and params.policy != "random":
        glimpse = glimpse_points(detections, st.rejected_glimpses, params.glimpse_reject_radius)
    if glimpse is None:
        st.glimpse_xy, st.glimpse_decisions = None, 0
    else:
        c = glimpse.mean(0)
        if st.glimpse_xy is None or np.linalg.norm(c - np.asarray(st.glimpse_xy)) > params.glimpse_reject_radius:
            st.glimpse_xy, st.glimpse_decisions = (float(c[0]), float(c[1])), 0
        st.glimpse_decisions += 1
        st.glimpse_decisions_total += 1
        if st.glimpse_decisions > params.glimpse_give_up_decisions:
            st.rejected_glimpses = (st.rejected_glimpses + (st.glimpse_xy,))[-params.max_rejected_glimpses:]
            st.glimpse_xy, st.glimpse_decisions, glimpse = None, 0, None
        elif float(np.min(np.linalg.norm(glimpse - vm.robot_xy, axis=1))) <= params.glimpse_look_distance and turn_ok:
            # Close to it: turn in place until the camera sees it again (or the chase is given up).
            st.last_goal = NavigationGoal(xy=None, stop=False, timestamp=time)
            st.selector = dataclasses.replace(st.selector, goal_kind="glimpse", goal_xy=None)
            return st, st.last_goal, True
    target_bl = [e.xy for e in st.progress.blacklist if e.kind in ("target", "closest")]
    sel_state, decision = select_waypoint(st.selector, candidates_xy=cand.xy, m_bar=m_bar, m_fa=m_fa,
                                          robot_xy=vm.robot_xy,
                                          target_points_xy=(None if params.policy == "random" else
                                                            targets if targets is not None else glimpse),
                                          stop_allowed=targets is not None,
                                          evidence="verified" if targets is not None else "glimpsed",
                                          reachable=vm.reachable,
                                          target_reachable=(vm.reachable_passage if params.selector.target_in_passages
                                                            else None),
                                          occ=vm.occupancy, params=params.selector, excluded=excluded,
                                          target_excluded_xy=np.asarray(target_bl, float).reshape(-1, 2),
                                          closest_exhausted=any(e.kind == "closest" for e in st.progress.blacklist),
                                          is_frontier=cand.is_frontier, stop_pending=st.stop_votes > 0,
                                          commit=(params.policy == "value_map" and not
                                                  (m_fa is not None and favm.age_s <= params.decision_period)))
    if (prev.goal_kind == "explore" and prev.goal_xy is not None
            and np.linalg.norm(prev.goal_xy - vm.robot_xy) > params.selector.reach_radius
            and sel_state.goal_kind == "explore" and sel_state.goal_xy is not None
            and np.linalg.norm(sel_state.goal_xy - prev.goal_xy) > params.selector.match_radius):
        st.abandoned_goals = (st.abandoned_goals + (tuple(float(v) for v in prev.goal_xy),))[-params.max_reached_goals:]
    if readmit is not None and sel_state.goal_kind == "explore" and sel_state.goal_xy is not None:
        st.readmit_xy = (float(sel_state.goal_xy[0]), float(sel_state.goal_xy[1]))
    st.selector = sel_state
    st.last_decision = decision
    if decision.stop:
        st.stop_votes += 1
        if st.stop_votes < params.stop_confirm_decisions:
            # Not yet confirmed: hold position (goal = here) and decide again next step.
            goal = NavigationGoal(xy=vm.robot_xy.copy(), stop=False, timestamp=time)
            st.last_goal = goal
            return st, goal, False
        st.stop = True
    else:
        st.stop_votes = 0
    if decision.reason == "no candidates":
        st.no_candidate_streak += 1
        if st.no_candidate_streak >= params.recovery_spin_after:
            st.no_candidate_streak = 0
            st.spin_remaining = params.initial_spin_decisions // 2
            st.make_room_left = params.make_room_decisions
    else:
        st.no_candidate_streak = 0
    goal = NavigationGoal(xy=decision.goal_xy, stop=st.stop, timestamp=time,
                          tight=decision.goal_kind in params.selector.tight_goal_kinds)
    st.last_goal = goal
    return st, goal, False


def check_event_order(params: NavigatorParams) -> None:
    """Raises ValueError unless value map, FAVM and selector follow the tick in that order within
    one decision period (module docstring)."""
    offs = (params.value_map_offset_s, params.favm_offset_s, params.decision_offset_s)
    if not (0 < offs[0] < offs[1] < offs[2] < params.decision_period):
        raise ValueError("decision event order needs 0 < value_map_offset_s < favm_offset_s < decision_offset_s "
                         f"< decision_period; got {offs} and {params.decision_period}")


class WaypointSelectorSystem(LeafSystem):
    """p* = argmax m_aff with hysteresis and the STOP rule; the navigator's decision clock.

    Input ports: value_map (ValueMapOutput), favm (FavmOutput; optional, unconnected = none),
      detections (list[Detection]), hold (1-vector; optional), planner_status (PlannerStatus;
      optional: the progress monitor reads it)
    Output ports: goal (NavigationGoal), spin_command (3-vector; nonzero only while looking
      around), navigator_status (NavigatorStatus), navigator_state (NavigatorState, for viz)
    """

    def __init__(self, params: NavigatorParams):
        super().__init__()
        if params.policy not in POLICIES:
            raise ValueError(f"unknown policy {params.policy!r}; known: {', '.join(POLICIES)}")
        bad = [p for p in params.readmit_policies if p not in POLICIES]
        if bad:
            raise ValueError(f"unknown policy in readmit_policies: {bad}; known: {', '.join(POLICIES)}")
        check_event_order(params)
        self._params = params
        self._vm = self.DeclareAbstractInputPort("value_map", AbstractValue.Make(ValueMapOutput()))
        self._favm = self.DeclareAbstractInputPort("favm", AbstractValue.Make(FavmOutput()))
        self._det = self.DeclareAbstractInputPort("detections", AbstractValue.Make([]))
        self._hold = self.DeclareVectorInputPort("hold", 1)  # optional: 1 = wait for imagination
        # optional: the local planner's status, read by the progress monitor
        self._planner = self.DeclareAbstractInputPort("planner_status", AbstractValue.Make(PlannerStatus()))
        self._state = self.DeclareAbstractState(AbstractValue.Make(NavigatorState()))
        self._goal = self.DeclareAbstractState(AbstractValue.Make(NavigationGoal()))
        # The turn in place: 0.0 none, +1.0 / -1.0 counter-clockwise / clockwise at spin_rate.
        self._spin = self.DeclareAbstractState(AbstractValue.Make(0.0))
        self.DeclarePeriodicUnrestrictedUpdateEvent(params.decision_period, params.decision_offset_s, self._update)
        self.DeclareAbstractOutputPort("goal", lambda: AbstractValue.Make(NavigationGoal()),
                                       lambda c, o: o.set_value(c.get_abstract_state(int(self._goal)).get_value()),
                                       prerequisites_of_calc={self.abstract_state_ticket(self._goal)})
        self.DeclareVectorOutputPort("spin_command", 3, self._calc_spin,
                                     prerequisites_of_calc={self.abstract_state_ticket(self._spin)})
        self.DeclareAbstractOutputPort("navigator_status", lambda: AbstractValue.Make(NavigatorStatus()),
                                       self._calc_status,
                                       prerequisites_of_calc={self.abstract_state_ticket(self._state)})
        self.DeclareAbstractOutputPort("navigator_state", lambda: AbstractValue.Make(NavigatorState()),
                                       lambda c, o: o.set_value(c.get_abstract_state(int(self._state)).get_value()),
                                       prerequisites_of_calc={self.abstract_state_ticket(self._state)})

    def _update(self, context: Context, state: State) -> None:
        st = context.get_abstract_state(int(self._state)).get_value()
        vm = self._vm.Eval(context)
        favm = self._favm.Eval(context) if self._favm.HasValue(context) else None
        det = self._det.Eval(context)
        hold = self._hold.HasValue(context) and float(self._hold.Eval(context)[0]) > 0.5
        planner = self._planner.Eval(context) if self._planner.HasValue(context) else None
        new, goal, spin = navigator_step(st, vm=vm, favm=favm, detections=det, params=self._params,
                                         time=context.get_time(), hold=hold, planner=planner)
        new.favm_faults = count_favm_fault(new.favm_faults, favm)
        state.get_mutable_abstract_state(int(self._state)).set_value(new)
        state.get_mutable_abstract_state(int(self._goal)).set_value(goal)
        state.get_mutable_abstract_state(int(self._spin)).set_value(float(spin))

    def _calc_spin(self, context: Context, output) -> None:
        spin = context.get_abstract_state(int(self._spin)).get_value()
        output.SetFromVector([0.0, 0.0, self._params.spin_rate * float(spin)])

    def _calc_status(self, context: Context, output: AbstractValue) -> None:
        st = context.get_abstract_state(int(self._state)).get_value()
        d = st.last_decision
        output.set_value(NavigatorStatus(
            stop=st.stop, decisions=st.decision_count, spinning=bool(context.get_abstract_state(int(self._spin)).get_value()),
            goal_kind=st.selector.goal_kind, reason=d.reason if d is not None else "",
            waypoint_changes=st.selector.waypoint_changes, favm_decisions=st.selector.favm_decisions,
            first_target_sighting_step=st.first_target_sighting_step,
            first_target_sighting_time=st.first_target_sighting_time,
            no_candidate_decisions=st.selector.no_candidate_decisions, favm_faults=dict(st.favm_faults),
            pose_faults=st.pose_faults, hold_decisions=st.hold_decisions,
            held_time_s=st.hold_decisions * self._params.decision_period,
            blacklisted=st.progress.blacklisted, recoveries=st.progress.recoveries, dwells=st.progress.dwells,
            glimpse_decisions=st.glimpse_decisions_total, glimpses_rejected=len(st.rejected_glimpses),
            looks=st.looks, readmissions=st.readmissions, make_rooms=st.make_rooms))


class CommandMux(LeafSystem):
    """Passes the planner's command, except while the navigator turns in place to look around.

    Turning in place about the base centre sweeps only the robot's own planning disc, so it needs
    no collision check. Input ports: planner_command, spin_command (3-vectors).
    Output ports: velocity_command.
    """

    def __init__(self):
        super().__init__()
        self._planner = self.DeclareVectorInputPort("planner_command", 3)
        self._spin = self.DeclareVectorInputPort("spin_command", 3)
        self.DeclareVectorOutputPort("velocity_command", 3, self._calc)

    def _calc(self, context: Context, output) -> None:
        spin = self._spin.Eval(context)
        if abs(spin[2]) > 0:
            output.SetFromVector(np.where(np.isfinite(spin), spin, 0.0))
        else:
            output.SetFromVector(self._planner.Eval(context))
