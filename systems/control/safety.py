"""Safety layer between the navigator's command and the robot (issue 7, item 3).

Three guards, each a pure function so tests hit them without a Simulator:

- ``clamp_command``: the Go2's go2.yaml velocity limits (``Go2Limits.clamp``); a command with a
  non-finite entry becomes zero (it is not partially trusted, like the sim plant's
  ``sanitize_command``) and counts a ``nonfinite_command`` fault.
- ``watchdog_reason``: "command_timeout" when no fresh command arrived within
  ``command_timeout_s`` (0.3 s), "sensor_timeout" when the camera frames stopped for
  ``sensor_timeout_s`` (0.5 s), "" when all is fresh. Either one commands a stop: zero velocity
  here, and on the robot the Go2 interface (systems/robot/go2_sdk.py) turns a zero command into
  ``SportClient.StopMove()``.
- ``safety_update``: one tick: the safe command plus the counted faults (one count per fault
  ONSET, so a 3 s outage is one fault, and ``stop_ticks`` counts the ticks spent stopped).

What it does not duplicate: collision checking. Only locally collision-checked motion
executes because the LocalPlanner's safety filter (systems/control/tracking.py, counted in
``PlannerStatus.safety_stops``) already zeroes any command whose swept disc meets an occupied
or unknown cell; this layer sits after it and only guards limits and freshness.

The same watchdog runs at three places on the hardware path: in the Drake diagram
(:class:`SafetyFilter`, on the Drake clock: a stalled sensor), in the Go2 interface's sender
thread (:class:`WallClockWatchdog` on the wall clock: a stalled Drake loop, or the robot's state
topic going silent), and in the Go2 emulator (the robot-side Move timeout).
"""

import dataclasses
import math
import time

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, Context, DiagramBuilder, LeafSystem, OutputPort, State

from models.go2.params import Go2Limits
from systems.types import RgbdFrame

COMMAND_TIMEOUT = "command_timeout"
SENSOR_TIMEOUT = "sensor_timeout"
NONFINITE_COMMAND = "nonfinite_command"
FAULT_KINDS = (COMMAND_TIMEOUT, SENSOR_TIMEOUT, NONFINITE_COMMAND)


@dataclasses.dataclass(kw_only=True)
class SafetyConfig:
    period: float = 0.02  # s, watchdog tick (50 Hz; the planner commands at 20 Hz)
    command_timeout_s: float = 0.3  # s, stop when the newest command is older than this
    sensor_timeout_s: float = 0.5  # s, stop when the newest camera frame is older than this
    check_sensor: bool = True  # False: no rgbd input is watched (e.g. a scripted base test)
    feedthrough: bool = False  # True: velocity_command = the CURRENT input, clamped, zeroed while the
    #   watchdog (state, updated every period) says stop; no sample delay, so in simulation a
    #   fault-free run is unchanged (ConnectNavigator). False: held from state (hardware station).


@dataclasses.dataclass(frozen=True, kw_only=True)
class SafetyStatus:
    """What the safety layer did (the SafetyFilter's ``safety_status`` port); immutable."""

    command: tuple = (0.0, 0.0, 0.0)  # the command passed on (body frame vx, vy, wz)
    stopped: bool = False  # the watchdog is commanding a stop now
    reason: str = ""  # why ("" | command_timeout | sensor_timeout | nonfinite_command)
    faults: dict = dataclasses.field(default_factory=dict)  # kind -> number of onsets
    stop_ticks: int = 0  # ticks on which the watchdog replaced the command by a stop
    clamped_ticks: int = 0  # ticks on which the limits changed the command
    ticks: int = 0

    def __deepcopy__(self, memo):
        return self


def clamp_command(command, limits: Go2Limits) -> tuple[np.ndarray, bool, bool]:
    """(safe command, was clamped, was non-finite). Wrong size or any non-finite entry -> zero."""
    v = np.asarray(command, float).reshape(-1)
    if v.shape != (3,):
        return np.zeros(3), False, True
    # Plain floats (this runs twice per 50 Hz tick): the same values as limits.clamp(v), whose
    # np.clip on a finite float is min(max(x, lo), hi).
    x, y, w = v.tolist()
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(w)):
        return np.zeros(3), False, True
    cx = min(max(x, limits.vx_min), limits.vx_max)
    cy = min(max(y, -limits.vy_max), limits.vy_max)
    cw = min(max(w, -limits.wz_max), limits.wz_max)
    return np.array([cx, cy, cw]), (cx != x or cy != y or cw != w), False


def watchdog_reason(now: float, last_command_time: float, last_frame_time: float | None,
                    config: SafetyConfig) -> str:
    """"" when fresh; else the reason to stop. ``last_frame_time`` None = not watched; a
    negative time means "never" (RgbdFrame's "no frame yet"): the frames are then as old as
    the run (its start, t = 0), so a camera that has not delivered within sensor_timeout_s of
    the start is a fault, and the first frame's own latency is not."""
    if not (math.isfinite(last_command_time) and now - last_command_time <= config.command_timeout_s):
        return COMMAND_TIMEOUT
    if last_frame_time is not None:
        if last_frame_time < 0:
            last_frame_time = 0.0
        if not math.isfinite(last_frame_time) or now - last_frame_time > config.sensor_timeout_s:
            return SENSOR_TIMEOUT
    return ""


def safety_update(status: SafetyStatus, *, command, now: float, command_time: float,
                  frame_time: float | None, limits: Go2Limits, config: SafetyConfig) -> SafetyStatus:
    """One watchdog tick: the next SafetyStatus (its ``command`` is what the robot gets)."""
    safe, clamped, nonfinite = clamp_command(command, limits)
    reason = watchdog_reason(now, command_time, frame_time, config)
    if not reason and nonfinite:
        reason = NONFINITE_COMMAND
    faults = dict(status.faults)
    if reason and reason != status.reason:  # count onsets
        faults[reason] = faults.get(reason, 0) + 1
    stopped = bool(reason)
    out = np.zeros(3) if stopped else safe
    return SafetyStatus(command=tuple(float(x) for x in out), stopped=stopped, reason=reason,
                        faults=faults, stop_ticks=status.stop_ticks + int(stopped),
                        clamped_ticks=status.clamped_ticks + int(clamped and not stopped),
                        ticks=status.ticks + 1)


class WallClockWatchdog:
    """The watchdog on the wall clock, for threads outside the Drake loop (the Go2 interface's
    sender, the emulator's sport service). ``feed()`` on every fresh input; ``expired()`` says
    whether it is older than ``timeout_s``; ``poll()`` also counts onsets in ``trips``.
    Not thread-safe by itself: its owner holds a lock."""

    def __init__(self, timeout_s: float, clock=time.monotonic):
        if not timeout_s > 0:
            raise ValueError(f"timeout_s must be > 0 (got {timeout_s})")
        self.timeout_s = float(timeout_s)
        self._clock = clock
        self._last = -math.inf
        self._tripped = False
        self.trips = 0

    @property
    def tripped(self) -> bool:
        """The latest poll() found it expired."""
        return self._tripped

    def feed(self, t: float | None = None) -> None:
        self._last = self._clock() if t is None else float(t)
        self._tripped = False

    def age(self, now: float | None = None) -> float:
        return (self._clock() if now is None else now) - self._last

    def expired(self, now: float | None = None) -> bool:
        return self.age(now) > self.timeout_s

    def poll(self, now: float | None = None) -> bool:
        """expired(), counting a trip on each onset."""
        e = self.expired(now)
        if e and not self._tripped:
            self.trips += 1
        self._tripped = e
        return e


class SafetyFilter(LeafSystem):
    """Clamp + watchdog between the navigator and the robot (works in sim and on hardware).

    Input ports:
      velocity_command_in (3-vector): the navigator's body-frame command.
      rgbd (RgbdFrame): the station's camera frames; their ``timestamp`` is watched (optional;
        unconnected = not watched).
      command_time (1-vector): time (Drake clock) the command was produced (optional;
        unconnected: the command, a held Drake port of the same process, is fresh at every tick;
        a stalled process is caught by the Go2 interface's wall-clock watchdog instead).
    Output ports:
      velocity_command (3-vector): the safe command (from state, updated every ``period``; with
        ``config.feedthrough`` the current input, clamped, gated by the watchdog state).
      safety_status (SafetyStatus).
    State: one abstract SafetyStatus.
    """

    def __init__(self, limits: Go2Limits, config: SafetyConfig | None = None):
        super().__init__()
        self._limits = limits
        self._config = config or SafetyConfig()
        self._command = self.DeclareVectorInputPort("velocity_command_in", 3)
        self._rgbd = self.DeclareAbstractInputPort("rgbd", AbstractValue.Make(RgbdFrame()))
        self._command_time = self.DeclareVectorInputPort("command_time", 1)
        self._status = self.DeclareAbstractState(AbstractValue.Make(SafetyStatus()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(self._config.period, 0.0, self._update)
        self.DeclareInitializationUnrestrictedUpdateEvent(self._update)
        state_only = {self.abstract_state_ticket(self._status)}
        command_prereqs = state_only | ({self.input_port_ticket(self._command.get_index())}
                                        if self._config.feedthrough else set())
        self.DeclareVectorOutputPort("velocity_command", 3, self._calc_command,
                                     prerequisites_of_calc=command_prereqs)
        self.DeclareAbstractOutputPort("safety_status", lambda: AbstractValue.Make(SafetyStatus()),
                                       self._calc_status, prerequisites_of_calc=state_only)

    def _update(self, context: Context, state: State) -> None:
        now = context.get_time()
        command = self._command.Eval(context) if self._command.HasValue(context) else np.zeros(3)
        command_time = float(self._command_time.Eval(context)[0]) \
            if self._command_time.HasValue(context) else now
        frame_time = None
        if self._config.check_sensor and self._rgbd.HasValue(context):
            frame_time = float(self._rgbd.Eval(context).timestamp)
        old = context.get_abstract_state(self._status).get_value()
        new = safety_update(old, command=command, now=now, command_time=command_time,
                            frame_time=frame_time, limits=self._limits, config=self._config)
        state.get_mutable_abstract_state(self._status).set_value(new)

    def _calc_command(self, context: Context, output: BasicVector) -> None:
        status = context.get_abstract_state(self._status).get_value()
        if self._config.feedthrough:
            if status.stopped or not self._command.HasValue(context):
                output.SetFromVector(np.zeros(3))
            else:
                output.SetFromVector(clamp_command(self._command.Eval(context), self._limits)[0])
            return
        output.SetFromVector(np.asarray(status.command))

    def _calc_status(self, context: Context, output: AbstractValue) -> None:
        output.set_value(context.get_abstract_state(self._status).get_value())


def AddSafetyFilter(builder: DiagramBuilder, limits: Go2Limits, config: SafetyConfig | None = None, *,
                    command: OutputPort | None = None, rgbd: OutputPort | None = None,
                    command_time: OutputPort | None = None, name: str = "safety") -> SafetyFilter:
    """Adds a SafetyFilter, connects the given sources, returns it (connect its
    ``velocity_command`` output to the robot)."""
    dut = builder.AddNamedSystem(name, SafetyFilter(limits, config))
    for port, source in (("velocity_command_in", command), ("rgbd", rgbd), ("command_time", command_time)):
        if source is not None:
            builder.Connect(source, dut.GetInputPort(port))
    return dut
