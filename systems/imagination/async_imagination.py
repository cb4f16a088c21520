"""AsyncImagination: triggers the world model, runs it off the control path, publishes the latest
valid fused future (paper Section 3.2 "Execution", Appendix A runtime).

Triggers (each a config value; never while a job is in flight; at most one per min_interval):
  - a dominant forward occluder is detected that is new (its centre is farther than
    `new_occluder_distance` from the one of the last trigger), or
  - recent exploration / semantic progress is low (explored cells gained in the last
    `progress_window_s` below `low_progress_cells`, and no new detection), or
  - the refresh interval since the last trigger is reached.

Execution modes:
  - `sim_time` (reproducible, the default in simulation): the job is computed at the trigger,
    but its result becomes available only after a latency in *simulated* time
    (systems/imagination/latency.py): `modelled` (the default: the backend's own figure per
    trajectory, measured once by scripts/bench.py), `flashworld` (the paper's 3 s per
    trajectory), `fixed` seconds per trajectory, or `measured` (this host's wall time; latency
    studies only, not deterministic). A job whose latency exceeds `deadline_s` is abandoned at
    the deadline (deterministic); a wall-clock guard (`hang_guard_wall_s`) only catches a backend
    that truly hangs. With `wait` the robot holds still until the result is in (the paper's
    simulation protocol; the wait ratio measures it); without, it keeps executing its previous
    waypoint (the real-robot protocol).
  - `threaded` (hardware): a worker thread runs the backend while control continues; a result
    arrives when ready; a job past its deadline is abandoned and counted.

All state is in the Context (abstract state). A backend exception, timeout, NaN or rejected
alignment never stops control: the last valid future stays published (subject to the FAVM's
validity age) and the fault is counted.
"""

import concurrent.futures
import dataclasses
import math
import time

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import Context, LeafSystem, State

from systems.gaussians import SOURCE_IMG, Gaussians, select_gaussians
from systems.imagination.config import ImaginationConfig
from systems.imagination.latency import LATENCY_MODELS, latency_per_trajectory
from systems.imagination.occluder_sampler import CameraTrajectory, SamplerResult, look_at_poses
from systems.imagination.pipeline import imagine_futures
from systems.types import UNKNOWN, ImaginedFuture, OccupancyMap, RgbdFrame

MODES = ("sim_time", "threaded")
SELECTIONS = ("all", "n1", "n5")


@dataclasses.dataclass(kw_only=True)
class AsyncImaginationParams:
    mode: str = "sim_time"  # sim_time | threaded
    latency: str = "modelled"  # sim_time mode: modelled | flashworld | fixed | measured (systems/imagination/latency.py)
    fixed_latency_per_trajectory_s: float = 3.0  # s per trajectory with latency = fixed (FlashWorld N=1)
    wait: bool = True  # hold the robot while a job is in flight (sim protocol); False = keep executing
    update_period: float = 0.5  # s, the trigger clock (one decision)
    trigger_on_occluder: bool = True
    new_occluder_distance: float = 1.5  # m, an occluder this far from every imagined one counts as new
    trigger_on_low_progress: bool = True
    progress_window_s: float = 10.0  # s
    low_progress_cells: int = 400  # explored cells gained within the window below this = low progress
    refresh_interval_s: float = 30.0  # s, trigger anyway after this long
    min_interval_s: float = 10.0  # s from the end of one job to the next trigger
    deadline_s: float = 20.0  # s: a job whose latency (sim_time: modelled, in sim time; threaded: wall) exceeds this is abandoned
    # s of host wall time, sim_time mode: a backend still running after this is deemed hung, abandoned and
    # counted ("backend_hung"); far above any real job, so machine load never changes an outcome
    hang_guard_wall_s: float = 600.0
    trajectory_selection: str = "all"  # all (the sampler's L, R, U) | n1 (single) | n5 (dense: + wider L/R)
    n5_extra_radius: float = 0.75  # m, n5: the two extra orbits are this much wider than d_c
    imagination: ImaginationConfig = dataclasses.field(default_factory=ImaginationConfig)
    seed: int = 0


@dataclasses.dataclass(kw_only=True)
class ImaginationStatus:
    triggers: int = 0
    completed: int = 0
    trigger_reasons: dict = dataclasses.field(default_factory=dict)
    latencies_s: tuple = ()  # per completed trigger (simulated latency in sim_time mode)
    # s a job was in flight with `wait` on (the modelled wait; the robot's actual hold is counted
    # by the waypoint selector in whole decisions, NavigatorStatus.hold_decisions)
    modelled_wait_s: float = 0.0
    faults: dict = dataclasses.field(default_factory=dict)  # kind -> count
    in_flight: bool = False
    waiting: bool = False
    last_reason: str = ""
    futures_accepted: int = 0
    futures_rejected: int = 0
    is_oracle: bool = False
    backend: str = ""


@dataclasses.dataclass(kw_only=True)
class _Job:
    started: float  # sim time of the trigger
    available_at: float  # sim time the result is published (sim_time mode)
    result: object = None  # ImaginationResult (sim_time) or concurrent Future (threaded)
    trajectories: list = dataclasses.field(default_factory=list)
    wall_start: float = 0.0


@dataclasses.dataclass(kw_only=True)
class _State:
    status: ImaginationStatus = dataclasses.field(default_factory=ImaginationStatus)
    job: _Job | None = None
    latest: ImaginedFuture = dataclasses.field(default_factory=ImaginedFuture)
    last_trigger_time: float = -math.inf
    last_done_time: float = -math.inf  # sim time the last job finished (published or abandoned)
    occluders_xy: tuple = ()  # centres of the occluders imagined so far (bounded)
    explored_history: tuple = ()  # ((time, explored cells), ...)
    detections_seen: int = 0


def _bump(d: dict, key: str, n: int = 1) -> dict:
    d = dict(d)
    d[key] = d.get(key, 0) + n
    return d


def widen_trajectory(traj: CameraTrajectory, center_xy: np.ndarray, extra: float, kind: str) -> CameraTrajectory:
    """A lateral orbit pushed `extra` metres farther from the occluder centre, still looking at it."""
    poses = np.array(traj.poses, float, copy=True)
    p = poses[:, :3, 3]
    d = p[:, :2] - center_xy
    n = np.linalg.norm(d, axis=1, keepdims=True)
    p[:, :2] = center_xy + d * (1.0 + extra / np.maximum(n, 1e-6))
    target = np.array([center_xy[0], center_xy[1], p[0, 2]])
    return dataclasses.replace(traj, kind=kind, poses=look_at_poses(p, target), reason=f"{traj.reason}; widened +{extra} m")


def select_trajectories(result: SamplerResult, selection: str, extra_radius: float) -> list:
    valid = [t for t in result.trajectories if t.valid]
    if selection == "all" or not valid:
        return valid
    if selection == "n1":
        # The paper does not say which single trajectory; we use the valid lateral one with the
        # longer arc (the side with more room), else U (BUILD_NOTES.md).
        lateral = [t for t in valid if t.kind in ("L", "R")]
        if lateral:
            return [max(lateral, key=lambda t: t.arc_length)]
        return valid[:1]
    if selection == "n5":
        out = list(valid)
        if result.occluder is not None:
            c = np.asarray(result.occluder.center, float)
            for t in valid:
                if t.kind in ("L", "R"):
                    out.append(widen_trajectory(t, c, extra_radius, t.kind + "2"))
        return out
    raise ValueError(f"unknown trajectory selection {selection!r}")


def _explored_cells(occ: OccupancyMap) -> int:
    return int(np.count_nonzero(occ.cells != UNKNOWN)) if occ.cells.size else 0


def trigger_reason(st: _State, *, now: float, sampler: SamplerResult, explored: int, detections: int,
                   params: AsyncImaginationParams) -> str:
    """Why to trigger now ("" = don't)."""
    if st.job is not None or now - max(st.last_trigger_time, st.last_done_time) < params.min_interval_s:
        return ""
    occl = sampler.occluder if sampler is not None else None
    has_traj = sampler is not None and any(t.valid for t in sampler.trajectories)
    if not has_traj:
        return ""  # nothing to imagine along (the paper: fall back to the observation map)
    if params.trigger_on_occluder and occl is not None:
        c = np.asarray(occl.center, float)
        if all(np.linalg.norm(c - np.asarray(o)) > params.new_occluder_distance for o in st.occluders_xy):
            return "occluder"
    if params.trigger_on_low_progress and st.explored_history:
        past = [e for t, e in st.explored_history if now - t >= params.progress_window_s]
        if past and explored - past[-1] < params.low_progress_cells and detections <= st.detections_seen:
            return "low_progress"
    if now - st.last_trigger_time >= params.refresh_interval_s:
        return "refresh"
    return ""


def _publish(st: _State, result, job: _Job, now: float) -> _State:
    status = st.status
    acc = result.num_accepted if result is not None else 0
    rej = (len(result.futures) - acc) if result is not None else 0
    # Latency: the modelled one in sim_time mode (not quantised to the trigger clock), else the
    # time until the result was collected.
    latency = (job.available_at - job.started) if math.isfinite(job.available_at) else (now - job.started)
    status = dataclasses.replace(status, completed=status.completed + 1,
                                 latencies_s=status.latencies_s + (latency,),
                                 futures_accepted=status.futures_accepted + acc,
                                 futures_rejected=status.futures_rejected + rej,
                                 is_oracle=status.is_oracle or bool(getattr(result, "is_oracle", False)),
                                 backend=getattr(result, "backend", status.backend))
    for f in (result.futures if result is not None else []):
        if not f.accepted:
            status = dataclasses.replace(status, faults=_bump(status.faults, "rejected_future"))
    latest = st.latest
    if result is not None and acc > 0 and len(result.g_img):
        # The imagined part of G_fuse = Merge(G_obs ∪ G_img): imagined voxels that coincide with
        # observed ones were absorbed by the merge, so the FAVM (G_obs ∪ this) sees G_fuse and
        # does not count them twice.
        g = result.g_fuse
        g = select_gaussians(g, np.asarray(g.source) == SOURCE_IMG) if len(g) else result.g_img
        if np.all(np.isfinite(g.means)):
            latest = ImaginedFuture(gaussians=g, created_time=now, trajectories=job.trajectories,
                                    is_oracle=bool(result.is_oracle), backend=result.backend)
        else:
            status = dataclasses.replace(status, faults=_bump(status.faults, "nonfinite_future"))
    elif result is not None:
        status = dataclasses.replace(status, faults=_bump(status.faults, "no_accepted_future"),
                                     last_reason=result.reason)
    return dataclasses.replace(st, status=status, job=None, latest=latest, last_done_time=now)


class AsyncImagination(LeafSystem):
    """Input ports: rgbd (RgbdFrame), X_WB (RigidTransform), trajectories (SamplerResult),
    gaussians_obs (Gaussians), occupancy (OccupancyMap), detections (list)
    Output ports: imagined_future (ImaginedFuture), imagination_status (ImaginationStatus),
    hold (1-vector: 1 while the robot must wait for a result, wait mode only)
    """

    def __init__(self, world_model, params: AsyncImaginationParams, text_prompt: str = ""):
        super().__init__()
        if params.mode not in MODES:
            raise ValueError(f"unknown mode {params.mode!r}; known: {MODES}")
        if params.latency not in LATENCY_MODELS:
            raise ValueError(f"unknown latency model {params.latency!r}; known: {LATENCY_MODELS}")
        # s per trajectory in sim_time mode (None: measured); raises for a backend without a figure
        self._latency_per_traj = latency_per_trajectory(params.latency, getattr(world_model, "name", ""),
                                                        params.fixed_latency_per_trajectory_s)
        if params.trajectory_selection not in SELECTIONS:
            raise ValueError(f"unknown trajectory selection {params.trajectory_selection!r}; known: {SELECTIONS}")
        self._wm = world_model
        self._params = params
        self._prompt = text_prompt
        # The worker pool is an execution resource (threaded mode), not state: the job handles
        # live in the Context.
        self._pool = concurrent.futures.ThreadPoolExecutor(max_workers=1) if params.mode == "threaded" else None
        self._rgbd = self.DeclareAbstractInputPort("rgbd", AbstractValue.Make(RgbdFrame()))
        self._X_WB = self.DeclareAbstractInputPort("X_WB", AbstractValue.Make(RigidTransform()))
        self._traj = self.DeclareAbstractInputPort("trajectories", AbstractValue.Make(SamplerResult()))
        self._g_obs = self.DeclareAbstractInputPort("gaussians_obs", AbstractValue.Make(Gaussians()))
        self._occ = self.DeclareAbstractInputPort("occupancy", AbstractValue.Make(OccupancyMap()))
        self._det = self.DeclareAbstractInputPort("detections", AbstractValue.Make([]))
        self._state = self.DeclareAbstractState(AbstractValue.Make(_State()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(params.update_period, 0.0, self._update)
        tick = {self.abstract_state_ticket(self._state)}
        self.DeclareAbstractOutputPort("imagined_future", lambda: AbstractValue.Make(ImaginedFuture()),
                                       lambda c, o: o.set_value(self._get(c).latest), prerequisites_of_calc=tick)
        self.DeclareAbstractOutputPort("imagination_status", lambda: AbstractValue.Make(ImaginationStatus()),
                                       lambda c, o: o.set_value(self._get(c).status), prerequisites_of_calc=tick)
        self.DeclareVectorOutputPort("hold", 1, self._calc_hold, prerequisites_of_calc=tick)

    def _get(self, context) -> _State:
        return context.get_abstract_state(int(self._state)).get_value()

    def _calc_hold(self, context, output) -> None:
        output.SetFromVector([1.0 if self._get(context).status.waiting else 0.0])

    # -- the job --------------------------------------------------------------------------------
    def _run_job(self, frame: RgbdFrame, trajectories: list, g_obs: Gaussians, seed: int, occupancy=None):
        # occupancy: the mapper's OccupancyMap (this system's `occupancy` input), for backends that
        # take the request's observed map (issue 16; others never see it).
        return imagine_futures(frame, trajectories, self._wm, g_obs, self._params.imagination, seed,
                               text_prompt=self._prompt, occupancy=occupancy)

    def _update(self, context: Context, state: State) -> None:
        p = self._params
        now = context.get_time()
        st = self._get(context)
        occ = self._occ.Eval(context)
        explored = _explored_cells(occ)
        hist = tuple(e for e in st.explored_history if now - e[0] <= 2 * p.progress_window_s) + ((now, explored),)
        det = self._det.Eval(context)
        st = dataclasses.replace(st, explored_history=hist)
        status = st.status
        # 1) Finish the job in flight.
        if st.job is not None:
            job = st.job
            if p.mode == "sim_time":
                if now + 1e-9 >= job.available_at:
                    st = _publish(st, job.result, job, now)
            else:
                fut = job.result
                if fut.done():
                    try:
                        res = fut.result()
                    except Exception as e:  # noqa: BLE001 - counted, control continues
                        res = None
                        st = dataclasses.replace(st, status=dataclasses.replace(
                            st.status, faults=_bump(st.status.faults, "backend_exception"),
                            last_reason=f"{type(e).__name__}: {e}"))
                    job = dataclasses.replace(job, available_at=job.started + (time.perf_counter() - job.wall_start))
                    st = _publish(st, res, job, now)
                elif now - job.started > p.deadline_s or time.perf_counter() - job.wall_start > p.deadline_s:
                    fut.cancel()
                    st = dataclasses.replace(st, job=None, last_done_time=now, status=dataclasses.replace(
                        st.status, faults=_bump(st.status.faults, "deadline_abandoned")))
        # 2) Maybe trigger.
        sampler = self._traj.Eval(context)
        reason = trigger_reason(st, now=now, sampler=sampler, explored=explored, detections=len(det), params=p)
        if reason:
            frame = self._rgbd.Eval(context)
            trajs = select_trajectories(sampler, p.trajectory_selection, p.n5_extra_radius)
            seed = int(p.seed * 100_003 + st.status.triggers)
            status = dataclasses.replace(st.status, triggers=st.status.triggers + 1,
                                         trigger_reasons=_bump(st.status.trigger_reasons, reason))
            seen = st.occluders_xy
            if sampler.occluder is not None:
                seen = (seen + (tuple(float(v) for v in sampler.occluder.center),))[-16:]
            st = dataclasses.replace(st, status=status, last_trigger_time=now, occluders_xy=seen,
                                     detections_seen=len(det))
            g_obs = self._g_obs.Eval(context)
            if p.mode == "sim_time":
                # The job runs to completion now (reproducible); a worker thread with a wall-clock
                # guard catches a backend that hangs (abandoned and counted).
                w0 = time.perf_counter()
                ex = concurrent.futures.ThreadPoolExecutor(max_workers=1)
                hung = False
                try:
                    res = ex.submit(self._run_job, frame, trajs, g_obs, seed, occ).result(timeout=p.hang_guard_wall_s)
                except concurrent.futures.TimeoutError:
                    res, hung = None, True
                    st = dataclasses.replace(st, status=dataclasses.replace(
                        st.status, faults=_bump(st.status.faults, "backend_hung"),
                        last_reason=f"backend still running after {p.hang_guard_wall_s:.1f} s of wall time"))
                except Exception as e:  # noqa: BLE001 - imagine_futures should not raise; count if it does
                    res = None
                    st = dataclasses.replace(st, status=dataclasses.replace(
                        st.status, faults=_bump(st.status.faults, "pipeline_exception"),
                        last_reason=f"{type(e).__name__}: {e}"))
                finally:
                    ex.shutdown(wait=False)
                wall = time.perf_counter() - w0
                latency = wall if self._latency_per_traj is None else self._latency_per_traj * len(trajs)
                if latency > p.deadline_s and not hung:  # deterministic: the modelled job misses its deadline
                    res, latency = None, p.deadline_s
                    st = dataclasses.replace(st, status=dataclasses.replace(
                        st.status, faults=_bump(st.status.faults, "deadline_abandoned"),
                        last_reason=f"imagination latency exceeds the {p.deadline_s:.1f} s deadline"))
                job = _Job(started=now, available_at=now + latency, result=res, trajectories=trajs)
                if latency <= 0:
                    st = _publish(st, res, job, now)
                else:
                    st = dataclasses.replace(st, job=job)
            else:
                fut = self._pool.submit(self._run_job, frame, trajs, g_obs, seed, occ)
                st = dataclasses.replace(st, job=_Job(started=now, available_at=math.inf, result=fut,
                                                      trajectories=trajs, wall_start=time.perf_counter()))
        # 3) Waiting (sim protocol): the robot holds while a job is in flight.
        waiting = bool(p.wait and st.job is not None)
        wait_add = 0.0
        if waiting:
            wait_add = p.update_period if p.mode == "threaded" else max(0.0, min(p.update_period, st.job.available_at - now))
        st = dataclasses.replace(st, status=dataclasses.replace(
            st.status, in_flight=st.job is not None, waiting=waiting, modelled_wait_s=st.status.modelled_wait_s + wait_add))
        state.get_mutable_abstract_state(int(self._state)).set_value(st)
