"""Issue 17 item 3: imagination that never blocks the loop (AsyncImagination's threaded mode).

Deterministic: a fake executor that runs a job only when the test says so, and a fake clock. No
test here sleeps or waits on wall time (the real ThreadedExecutor is checked with events)."""

import copy
import dataclasses
import math
import threading
from pathlib import Path

import numpy as np
import pytest
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from systems.gaussians import SOURCE_IMG, Gaussians, make_gaussians
from systems.imagination.async_imagination import (AsyncImagination, AsyncImaginationParams, JobPoll,
                                                   ThreadedExecutor, WorldModelPool)
from systems.imagination.occluder_sampler import CameraTrajectory, Occluder, SamplerResult, look_at_poses
from systems.imagination.pipeline import FutureRecord, ImaginationResult
from systems.types import OccupancyMap, RgbdFrame

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = ROOT / "scenes/builtin/cat_behind_sofa.yaml"


class FakeClock:
    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now


class FakeExecutor:
    """Holds submitted jobs; the test finishes them (with a result, or by running them)."""

    def __init__(self, clock: FakeClock):
        self._clock = clock
        self.jobs = {}  # id -> run callable (outstanding)
        self.done = {}  # id -> JobPoll
        self.abandoned = []
        self.submitted = []

    def clock(self):
        return self._clock()

    def submit(self, run):
        job_id = 100 + len(self.submitted)  # ids need not start at 0 or 1
        self.submitted.append(job_id)
        self.jobs[job_id] = run
        return job_id

    def poll(self, job_id):
        if job_id in self.done:
            return self.done[job_id]
        return JobPoll(state="running") if job_id in self.jobs else JobPoll(state="unknown")

    def abandon(self, job_id):
        self.abandoned.append(job_id)
        self.jobs.pop(job_id, None)

    def finish(self, job_id, result, wall_s=1.0):
        self.jobs.pop(job_id)
        self.done[job_id] = JobPoll(state="done", result=result, wall_s=wall_s)

    def run(self, job_id, world_model):
        """Runs the job's pipeline here, in the test (never in the Drake update)."""
        self.finish(job_id, self.jobs[job_id](world_model))


class NeverCalled:
    """The System's own world model: the threaded mode must never run it inside an update (the
    pipeline would catch an exception, so calls are recorded instead)."""

    name = "never called (test)"
    is_oracle = False

    def __init__(self):
        self.calls = 0

    def imagine(self, request):
        self.calls += 1
        raise RuntimeError("the update event ran the backend")


def _traj(kind, arc, center=(3.0, 0.0)):
    pos = np.array([[1.0, 0.5, 0.45], [1.2, 1.0, 0.45]])
    return CameraTrajectory(kind=kind, poses=look_at_poses(pos, np.array([center[0], center[1], 0.45])),
                            valid=True, arc_length=arc)


def _sampler():
    return SamplerResult(occluder=Occluder(center=np.array([3.0, 0.0])),
                         trajectories=[_traj("L", 1.5), _traj("R", 2.5), _traj("U", 0.0)], reason="ok")


def _result(x: float, valid: bool = True) -> ImaginationResult:
    """An ImaginationResult with one accepted future of 30 imagined primitives around (x, 0)."""
    means = np.column_stack([np.full(30, x), np.linspace(-1, 1, 30), np.zeros(30)])
    g = make_gaussians(means, source=SOURCE_IMG, traj_id=0, labels=np.full(30, 3))
    rec = FutureRecord(kind="L", traj_id=0, accepted=valid, reason="ok" if valid else "alignment rejected")
    return ImaginationResult(futures=[rec], g_img=g if valid else Gaussians(), g_fuse=g if valid else Gaussians(),
                             backend="fake", reason="" if valid else "no accepted future")


PARAMS = AsyncImaginationParams(mode="threaded", wait=False, update_period=0.5, min_interval_s=1.0,
                                refresh_interval_s=2.0, deadline_s=5.0, trigger_on_low_progress=False)


def _dut(executor, params=PARAMS):
    dut = AsyncImagination(NeverCalled(), params, executor=executor)
    ctx = dut.CreateDefaultContext()
    dut.GetInputPort("rgbd").FixValue(ctx, RgbdFrame())
    dut.GetInputPort("X_WB").FixValue(ctx, RigidTransform())
    dut.GetInputPort("trajectories").FixValue(ctx, _sampler())
    dut.GetInputPort("gaussians_obs").FixValue(ctx, Gaussians())
    dut.GetInputPort("occupancy").FixValue(ctx, OccupancyMap())
    dut.GetInputPort("detections").FixValue(ctx, [])
    return dut, ctx


def _status(dut, ctx):
    return dut.GetOutputPort("imagination_status").Eval(ctx)


def _future(dut, ctx):
    return dut.GetOutputPort("imagined_future").Eval(ctx)


def test_threaded_jobs_are_collected_by_id_the_latest_valid_future_is_kept_and_a_hung_job_is_abandoned():
    clock = FakeClock()
    ex = FakeExecutor(clock)
    dut, ctx = _dut(ex)
    sim = Simulator(dut, ctx)
    sim.AdvanceTo(0.1)  # the update at t = 0 triggers (a new occluder)
    assert ex.submitted == [100]
    st = _status(dut, ctx)
    assert st.in_flight and st.job_id == 100 and st.triggers == 1 and st.trigger_reasons == {"occluder": 1}
    # The job stays outstanding for 2 s of updates: nothing is published, the backend never runs.
    sim.AdvanceTo(2.1)
    assert _status(dut, ctx).in_flight and not _future(dut, ctx).valid and ex.submitted == [100]
    # It finishes (1.5 s of executor time): the next update hands the result over into the state.
    ex.finish(100, _result(2.0), wall_s=1.5)
    sim.AdvanceTo(2.6)
    st, fut = _status(dut, ctx), _future(dut, ctx)
    assert not st.in_flight and st.job_id == -1 and st.completed == 1 and st.latencies_s == (1.5,)
    assert fut.valid and fut.created_time == pytest.approx(2.5) and np.allclose(fut.gaussians.means[:, 0], 2.0)
    # Refresh 2 s after the first trigger, 1 s after the job ended: t = 3.5. Its job has no accepted
    # future: the latest valid one stays published.
    sim.AdvanceTo(3.6)
    assert ex.submitted == [100, 101]
    ex.finish(101, _result(9.0, valid=False))
    sim.AdvanceTo(4.1)
    st, fut = _status(dut, ctx), _future(dut, ctx)
    assert st.completed == 2 and st.faults.get("no_accepted_future") == 1
    assert fut.created_time == pytest.approx(2.5) and np.allclose(fut.gaussians.means[:, 0], 2.0)
    # The next job (refresh, 2 s after the last trigger: t = 5.5) hangs: the executor's clock passes
    # the 5 s deadline long before sim time does.
    sim.AdvanceTo(5.6)
    assert ex.submitted == [100, 101, 102] and _status(dut, ctx).in_flight
    clock.now += 5.01
    sim.AdvanceTo(6.1)
    st = _status(dut, ctx)
    assert ex.abandoned == [102] and not st.in_flight and st.abandoned == 1
    assert st.faults.get("deadline_abandoned") == 1 and "abandoned" in st.last_reason
    assert _future(dut, ctx).created_time == pytest.approx(2.5)  # still the latest valid future
    # A job that sim time alone outlives (the executor's clock stands still) is abandoned too:
    # triggered at 7.5, still in flight at 12.5 (5.0 s), abandoned at 13.0.
    sim.AdvanceTo(12.6)
    assert ex.submitted[-1] == 103 and _status(dut, ctx).in_flight and ex.abandoned == [102]
    sim.AdvanceTo(13.1)
    assert ex.abandoned == [102, 103] and _status(dut, ctx).abandoned == 2
    assert dut.world_model_pool.acquire().calls == 0  # no update ever ran the backend


def test_a_context_clone_mid_job_collects_the_same_result():
    ex = FakeExecutor(FakeClock())
    dut, ctx = _dut(ex)
    sim = Simulator(dut, ctx)
    sim.AdvanceTo(1.1)
    assert _status(dut, ctx).in_flight
    clone = ctx.Clone()  # with a concurrent.futures.Future in the state, this raised TypeError
    copy.deepcopy(ctx.get_abstract_state(0).get_value())
    assert _status(dut, clone).job_id == 100
    ex.finish(100, _result(4.0))
    sim.AdvanceTo(1.6)
    sim_clone = Simulator(dut, clone)
    sim_clone.AdvanceTo(1.6)
    a, b = _future(dut, ctx), _future(dut, clone)
    assert a.valid and b.valid and a.created_time == b.created_time == pytest.approx(1.5)
    np.testing.assert_array_equal(a.gaussians.means, b.gaussians.means)


def test_a_failed_submission_and_an_unknown_job_are_counted():
    class Refusing(FakeExecutor):
        def submit(self, run):
            return None

    dut, ctx = _dut(Refusing(FakeClock()))
    Simulator(dut, ctx).AdvanceTo(0.1)
    st = _status(dut, ctx)
    assert st.triggers == 1 and not st.in_flight and st.faults == {"no_world_model": 1}
    ex = FakeExecutor(FakeClock())
    dut, ctx = _dut(ex)
    sim = Simulator(dut, ctx)
    sim.AdvanceTo(0.1)
    ex.jobs.clear()  # the executor forgot it
    sim.AdvanceTo(0.6)
    st = _status(dut, ctx)
    assert not st.in_flight and st.faults == {"job_lost": 1}


def test_an_executor_is_refused_in_sim_time_mode():
    with pytest.raises(ValueError, match="threaded mode only"):
        AsyncImagination(NeverCalled(), AsyncImaginationParams(latency="fixed"), executor=FakeExecutor(FakeClock()))


class Blocking:
    """A world model whose job blocks until the test releases it (no sleeps)."""

    def __init__(self):
        self.release = threading.Event()
        self.calls = 0

    def run(self):
        self.calls += 1
        self.release.wait(30.0)
        return self


def test_threaded_executor_never_shares_a_hung_jobs_world_model():
    made = []

    def factory():
        made.append(Blocking())
        return made[-1]

    first = Blocking()
    clock = FakeClock()
    dut = ThreadedExecutor(WorldModelPool(first, factory), clock=clock)
    hung = dut.submit(lambda wm: wm.run())
    assert dut.poll(hung).state == "running"
    dut.abandon(hung)
    assert dut.poll(hung).state == "unknown" and dut.pool.retired == 1
    # The next job runs on a fresh instance, on its own thread (not queued behind the hung one).
    second = dut.submit(lambda wm: wm)
    assert dut.wait(second, 30.0)
    p = dut.poll(second)
    assert p.state == "done" and p.result is made[0] and p.result is not first and p.error == ""
    # The hung job returns late: its instance is still never handed out again.
    first.release.set()
    assert dut.wait(hung, 30.0) and first.calls == 1
    third = dut.submit(lambda wm: wm)
    assert dut.wait(third, 30.0) and dut.poll(third).result is made[0]
    assert len(made) == 1 and dut.pool.created == 2
    # An exception is a result (reported by poll), never raised.
    boom = dut.submit(lambda wm: 1 / 0)
    assert dut.wait(boom, 30.0)
    p = dut.poll(boom)
    assert p.state == "done" and p.result is None and p.error.startswith("ZeroDivisionError")
    # Without a factory, a hung job's instance is gone: no instance, no job.
    lone = ThreadedExecutor(WorldModelPool(Blocking()), clock=clock)
    j = lone.submit(lambda wm: wm.run())
    lone.abandon(j)
    assert lone.submit(lambda wm: wm) is None


def test_threaded_executor_keeps_finished_results_for_clones():
    dut = ThreadedExecutor(WorldModelPool(object()), clock=FakeClock(), keep_finished=2)
    ids = []
    for k in range(3):
        ids.append(dut.submit(lambda wm, k=k: k))
        assert dut.wait(ids[-1], 30.0)
    assert [dut.poll(i).state for i in ids] == ["unknown", "done", "done"]
    assert dut.poll(ids[2]).result == 2 and dut.poll(ids[2]).result == 2  # polling does not consume


# ---------------------------------------------------------------------------------------------
# The hardware station: a fake Go2 link and a camera serving one rendered frame, fake clocks.

class _FakeClient:
    def __init__(self):
        self.calls = []

    def Move(self, vx, vy, wz):
        self.calls.append(("Move", vx, vy, wz))
        return 0

    def StopMove(self):
        self.calls.append(("StopMove",))
        return 0


class _AtOrigin:  # a sport-mode state at the odometry origin (= the scenario's start pose)
    class _Stamp:
        sec, nanosec = 1, 0

    class _Imu:
        rpy = [0.0, 0.0, 0.0]

    stamp, imu_state = _Stamp(), _Imu()
    position, velocity, yaw_speed = [0.0, 0.0, 0.3], [0.0, 0.0, 0.0], 0.0


class _StaticCamera:
    def __init__(self, frame: RgbdFrame):
        self._d = dict(rgb=frame.rgb, depth=frame.depth, K=frame.K, labels=frame.labels)

    def poll(self, timeout_ms=0):
        return dict(self._d)


def _start_frame(scenario):
    from diagrams.station import MakeNavigationStation, SetStartPose, StationConfig
    from systems.perception.rgbd_sensor import SensorConfig

    station = MakeNavigationStation(scenario, config=StationConfig(sensor=SensorConfig(width=160, height=120)))
    ctx = station.CreateDefaultContext()
    SetStartPose(station, ctx, scenario)
    Simulator(station, ctx).AdvanceTo(0.3)
    return station.GetOutputPort("rgbd").Eval(ctx)


def test_hardware_station_keeps_commanding_the_robot_while_a_job_is_outstanding():
    from diagrams.hardware_station import HardwareStationConfig, MakeHardwareStation, hardware_navigator_config
    from diagrams.navigator import AddNavigator, ConnectNavigator, make_task
    from evaluation.episode import navigator_config_for_variant
    from models.go2.params import load_go2_params
    from scenes.scenario import load_scenario
    from systems.imagination.world_models.registry import make_world_model
    from systems.robot.go2_sdk import Go2Link, Go2SdkConfig

    sc = load_scenario(SCENARIO)
    go2 = load_go2_params()
    link_clock = [0.0]
    client, handlers = _FakeClient(), []
    link = Go2Link(Go2SdkConfig(command_period=1e9), go2.limits, client=client,
                   subscribe=lambda h: handlers.append(h), clock=lambda: link_clock[0])
    link._closed = True  # the test drives the sender (link.step) on the fake clock
    link._thread.join(2.0)
    f0 = dict(link.stats().faults)  # the thread's one tick before any state or command: start-up onsets
    handlers[0](_AtOrigin())
    posted = []
    post = link.post_command
    link.post_command = lambda c: (posted.append(np.array(c, float)), post(c))[1]

    builder = DiagramBuilder()
    station = builder.AddNamedSystem("station", MakeHardwareStation(
        sc, HardwareStationConfig(), link=link, camera=_StaticCamera(_start_frame(sc))))
    cfg = hardware_navigator_config(navigator_config_for_variant("full", wait=False))
    assert cfg.imagination.mode == "threaded"
    cfg = dataclasses.replace(cfg, imagination=dataclasses.replace(cfg.imagination, deadline_s=1e6))
    clock = FakeClock()
    ex = FakeExecutor(clock)
    own = NeverCalled()
    nav = AddNavigator(builder, make_task(sc.target, sc.instruction), cfg, go2, None, name="nav", scenario=sc,
                       world_model=own, imagination_executor=ex)
    ConnectNavigator(builder, nav, rgbd=station.GetOutputPort("rgbd"), X_WB=station.GetOutputPort("X_WB"),
                     base_velocity=station.GetOutputPort("base_velocity"),
                     velocity_command=station.GetInputPort("velocity_command"), safety=False)
    diagram = builder.Build()
    ctx = diagram.CreateDefaultContext()
    sim = Simulator(diagram, ctx)
    sim.Initialize()
    imag = nav["imagination"]
    ictx = imag.GetMyContextFromRoot(ctx)
    actions, outstanding_steps, t = [], 0, 0.0
    for k in range(40):  # 4 s in 0.1 s steps, the link's clock advancing with sim time
        t = 0.1 * (k + 1)
        n0 = len(posted)
        sim.AdvanceTo(t)
        link_clock[0] = t
        handlers[0](_AtOrigin())
        actions.append(link.step())
        assert len(posted) - n0 >= 4  # the Go2 interface posted a command every 20 ms
        if imag.GetOutputPort("imagination_status").Eval(ictx).in_flight:
            outstanding_steps += 1
    assert ex.submitted, "no imagination trigger in 4 s"
    assert outstanding_steps >= 30  # the job stayed outstanding (the fake executor never ran it)
    # The look-around turn went out all along: every sender tick a Move, no watchdog fault.
    assert actions == ["move"] * 40 and link.stats().faults == f0
    assert all(abs(c[2]) > 0.5 for c in posted[-10:])
    assert own.calls == 0  # the update event never ran a backend
    # Run the job now (in the test, on a real backend): the next update publishes its future.
    job = ex.submitted[0]
    ex.run(job, make_world_model("layout"))
    sim.AdvanceTo(t + 0.5)
    st = imag.GetOutputPort("imagination_status").Eval(ictx)
    assert st.completed == 1 and not math.isinf(st.latencies_s[0])
    assert st.futures_accepted + st.futures_rejected >= 1


def test_sim_time_mode_a_context_clone_mid_job_works_too():
    params = AsyncImaginationParams(latency="fixed", fixed_latency_per_trajectory_s=1.0, wait=True)
    dut = AsyncImagination(NeverCalled(), params)
    ctx = dut.CreateDefaultContext()
    for name, v in (("rgbd", RgbdFrame()), ("X_WB", RigidTransform()), ("trajectories", _sampler()),
                    ("gaussians_obs", Gaussians()), ("occupancy", OccupancyMap()), ("detections", [])):
        dut.GetInputPort(name).FixValue(ctx, v)
    sim = Simulator(dut, ctx)
    sim.AdvanceTo(1.1)  # triggered at 0, 3 trajectories x 1 s: in flight until 3.0
    assert _status(dut, ctx).in_flight and dut.GetOutputPort("hold").Eval(ctx)[0] == 1.0
    clone = ctx.Clone()
    sim.AdvanceTo(3.1)
    Simulator(dut, clone).AdvanceTo(3.1)
    for c in (ctx, clone):
        st = _status(dut, c)
        assert not st.in_flight and st.completed == 1 and st.latencies_s == (3.0,)
