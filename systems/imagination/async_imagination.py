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
  - `threaded` (the hardware station's mode, non-blocking): the update event never runs the
    backend. A trigger submits the job to an :class:`ImaginationExecutor` and stores only the
    job's integer id in the Context; each later update polls the executor by that id and hands a
    finished result over into the Context's state (the latest future). A job past `deadline_s`
    (sim time since the trigger, or the executor's clock since submission) is abandoned: counted
    in ``ImaginationStatus.abandoned`` and ``faults["deadline_abandoned"]``, and its world-model
    instance is retired (:class:`WorldModelPool`), so a job left running never shares an
    instance with a later one. The default executor (:class:`ThreadedExecutor`) runs each job on
    its own daemon thread, so a hung job does not queue the next one either.

All state is in the Context (abstract state): no Future or thread handle, so a Context clone
taken while a job is in flight works, and both copies collect the same result by its job id.
The executor and the world-model pool are execution resources owned by the System (like a
driver's connection); the executor keeps each finished result for a while (``keep_finished``)
so that clones can collect it. A backend exception, timeout, NaN or rejected alignment never
stops control: the last valid future stays published (subject to the FAVM's validity age) and
the fault is counted.
"""

import collections
import concurrent.futures
import dataclasses
import itertools
import math
import threading
import time
from typing import Callable, Protocol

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
    mode: str = "sim_time"  # sim_time (simulation, reproducible) | threaded (hardware, non-blocking)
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
    # s: a job whose latency (sim_time: modelled, in sim time; threaded: sim time since the trigger or
    # the executor's clock since submission, whichever is first) exceeds this is abandoned
    deadline_s: float = 20.0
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
    job_id: int = -1  # threaded mode: the executor's id of the job in flight (-1: none)
    # jobs abandoned and left running, their world-model instance retired: threaded mode past the
    # deadline (faults "deadline_abandoned"), sim_time mode past the wall-clock hang guard ("backend_hung")
    abandoned: int = 0
    waiting: bool = False
    last_reason: str = ""
    futures_accepted: int = 0
    futures_rejected: int = 0
    is_oracle: bool = False
    backend: str = ""


@dataclasses.dataclass(kw_only=True)
class _Job:
    started: float  # sim time of the trigger
    available_at: float  # sim time the result is published (sim_time mode; inf in threaded mode)
    result: object = None  # sim_time mode: the ImaginationResult computed at the trigger; threaded: None
    trajectories: list = dataclasses.field(default_factory=list)
    job_id: int = -1  # threaded mode: the executor's job id (the result is collected by it)
    wall_start: float = 0.0  # threaded mode: the executor's clock at submission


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


# ---------------------------------------------------------------------------------------------
# Execution resources (owned by the System, never in the Context): the world-model pool (both
# modes) and the threaded mode's executor.

class WorldModelPool:
    """The world-model instances imagination jobs run on, one job per instance at a time.

    ``acquire`` hands out an idle instance, else a fresh one from ``factory`` (None: no instance,
    the caller counts it); ``release`` returns an instance whose job finished; ``retire`` drops the
    instance of an abandoned job for good: a job that is still running (hung) therefore never
    shares its instance with a later job. Thread-safe.
    """

    def __init__(self, world_model, factory: Callable[[], object] | None = None):
        self._lock = threading.Lock()
        self._idle = [] if world_model is None else [world_model]
        self._factory = factory
        self.created = 0 if world_model is None else 1  # instances made so far (tests, diagnostics)
        self.retired = 0

    @property
    def has_factory(self) -> bool:
        return self._factory is not None

    def acquire(self):
        with self._lock:
            if self._idle:
                return self._idle.pop()
            if self._factory is None:
                return None
            self.created += 1
        return self._factory()

    def release(self, world_model) -> None:
        with self._lock:
            self._idle.append(world_model)

    def retire(self, world_model) -> None:
        with self._lock:
            self.retired += 1


@dataclasses.dataclass(frozen=True, kw_only=True)
class JobPoll:
    """What the executor knows about a job: ``state`` "running" | "done" | "unknown" (never
    submitted here, abandoned, or dropped from the finished-job cache)."""

    state: str
    result: object = None  # done: the job's return value (None if it raised)
    error: str = ""  # done: "Type: message" if the job raised
    wall_s: float = math.nan  # done: executor-clock seconds from submission to completion


class ImaginationExecutor(Protocol):
    """Runs imagination jobs off the Drake loop; jobs are named by integer ids (the Context holds
    only the id). ``submit`` returns None when no world-model instance is free."""

    def submit(self, run: Callable[[object], object]) -> int | None: ...

    def poll(self, job_id: int) -> JobPoll: ...

    def abandon(self, job_id: int) -> None: ...

    def clock(self) -> float: ...


@dataclasses.dataclass(kw_only=True)
class _ThreadJob:
    world_model: object
    submitted: float
    done: threading.Event = dataclasses.field(default_factory=threading.Event)
    result: object = None
    error: str = ""
    wall_s: float = math.nan
    abandoned: bool = False


class ThreadedExecutor:
    """The hardware executor: each job runs ``run(world_model)`` on its own daemon thread (a hung
    job never queues the next one) with an instance from a :class:`WorldModelPool`. An abandoned
    job's instance is retired when abandoned, whether or not its thread ever returns. Finished
    results are kept for the ``keep_finished`` most recent jobs (a cloned Context collects the
    same result by the same id). ``clock`` is injectable (tests)."""

    def __init__(self, pool: WorldModelPool, clock: Callable[[], float] = time.monotonic, keep_finished: int = 8):
        self._pool = pool
        self._clock = clock
        self._keep = int(keep_finished)
        self._lock = threading.Lock()
        self._ids = itertools.count(1)
        self._jobs: dict[int, _ThreadJob] = {}
        self._finished: collections.deque = collections.deque()

    @property
    def pool(self) -> WorldModelPool:
        return self._pool

    def clock(self) -> float:
        return self._clock()

    def submit(self, run: Callable[[object], object]) -> int | None:
        wm = self._pool.acquire()
        if wm is None:
            return None
        with self._lock:
            job_id = next(self._ids)
            job = self._jobs[job_id] = _ThreadJob(world_model=wm, submitted=self._clock())
        threading.Thread(target=self._work, args=(job_id, job, run), name=f"imagination_job_{job_id}",
                         daemon=True).start()
        return job_id

    def _work(self, job_id: int, job: _ThreadJob, run) -> None:
        try:
            result, error = run(job.world_model), ""
        except BaseException as e:  # noqa: BLE001 - reported through poll(), never raised in the loop
            result, error = None, f"{type(e).__name__}: {e}"
        with self._lock:
            job.result, job.error, job.wall_s = result, error, self._clock() - job.submitted
            if not job.abandoned:
                self._pool.release(job.world_model)
                self._finished.append(job_id)
                while len(self._finished) > self._keep:
                    self._jobs.pop(self._finished.popleft(), None)
        job.done.set()

    def poll(self, job_id: int) -> JobPoll:
        with self._lock:
            job = self._jobs.get(int(job_id))
            if job is None or job.abandoned:
                return JobPoll(state="unknown")
            if not job.done.is_set():
                return JobPoll(state="running")
            return JobPoll(state="done", result=job.result, error=job.error, wall_s=job.wall_s)

    def abandon(self, job_id: int) -> None:
        with self._lock:
            job = self._jobs.pop(int(job_id), None)
            if job is None or job.abandoned:
                return
            job.abandoned = True
            if not job.done.is_set():
                self._pool.retire(job.world_model)  # still running: never handed out again
            # (a job that finished before it was abandoned already released its instance)

    def wait(self, job_id: int, timeout: float | None = None) -> bool:
        """Blocks until the job's thread returns (tests and shutdown only; never the Drake loop)."""
        with self._lock:
            job = self._jobs.get(int(job_id))
        return True if job is None else job.done.wait(timeout)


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

    def __init__(self, world_model, params: AsyncImaginationParams, text_prompt: str = "", *,
                 world_model_factory: Callable[[], object] | None = None,
                 executor: ImaginationExecutor | None = None):
        """``world_model``: the first instance jobs run on; ``world_model_factory``: makes a fresh
        one when a hung job's instance was retired (None: imagination stops after a hang, counted
        as ``no_world_model``). ``executor``: threaded mode only (default: a ThreadedExecutor over
        the pool; tests inject a fake one with a fake clock)."""
        super().__init__()
        if params.mode not in MODES:
            raise ValueError(f"unknown mode {params.mode!r}; known: {MODES}")
        if params.latency not in LATENCY_MODELS:
            raise ValueError(f"unknown latency model {params.latency!r}; known: {LATENCY_MODELS}")
        if executor is not None and params.mode != "threaded":
            raise ValueError(f"an executor runs jobs in threaded mode only (mode is {params.mode!r})")
        # s per trajectory in sim_time mode (None: measured); raises for a backend without a figure
        self._latency_per_traj = (latency_per_trajectory(params.latency, getattr(world_model, "name", ""),
                                                         params.fixed_latency_per_trajectory_s)
                                  if params.mode == "sim_time" else None)
        if params.trajectory_selection not in SELECTIONS:
            raise ValueError(f"unknown trajectory selection {params.trajectory_selection!r}; known: {SELECTIONS}")
        self._params = params
        self._prompt = text_prompt
        # Execution resources, not state (the Context holds only job ids): the world-model
        # instances, and in threaded mode the executor that runs jobs off the Drake loop.
        self._wm_pool = WorldModelPool(world_model, world_model_factory)
        self._executor = None
        if params.mode == "threaded":
            self._executor = executor if executor is not None else ThreadedExecutor(self._wm_pool)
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

    @property
    def executor(self) -> ImaginationExecutor | None:
        """The threaded mode's executor (None in sim_time mode)."""
        return self._executor

    @property
    def world_model_pool(self) -> WorldModelPool:
        return self._wm_pool

    # -- the job --------------------------------------------------------------------------------
    def _run_job(self, world_model, frame: RgbdFrame, trajectories: list, g_obs: Gaussians, seed: int,
                 occupancy=None):
        # occupancy: the mapper's OccupancyMap (this system's `occupancy` input), for backends that
        # take the request's observed map (issue 16; others never see it).
        return imagine_futures(frame, trajectories, world_model, g_obs, self._params.imagination, seed,
                               text_prompt=self._prompt, occupancy=occupancy)

    def _collect(self, st: _State, now: float) -> _State:
        """Threaded mode: polls the executor for the job in flight; hands a finished result over
        into the state, or abandons a job past its deadline (counted)."""
        p, job = self._params, st.job
        poll = self._executor.poll(job.job_id)
        if poll.state == "done":
            if poll.error:
                st = dataclasses.replace(st, status=dataclasses.replace(
                    st.status, faults=_bump(st.status.faults, "backend_exception"), last_reason=poll.error))
            wall = poll.wall_s if math.isfinite(poll.wall_s) else self._executor.clock() - job.wall_start
            return _publish(st, poll.result, dataclasses.replace(job, available_at=job.started + wall), now)
        if poll.state != "running":  # the executor no longer knows the job: it ends, counted
            return dataclasses.replace(st, job=None, last_done_time=now, status=dataclasses.replace(
                st.status, faults=_bump(st.status.faults, "job_lost"),
                last_reason=f"imagination job {job.job_id} unknown to the executor"))
        waited_wall = self._executor.clock() - job.wall_start
        if now - job.started > p.deadline_s or waited_wall > p.deadline_s:
            self._executor.abandon(job.job_id)
            return dataclasses.replace(st, job=None, last_done_time=now, status=dataclasses.replace(
                st.status, faults=_bump(st.status.faults, "deadline_abandoned"),
                abandoned=st.status.abandoned + 1,
                last_reason=(f"imagination job {job.job_id} abandoned after {now - job.started:.1f} s "
                             f"(clock {waited_wall:.1f} s) > the {p.deadline_s:.1f} s deadline")))
        return st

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
                st = self._collect(st, now)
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
                st = self._run_now(st, now, frame, trajs, g_obs, seed, occ)
            else:
                # Non-blocking: only the job id goes into the state; the result is collected by
                # a later update (_collect).
                wall_start = self._executor.clock()
                job_id = self._executor.submit(
                    lambda wm, args=(frame, trajs, g_obs, seed, occ): self._run_job(wm, *args))
                if job_id is None:
                    st = dataclasses.replace(st, last_done_time=now, status=dataclasses.replace(
                        st.status, faults=_bump(st.status.faults, "no_world_model"),
                        last_reason="no world-model instance free (a hung job holds the last one)"))
                else:
                    st = dataclasses.replace(st, job=_Job(started=now, available_at=math.inf, trajectories=trajs,
                                                          job_id=int(job_id), wall_start=wall_start))
        # 3) Waiting (sim protocol): the robot holds while a job is in flight.
        waiting = bool(p.wait and st.job is not None)
        wait_add = 0.0
        if waiting:
            wait_add = p.update_period if p.mode == "threaded" else max(0.0, min(p.update_period, st.job.available_at - now))
        st = dataclasses.replace(st, status=dataclasses.replace(
            st.status, in_flight=st.job is not None, job_id=st.job.job_id if st.job is not None else -1,
            waiting=waiting, modelled_wait_s=st.status.modelled_wait_s + wait_add))
        state.get_mutable_abstract_state(int(self._state)).set_value(st)

    def _run_now(self, st: _State, now: float, frame: RgbdFrame, trajs: list, g_obs: Gaussians, seed: int,
                 occ=None) -> _State:
        """sim_time mode: the job runs to completion at the trigger (reproducible) and is published
        after its modelled latency. A worker thread with a wall-clock guard catches a backend that
        hangs: abandoned, counted, and its world-model instance retired (never reused)."""
        p = self._params
        w0 = time.perf_counter()
        res, hung = None, False
        wm = self._wm_pool.acquire()
        if wm is None:
            st = dataclasses.replace(st, status=dataclasses.replace(
                st.status, faults=_bump(st.status.faults, "no_world_model"),
                last_reason="no world-model instance (a hung job holds the last one)"))
        else:
            ex = concurrent.futures.ThreadPoolExecutor(max_workers=1)
            try:
                res = ex.submit(self._run_job, wm, frame, trajs, g_obs, seed, occ).result(timeout=p.hang_guard_wall_s)
            except concurrent.futures.TimeoutError:
                res, hung = None, True
                st = dataclasses.replace(st, status=dataclasses.replace(
                    st.status, faults=_bump(st.status.faults, "backend_hung"), abandoned=st.status.abandoned + 1,
                    last_reason=f"backend still running after {p.hang_guard_wall_s:.1f} s of wall time"))
            except Exception as e:  # noqa: BLE001 - imagine_futures should not raise; count if it does
                res = None
                st = dataclasses.replace(st, status=dataclasses.replace(
                    st.status, faults=_bump(st.status.faults, "pipeline_exception"),
                    last_reason=f"{type(e).__name__}: {e}"))
            finally:
                ex.shutdown(wait=False)
                (self._wm_pool.retire if hung else self._wm_pool.release)(wm)
        wall = time.perf_counter() - w0
        latency = wall if self._latency_per_traj is None else self._latency_per_traj * len(trajs)
        if latency > p.deadline_s and not hung:  # deterministic: the modelled job misses its deadline
            res, latency = None, p.deadline_s
            st = dataclasses.replace(st, status=dataclasses.replace(
                st.status, faults=_bump(st.status.faults, "deadline_abandoned"),
                last_reason=f"imagination latency exceeds the {p.deadline_s:.1f} s deadline"))
        job = _Job(started=now, available_at=now + latency, result=res, trajectories=trajs)
        if latency <= 0:
            return _publish(st, res, job, now)
        return dataclasses.replace(st, job=job)
