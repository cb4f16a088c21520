"""The segmenter off the control loop: frames go to a worker, labelled frames come back (issue 18 item 4).

A real segmenter (a remote service, a TorchScript model) takes tens to hundreds of milliseconds,
and may hang or fail; the Drake loop that runs the Go2 must never wait for it. The pure core
:func:`segmentation_step` and its thin LeafSystem :class:`AsyncSegmentation` work like the world
model's asynchronous imagination:

* each update (every ``period_s``), a finished call is collected: its frame, with the labels
  painted onto it (aligned with that frame's depth and pose), becomes the latest labelled frame;
  a call that raised or answered labels of the wrong shape is counted (``failed``, ``faults``);
* a call running longer than ``timeout_s`` (Drake time since submission, or the executor's clock,
  whichever passes first) is abandoned and counted (``timeouts``); its thread cannot be killed, so
  the executor accepts no new call until it returns (one thread at most: a hung segmenter never
  piles up threads);
* when no call is in flight, the newest camera frame (a new timestamp) is submitted;
* the published ``rgbd`` is the latest labelled frame while it is at most ``max_label_age_s``
  old, else the newest camera frame with an all-unknown label image of the depth's shape
  (geometry never waits for labels; counted ``stale_outputs``); labels never shift onto another
  frame's pixels.

The update only polls: it never blocks. As in the world model's threaded imagination
(systems/imagination/async_imagination.py, issue 17), the Context holds only an integer job id,
never a Future or a thread handle (a Context clone mid-call collects the same result by the same
id). The executor (:class:`SegmentationExecutor`: ``submit(run) -> job id | None``, ``poll(id)``,
``abandon(id)``, ``clock()``) is injected (tests: a fake that finishes calls only when told, on a
fake clock); the default :class:`ThreadedSegmentationExecutor` runs each call on its own daemon
thread. Latency (submission to collection, Drake time) and failures are in the
``segmentation_status`` port, like the world model's ImaginationStatus.
"""

import collections
import dataclasses
import itertools
import math
import threading
import time
from collections.abc import Callable
from typing import Protocol

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import Context, LeafSystem, State

from systems.perception.segmentation import Segmenter
from systems.types import RgbdFrame


@dataclasses.dataclass(kw_only=True)
class AsyncSegmentationConfig:
    period_s: float = 1.0 / 30  # s, update period (poll the worker, submit the newest frame)
    timeout_s: float = 1.0  # s, a call running longer is abandoned and counted ("timeout")
    max_label_age_s: float = 0.5  # s, a labelled frame older than this is replaced by the newest frame with unknown labels
    latency_window: int = 256  # completed calls whose latency the status keeps


@dataclasses.dataclass(frozen=True, kw_only=True)
class SegmentationStatus:
    segmenter: str = ""  # the segmenter's describe()["segmenter"]
    submitted: int = 0  # calls started
    completed: int = 0  # calls that gave a label image for their frame
    failed: int = 0  # calls that raised or answered a label image of the wrong shape
    timeouts: int = 0  # calls abandoned after timeout_s
    stale_outputs: int = 0  # updates that published a frame with unknown labels (no labelled frame young enough)
    latencies_s: tuple = ()  # the last latency_window completed calls' latencies (s, submission to collection)
    latency_max_s: float = 0.0  # s, over all completed calls
    faults: dict = dataclasses.field(default_factory=dict)  # kind -> count: segmenter_exception, shape_mismatch, timeout, job_lost, submit_error
    last_error: str = ""  # the last failure's message (shortened)
    in_flight: bool = False  # a call is running (or an abandoned one has not returned yet)


@dataclasses.dataclass(frozen=True, kw_only=True)
class SegmentationPoll:
    """What the executor knows about a call: ``state`` "running" | "done" | "unknown" (never
    submitted here, abandoned, or dropped from the finished-call cache)."""

    state: str
    result: object = None  # done: the call's return value (None if it raised)
    error: str = ""  # done: "Type: message" if the call raised


class SegmentationExecutor(Protocol):
    """Runs segmentation calls off the Drake loop, named by integer ids. ``submit`` returns None
    while it cannot take a call (an abandoned call's thread has not returned yet)."""

    def submit(self, run: Callable[[], object]) -> int | None: ...

    def poll(self, job_id: int) -> SegmentationPoll: ...

    def abandon(self, job_id: int) -> None: ...

    def clock(self) -> float: ...


@dataclasses.dataclass(frozen=True, kw_only=True)
class _Job:
    job_id: int  # the executor's id (the Context holds nothing else of the call)
    frame: RgbdFrame  # the frame being segmented
    submitted_at: float  # Drake time
    submitted_clock: float  # the executor's clock


@dataclasses.dataclass(frozen=True, kw_only=True)
class SegmentationState:
    status: SegmentationStatus = dataclasses.field(default_factory=SegmentationStatus)
    job: _Job | None = None
    labelled: RgbdFrame = dataclasses.field(default_factory=RgbdFrame)  # the latest labelled frame
    published: RgbdFrame = dataclasses.field(default_factory=RgbdFrame)  # what the rgbd port answers
    last_submitted: float = -math.inf  # timestamp of the last frame submitted

    def __deepcopy__(self, memo):  # immutable, and frames are never written in place: clones share it
        return self


def _bump(d: dict, key: str) -> dict:
    d = dict(d)
    d[key] = d.get(key, 0) + 1
    return d


def unknown_labels(frame: RgbdFrame) -> RgbdFrame:
    """The frame with an all-unknown label image of its depth's shape."""
    d = np.asarray(frame.depth)
    shape = d.shape if d.ndim == 2 else (0, 0)
    return dataclasses.replace(frame, labels=np.zeros(shape, np.int32))


def _fail(status: SegmentationStatus, kind: str, message: str) -> SegmentationStatus:
    return dataclasses.replace(status, failed=status.failed + 1, faults=_bump(status.faults, kind),
                               last_error=message[:300])


def _collect(st: SegmentationState, now: float, executor: SegmentationExecutor,
             cfg: AsyncSegmentationConfig) -> SegmentationState:
    job, status = st.job, st.status
    if job is None:
        return st
    poll = executor.poll(job.job_id)
    if poll.state == "running":
        if now - job.submitted_at > cfg.timeout_s or executor.clock() - job.submitted_clock > cfg.timeout_s:
            executor.abandon(job.job_id)
            status = dataclasses.replace(status, timeouts=status.timeouts + 1, faults=_bump(status.faults, "timeout"),
                                         last_error=f"no answer within {cfg.timeout_s} s")
            return dataclasses.replace(st, status=status, job=None)
        return st
    labelled = st.labelled
    if poll.state != "done":
        status = _fail(status, "job_lost", f"the executor no longer knows call {job.job_id}")
    elif poll.error:
        status = _fail(status, "segmenter_exception", poll.error)
    else:
        labels = np.asarray(getattr(poll.result, "labels", np.zeros((0, 0))))
        depth_shape = np.asarray(job.frame.depth).shape
        if labels.shape != depth_shape:
            status = _fail(status, "shape_mismatch", f"labels {labels.shape} vs depth {depth_shape}")
        else:
            latency = max(0.0, now - job.submitted_at)
            labelled = dataclasses.replace(job.frame, labels=labels.astype(np.int32, copy=False))
            status = dataclasses.replace(status, completed=status.completed + 1,
                                         latencies_s=(status.latencies_s + (latency,))[-max(1, cfg.latency_window):],
                                         latency_max_s=max(status.latency_max_s, latency))
    return dataclasses.replace(st, status=status, job=None, labelled=labelled)


def segmentation_step(st: SegmentationState, frame: RgbdFrame, now: float, segmenter,
                      executor: SegmentationExecutor, cfg: AsyncSegmentationConfig) -> SegmentationState:
    """One update: collect / abandon the call in flight, submit the newest frame, choose what to
    publish (module doc). Never waits on the executor."""
    st = _collect(st, now, executor, cfg)
    if st.job is None and frame.valid and frame.timestamp != st.last_submitted:
        try:
            job_id = executor.submit(lambda f=frame: segmenter.segment(f))
        except Exception as e:  # noqa: BLE001 - a broken executor is a counted failure, not a crash
            st = dataclasses.replace(st, status=_fail(st.status, "submit_error", f"{type(e).__name__}: {e}"),
                                     last_submitted=frame.timestamp)
        else:
            if job_id is not None:  # None: an abandoned call still runs; try again next update
                st = dataclasses.replace(st, job=_Job(job_id=int(job_id), frame=frame, submitted_at=now,
                                                      submitted_clock=executor.clock()),
                                         last_submitted=frame.timestamp,
                                         status=dataclasses.replace(st.status, submitted=st.status.submitted + 1))
    status = dataclasses.replace(st.status, in_flight=st.job is not None)
    if st.labelled.valid and now - st.labelled.timestamp <= cfg.max_label_age_s:
        published = st.labelled
    elif frame.valid:
        published = unknown_labels(frame)
        status = dataclasses.replace(status, stale_outputs=status.stale_outputs + 1)
    else:
        published = frame
    return dataclasses.replace(st, status=status, published=published)


@dataclasses.dataclass(kw_only=True)
class _ThreadJob:
    done: threading.Event = dataclasses.field(default_factory=threading.Event)
    result: object = None
    error: str = ""
    abandoned: bool = False


class ThreadedSegmentationExecutor:
    """Each call on its own daemon thread (a hung segmenter never blocks interpreter exit); at most
    ``max_threads`` threads alive, abandoned ones included (``submit`` returns None meanwhile). The
    ``keep_finished`` most recent results stay pollable (a cloned Context collects the same one)."""

    def __init__(self, clock: Callable[[], float] = time.monotonic, max_threads: int = 1, keep_finished: int = 8):
        self._clock = clock
        self._max = max(1, int(max_threads))
        self._keep = int(keep_finished)
        self._lock = threading.Lock()
        self._ids = itertools.count(1)
        self._jobs: dict[int, _ThreadJob] = {}
        self._finished: collections.deque = collections.deque()
        self._alive = 0

    def clock(self) -> float:
        return self._clock()

    def submit(self, run: Callable[[], object]) -> int | None:
        with self._lock:
            if self._alive >= self._max:
                return None
            self._alive += 1
            job_id = next(self._ids)
            job = self._jobs[job_id] = _ThreadJob()
        threading.Thread(target=self._work, args=(job_id, job, run), name=f"segmenter_call_{job_id}",
                         daemon=True).start()
        return job_id

    def _work(self, job_id: int, job: _ThreadJob, run) -> None:
        try:
            result, error = run(), ""
        except BaseException as e:  # noqa: BLE001 - reported through poll(), never raised in the loop
            result, error = None, f"{type(e).__name__}: {e}"
        with self._lock:
            self._alive -= 1
            job.result, job.error = result, error
            if not job.abandoned:
                self._finished.append(job_id)
                while len(self._finished) > self._keep:
                    self._jobs.pop(self._finished.popleft(), None)
        job.done.set()

    def poll(self, job_id: int) -> SegmentationPoll:
        with self._lock:
            job = self._jobs.get(int(job_id))
            if job is None or job.abandoned:
                return SegmentationPoll(state="unknown")
            if not job.done.is_set():
                return SegmentationPoll(state="running")
            return SegmentationPoll(state="done", result=job.result, error=job.error)

    def abandon(self, job_id: int) -> None:
        with self._lock:
            job = self._jobs.pop(int(job_id), None)
            if job is not None:
                job.abandoned = True


class AsyncSegmentation(LeafSystem):
    """Input ``rgbd_in`` (RgbdFrame, the camera's); outputs ``rgbd`` (the labelled frame, module
    doc) and ``segmentation_status`` (SegmentationStatus). Periodic unrestricted update."""

    def __init__(self, segmenter: Segmenter, config: AsyncSegmentationConfig | None = None,
                 executor: SegmentationExecutor | None = None):
        super().__init__()
        self._segmenter = segmenter
        self._config = cfg = config or AsyncSegmentationConfig()
        if not (cfg.period_s > 0 and cfg.timeout_s > 0 and cfg.max_label_age_s >= 0):
            raise ValueError("AsyncSegmentationConfig: period_s and timeout_s must be > 0, max_label_age_s >= 0")
        self._executor = executor if executor is not None else ThreadedSegmentationExecutor()
        name = str(segmenter.describe().get("segmenter", type(segmenter).__name__))
        self._rgbd = self.DeclareAbstractInputPort("rgbd_in", AbstractValue.Make(RgbdFrame()))
        self._state = self.DeclareAbstractState(AbstractValue.Make(
            SegmentationState(status=SegmentationStatus(segmenter=name))))
        self.DeclarePeriodicUnrestrictedUpdateEvent(cfg.period_s, 0.0, self._update)
        tick = {self.abstract_state_ticket(self._state)}
        self.DeclareAbstractOutputPort("rgbd", lambda: AbstractValue.Make(RgbdFrame()),
                                       lambda c, o: o.set_value(self._get(c).published), prerequisites_of_calc=tick)
        self.DeclareAbstractOutputPort("segmentation_status", lambda: AbstractValue.Make(SegmentationStatus()),
                                       lambda c, o: o.set_value(self._get(c).status), prerequisites_of_calc=tick)

    @property
    def segmenter(self) -> Segmenter:
        return self._segmenter

    def describe(self) -> dict:
        return self._segmenter.describe()

    def _get(self, context: Context) -> SegmentationState:
        return context.get_abstract_state(self._state).get_value()

    def _update(self, context: Context, state: State) -> None:
        frame = self._rgbd.Eval(context) if self._rgbd.HasValue(context) else RgbdFrame()
        st = segmentation_step(self._get(context), frame, context.get_time(), self._segmenter, self._executor,
                               self._config)
        state.get_mutable_abstract_state(self._state).set_value(st)
