"""The segmenter off the control loop: frames go to a worker, labelled frames come back (issue 18 item 4).

A real segmenter (a remote service, a TorchScript model) takes tens to hundreds of milliseconds,
and may hang or fail; the Drake loop that runs the Go2 must never wait for it. The pure core
:func:`segmentation_step` and its thin LeafSystem :class:`AsyncSegmentation` work like the world
model's asynchronous imagination:

* each update (every ``period_s``), a finished call is collected: its frame, with the labels
  painted onto it (aligned with that frame's depth and pose), becomes the latest labelled frame;
  a call that raised or answered labels of the wrong shape is counted (``failed``, ``faults``);
* a call running longer than ``timeout_s`` (Drake time; real time on the robot) is abandoned and
  counted (``timeouts``); its worker cannot be killed, so no new call starts until it returns
  (one worker at most: a hung segmenter never piles up threads);
* when no call is in flight, the newest camera frame (a new timestamp) is submitted;
* the published ``rgbd`` is the latest labelled frame while it is at most ``max_label_age_s``
  old, else the newest camera frame with an all-unknown label image of the depth's shape
  (geometry never waits for labels; counted ``stale_outputs``); labels never shift onto another
  frame's pixels.

The update only polls a future: it never blocks. Latency (submission to collection, Drake time)
and failures are in the ``segmentation_status`` port, like the world model's ImaginationStatus.
The executor is injected (tests: a fake whose futures they complete by hand); the default runs
each call in a daemon thread.
"""

import concurrent.futures
import dataclasses
import math
import threading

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
    faults: dict = dataclasses.field(default_factory=dict)  # kind -> count: segmenter_exception, shape_mismatch, timeout
    last_error: str = ""  # the last failure's message (shortened)
    in_flight: bool = False  # a call is running (or an abandoned one has not returned yet)


@dataclasses.dataclass(frozen=True, kw_only=True)
class _Job:
    frame: RgbdFrame  # the frame being segmented
    submitted_at: float  # Drake time
    future: object  # concurrent.futures.Future-like: done(), result(), exception()
    abandoned: bool = False


@dataclasses.dataclass(frozen=True, kw_only=True)
class SegmentationState:
    status: SegmentationStatus = dataclasses.field(default_factory=SegmentationStatus)
    job: _Job | None = None
    labelled: RgbdFrame = dataclasses.field(default_factory=RgbdFrame)  # the latest labelled frame
    published: RgbdFrame = dataclasses.field(default_factory=RgbdFrame)  # what the rgbd port answers
    last_submitted: float = -math.inf  # timestamp of the last frame submitted

    def __deepcopy__(self, memo):  # immutable (frames are never written in place); futures do not copy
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


def _collect(st: SegmentationState, now: float, cfg: AsyncSegmentationConfig) -> SegmentationState:
    job, status = st.job, st.status
    if job is None:
        return st
    if not job.future.done():
        if not job.abandoned and now - job.submitted_at > cfg.timeout_s:
            status = dataclasses.replace(status, timeouts=status.timeouts + 1, faults=_bump(status.faults, "timeout"),
                                         last_error=f"no answer within {cfg.timeout_s} s")
            return dataclasses.replace(st, status=status, job=dataclasses.replace(job, abandoned=True))
        return st
    if job.abandoned:  # its slot is free again; the late answer is dropped
        return dataclasses.replace(st, job=None)
    exc = concurrent.futures.CancelledError("cancelled") if job.future.cancelled() else job.future.exception()
    labelled = st.labelled
    if exc is not None:
        status = dataclasses.replace(status, failed=status.failed + 1, faults=_bump(status.faults, "segmenter_exception"),
                                     last_error=f"{type(exc).__name__}: {exc}"[:300])
    else:
        res = job.future.result()
        labels = np.asarray(getattr(res, "labels", np.zeros((0, 0))))
        if labels.shape != np.asarray(job.frame.depth).shape:
            status = dataclasses.replace(status, failed=status.failed + 1, faults=_bump(status.faults, "shape_mismatch"),
                                         last_error=f"labels {labels.shape} vs depth {np.asarray(job.frame.depth).shape}")
        else:
            latency = max(0.0, now - job.submitted_at)
            labelled = dataclasses.replace(job.frame, labels=labels.astype(np.int32, copy=False))
            status = dataclasses.replace(status, completed=status.completed + 1,
                                         latencies_s=(status.latencies_s + (latency,))[-max(1, cfg.latency_window):],
                                         latency_max_s=max(status.latency_max_s, latency))
    return dataclasses.replace(st, status=status, job=None, labelled=labelled)


def segmentation_step(st: SegmentationState, frame: RgbdFrame, now: float, submit,
                      cfg: AsyncSegmentationConfig) -> SegmentationState:
    """One update: collect / abandon the call in flight, submit the newest frame, choose what to
    publish. ``submit(frame) -> future``; never waits on it (module doc)."""
    st = _collect(st, now, cfg)
    if st.job is None and frame.valid and frame.timestamp != st.last_submitted:
        try:
            fut = submit(frame)
        except Exception as e:  # noqa: BLE001 - a broken executor is a counted failure, not a crash
            status = dataclasses.replace(st.status, failed=st.status.failed + 1,
                                         faults=_bump(st.status.faults, "submit_error"), last_error=str(e)[:300])
            st = dataclasses.replace(st, status=status, last_submitted=frame.timestamp)
        else:
            st = dataclasses.replace(st, job=_Job(frame=frame, submitted_at=now, future=fut),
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


class DaemonExecutor:
    """``submit(fn, *args) -> concurrent.futures.Future``, each call in its own daemon thread (a
    hung segmenter never blocks interpreter exit; AsyncSegmentation keeps at most one running)."""

    def submit(self, fn, *args) -> concurrent.futures.Future:
        fut: concurrent.futures.Future = concurrent.futures.Future()

        def run():
            if not fut.set_running_or_notify_cancel():
                return
            try:
                fut.set_result(fn(*args))
            except BaseException as e:  # noqa: BLE001 - handed to the collecting update
                fut.set_exception(e)

        threading.Thread(target=run, name="segmenter-call", daemon=True).start()
        return fut


class AsyncSegmentation(LeafSystem):
    """Input ``rgbd_in`` (RgbdFrame, the camera's); outputs ``rgbd`` (the labelled frame, module
    doc) and ``segmentation_status`` (SegmentationStatus). Periodic unrestricted update."""

    def __init__(self, segmenter: Segmenter, config: AsyncSegmentationConfig | None = None, executor=None):
        super().__init__()
        self._segmenter = segmenter
        self._config = cfg = config or AsyncSegmentationConfig()
        if not (cfg.period_s > 0 and cfg.timeout_s > 0 and cfg.max_label_age_s >= 0):
            raise ValueError("AsyncSegmentationConfig: period_s and timeout_s must be > 0, max_label_age_s >= 0")
        self._executor = executor if executor is not None else DaemonExecutor()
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
        st = segmentation_step(self._get(context), frame, context.get_time(),
                               lambda f: self._executor.submit(self._segmenter.segment, f), self._config)
        state.get_mutable_abstract_state(self._state).set_value(st)
