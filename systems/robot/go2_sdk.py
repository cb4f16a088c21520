"""The Go2 over the Unitree SDK 2 (Python): sport-mode velocity commands out, odometry in.

Optional extra ``go2`` (pyproject.toml): ``unitree-sdk2py-dimos`` (the ``unitree_sdk2py``
package) on ``cyclonedds``; imported lazily, so this module imports without them.

What the SDK offers and what this uses (read from the SDK's source):
  - ``SportClient`` (service "sport", API version 1.0.0.1): requests on DDS topic
    ``rt/api/sport/request`` (unitree_api Request_: header.identity.api_id + JSON parameter),
    replies on ``rt/api/sport/response``. Move = 1008, JSON {"x": vx, "y": vy, "z": wz},
    sent WITHOUT reply (``_CallNoReply``); StopMove = 1003, StandUp = 1004, Damp = 1001,
    BalanceStand = 1002 (with reply).
  - The sport-mode state topic ``rt/sportmodestate`` (unitree_go SportModeState_): position
    [x, y, z] in the robot's odometry frame (origin where the robot started), imu_state.rpy,
    velocity [vx, vy, vz], yaw_speed. THIS MODULE TAKES ``velocity`` AS EXPRESSED IN THE
    ODOMETRY FRAME (the emulator publishes it so); check this against the real robot's
    firmware before trusting base_velocity on hardware (only the planner's tracker reads it).
  - A writer's ``Write(sample, timeout)`` busy-waits (0.1 s steps) for a matched reader: with
    the robot gone, every SDK call blocks. So the Drake loop never calls the SDK: it posts the
    command to :class:`Go2Link`'s sender thread, which calls Move / StopMove at the command rate.

Safety (systems/control/safety.py): the sender thread runs a wall-clock watchdog: no fresh command from
the Drake loop within 0.3 s, or no sport-mode state within ``state_timeout_s`` (robot or its
link gone) -> StopMove (once per onset, counted). A zero command is sent as StopMove (once, on
the transition), and ``close()`` (also at interpreter exit) ends in StopMove.

DDS runs on loopback by default (``dds_config_xml("lo")``: the ``lo`` interface, multicast off,
unicast discovery of peers on 127.0.0.1): nothing leaves the machine. On the robot, pass the
interface wired to the Go2 (e.g. "eth0"); multicast may then stay on (``allow_multicast``).
"""

from __future__ import annotations

import atexit
import dataclasses
import math
import threading
import time

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import BasicVector, Context, LeafSystem, State

from models.go2.params import Go2Limits
from systems.control.safety import WallClockWatchdog, clamp_command

SPORT_STATE_TOPIC = "rt/sportmodestate"
DEFAULT_DOMAIN_ID = 0  # the Go2's DDS domain


# ------------------------------------------------------------------------------------------
# DDS set-up.

def dds_config_xml(interface: str = "lo", allow_multicast: bool = False,
                   peers: tuple[str, ...] = ("127.0.0.1",)) -> str:
    """A CycloneDDS configuration (what CYCLONEDDS_URI would hold) bound to one interface.

    Loopback has no multicast, so discovery is unicast to ``peers`` with automatic
    participant indices (up to 32 participants on the host)."""
    peer_xml = "".join(f'<Peer Address="{p}"/>' for p in peers)
    discovery = ("" if allow_multicast else
                 f"<Discovery><ParticipantIndex>auto</ParticipantIndex>"
                 f"<MaxAutoParticipantIndex>32</MaxAutoParticipantIndex><Peers>{peer_xml}</Peers></Discovery>")
    return ('<?xml version="1.0" encoding="UTF-8" ?><CycloneDDS><Domain Id="any"><General>'
            f'<Interfaces><NetworkInterface name="{interface}"/></Interfaces>'
            f'<AllowMulticast>{"true" if allow_multicast else "false"}</AllowMulticast></General>'
            f'{discovery}</Domain></CycloneDDS>')


_dds_lock = threading.Lock()
_dds_initialized: tuple | None = None


def init_dds(domain_id: int = DEFAULT_DOMAIN_ID, interface: str = "lo", allow_multicast: bool = False) -> None:
    """Initializes the SDK's channel factory (a process-wide singleton) with
    :func:`dds_config_xml`. Idempotent for the same arguments; other arguments are an error
    (the SDK cannot re-initialize)."""
    global _dds_initialized
    key = (int(domain_id), interface, bool(allow_multicast))
    with _dds_lock:
        if _dds_initialized is not None:
            if _dds_initialized != key:
                raise RuntimeError(f"DDS already initialized as {_dds_initialized}, asked for {key}")
            return
        try:
            from unitree_sdk2py.core import channel as sdk_channel
        except ImportError as e:
            raise ImportError("the Go2 path needs the optional extra 'go2' (unitree-sdk2py-dimos, "
                              "cyclonedds); see BUILD_NOTES.md") from e
        # The SDK's own init path, with our configuration in place of its template (which
        # also turns on tracing to /tmp/cdds.LOG).
        sdk_channel.ChannelConfigHasInterface = dds_config_xml("$__IF_NAME__$", allow_multicast)
        sdk_channel.ChannelFactoryInitialize(int(domain_id), interface)
        _dds_initialized = key


# ------------------------------------------------------------------------------------------
# Pure conversions.

@dataclasses.dataclass(frozen=True, kw_only=True)
class Go2State:
    """One sport-mode state sample, already in the world frame W."""

    X_WB: np.ndarray  # 4x4 base pose (B on the floor under the base centre)
    base_velocity: np.ndarray  # body-frame (vx, vy, wz)
    stamp: float  # s, robot clock
    received: float  # s, local monotonic clock at reception


def planar_X(x: float, y: float, yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    X = np.eye(4)
    X[:2, :2] = [[c, -s], [s, c]]
    X[:2, 3] = [x, y]
    return X


def state_to_world(position, rpy, velocity, yaw_speed: float, X_WO: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(X_WB 4x4, body-frame (vx, vy, wz)) from sport-mode odometry (frame O) and X_WO.

    The base pose is planar (x, y, yaw; B on the floor) as in the simulation station.
    """
    yaw_O = float(rpy[2])
    X_OB = planar_X(float(position[0]), float(position[1]), yaw_O)
    X_WB = np.asarray(X_WO, float) @ X_OB
    c, s = math.cos(yaw_O), math.sin(yaw_O)
    vx_O, vy_O = float(velocity[0]), float(velocity[1])
    v_B = np.array([c * vx_O + s * vy_O, -s * vx_O + c * vy_O, float(yaw_speed)])
    return X_WB, v_B


def world_to_state(X_WB: np.ndarray, v_B, X_WO: np.ndarray) -> tuple[list, list, list, float]:
    """Inverse of :func:`state_to_world`: (position, rpy, velocity (frame O), yaw_speed)."""
    X_OB = np.linalg.inv(np.asarray(X_WO, float)) @ np.asarray(X_WB, float)
    yaw = math.atan2(X_OB[1, 0], X_OB[0, 0])
    c, s = math.cos(yaw), math.sin(yaw)
    vx, vy, wz = (float(v) for v in v_B)
    return ([float(X_OB[0, 3]), float(X_OB[1, 3]), 0.0], [0.0, 0.0, yaw],
            [c * vx - s * vy, s * vx + c * vy, 0.0], wz)


def move_or_stop(command: np.ndarray, eps: float = 1e-4) -> str:
    """"move" or "stop" (a zero command is StopMove on the robot: it also ends the gait's drift)."""
    return "stop" if float(np.max(np.abs(command))) < eps else "move"


# ------------------------------------------------------------------------------------------
# The link (threads) and the LeafSystem.

@dataclasses.dataclass(kw_only=True)
class Go2SdkConfig:
    domain_id: int = DEFAULT_DOMAIN_ID  # DDS domain (the Go2 uses 0)
    interface: str = "lo"  # network interface for DDS ("lo" = loopback, the emulator)
    allow_multicast: bool = False  # multicast discovery (off on loopback)
    command_period: float = 0.02  # s, Move rate (50 Hz) and the Drake interface's update period
    command_timeout_s: float = 0.3  # s, sender watchdog: no fresh command from the Drake loop
    state_timeout_s: float = 0.3  # s, sender watchdog: no sport-mode state (robot / link gone)
    rpc_timeout_s: float = 0.1  # s, SportClient timeout (the SDK default, 1 s, would stall stops)
    stand_up_on_start: bool = False  # send StandUp + BalanceStand when the link opens
    world_from_odom: tuple = (0.0, 0.0, 0.0)  # (x, y, yaw rad): the odometry origin in W


@dataclasses.dataclass(frozen=True, kw_only=True)
class Go2LinkStats:
    moves: int = 0
    stops: int = 0  # StopMove calls
    faults: dict = dataclasses.field(default_factory=dict)  # command_timeout / state_timeout / rpc_error onsets
    stopped_reason: str = ""  # why the link is stopping now ("" = moving or idle)
    move_call_s: tuple = ()  # recent Move call durations (s), for the overhead figure


class Go2Link:
    """Owns the SDK objects and the sender thread. ``client`` / ``subscribe`` may be injected
    (tests); by default they are a ``SportClient`` and a ``ChannelSubscriber`` on
    ``rt/sportmodestate``."""

    def __init__(self, config: Go2SdkConfig, limits: Go2Limits, *, client=None, subscribe=None,
                 clock=time.monotonic):
        self._config = config
        self._limits = limits
        self._clock = clock
        self._lock = threading.Lock()
        self._command = np.zeros(3)
        self._cmd_dog = WallClockWatchdog(config.command_timeout_s, clock)
        self._state_dog = WallClockWatchdog(config.state_timeout_s, clock)
        self._state: Go2State | None = None
        self._moves = self._stops = 0
        self._faults: dict = {}
        self._reason = ""
        self._last_sent = ""  # "move" | "stop"
        self._move_times: list[float] = []
        self._X_WO = planar_X(*config.world_from_odom)
        self._closed = False
        if client is None:
            init_dds(config.domain_id, config.interface, config.allow_multicast)
            from unitree_sdk2py.go2.sport.sport_client import SportClient
            client = SportClient()
            client.SetTimeout(config.rpc_timeout_s)
            client.Init()
        self._client = client
        if subscribe is None:
            subscribe = self._subscribe_sdk
        self._subscription = subscribe(self._on_state)
        if config.stand_up_on_start:
            self._client.StandUp()
            self._client.BalanceStand()
        self._thread = threading.Thread(target=self._run, name="go2_sender", daemon=True)
        self._thread.start()
        atexit.register(self.close)

    @staticmethod
    def _subscribe_sdk(handler):
        from unitree_sdk2py.core.channel import ChannelSubscriber
        from unitree_sdk2py.idl.unitree_go.msg.dds_ import SportModeState_
        sub = ChannelSubscriber(SPORT_STATE_TOPIC, SportModeState_)
        sub.Init(handler, 10)
        return sub

    # --- inputs from the DDS thread and the Drake loop.
    def _on_state(self, msg) -> None:
        X_WB, v_B = state_to_world(msg.position, msg.imu_state.rpy, msg.velocity, msg.yaw_speed, self._X_WO)
        now = self._clock()
        state = Go2State(X_WB=X_WB, base_velocity=v_B, stamp=msg.stamp.sec + 1e-9 * msg.stamp.nanosec,
                         received=now)
        with self._lock:
            self._state = state
            self._state_dog.feed(now)

    def post_command(self, command) -> None:
        """The Drake loop's newest command (clamped; non-finite -> zero)."""
        safe, _, _ = clamp_command(command, self._limits)
        with self._lock:
            self._command = safe
            self._cmd_dog.feed()

    def latest_state(self) -> Go2State | None:
        with self._lock:
            return self._state

    def stats(self) -> Go2LinkStats:
        with self._lock:
            return Go2LinkStats(moves=self._moves, stops=self._stops, faults=dict(self._faults),
                                stopped_reason=self._reason, move_call_s=tuple(self._move_times[-200:]))

    # --- the sender thread.
    def _decide(self) -> tuple[str, np.ndarray]:
        with self._lock:
            reason = ""
            for kind, dog in (("command_timeout", self._cmd_dog), ("state_timeout", self._state_dog)):
                was = dog.tripped
                if dog.poll():
                    reason = reason or kind
                    if not was:
                        self._faults[kind] = self._faults.get(kind, 0) + 1
            self._reason = reason
            command = self._command.copy()
        if reason:
            return "stop", np.zeros(3)
        return move_or_stop(command), command

    def step(self) -> str:
        """One sender tick (the thread calls this every command_period; tests call it directly)."""
        action, command = self._decide()
        try:
            if action == "move":
                t0 = time.perf_counter()
                code = self._client.Move(float(command[0]), float(command[1]), float(command[2]))
                dt = time.perf_counter() - t0
                with self._lock:
                    self._moves += 1
                    self._move_times.append(dt)
                    del self._move_times[:-1000]
                if code not in (0, None):
                    self._count("rpc_error")
                self._last_sent = "move"
            elif self._last_sent != "stop":  # StopMove once per transition
                self._client.StopMove()
                with self._lock:
                    self._stops += 1
                self._last_sent = "stop"
        except Exception:  # noqa: BLE001 - a failing SDK call must not kill the sender
            self._count("rpc_error")
            self._last_sent = ""
        return action

    def _count(self, kind: str) -> None:
        with self._lock:
            self._faults[kind] = self._faults.get(kind, 0) + 1

    def _run(self) -> None:
        period = self._config.command_period
        next_t = time.monotonic()
        while not self._closed:
            self.step()
            next_t += period
            time.sleep(max(0.0, next_t - time.monotonic()))
            if time.monotonic() - next_t > 1.0:
                next_t = time.monotonic()

    def close(self) -> None:
        """Stops the sender and ends in StopMove (idempotent)."""
        if self._closed:
            return
        self._closed = True
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout=1.0)
        try:
            self._client.StopMove()
            with self._lock:
                self._stops += 1
        except Exception:  # noqa: BLE001
            pass
        if self._subscription is not None and hasattr(self._subscription, "Close"):
            try:
                self._subscription.Close()
            except Exception:  # noqa: BLE001
                pass


@dataclasses.dataclass(frozen=True, kw_only=True)
class Go2InterfaceStatus:
    """The Go2 interface's ``go2_status`` port."""

    has_state: bool = False  # a sport-mode state was received
    state_age_s: float = math.inf  # wall-clock age of the newest state at the last update
    moves: int = 0
    stops: int = 0
    faults: dict = dataclasses.field(default_factory=dict)
    stopped_reason: str = ""

    def __deepcopy__(self, memo):
        return self


@dataclasses.dataclass(frozen=True, kw_only=True)
class _Snapshot:
    X_WB: np.ndarray = dataclasses.field(default_factory=lambda: np.eye(4))
    base_velocity: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))
    status: Go2InterfaceStatus = dataclasses.field(default_factory=Go2InterfaceStatus)

    def __deepcopy__(self, memo):
        return self


class Go2Interface(LeafSystem):
    """The Go2 over the SDK, as a Drake system (like Drake's LCM interface systems, it talks to
    the outside world; everything the rest of the diagram reads is in its Context).

    Input ports:
      velocity_command (3-vector): body-frame (vx, vy, wz); posted to the sender every period.
    Output ports:
      X_WB (RigidTransform): base pose from the sport-mode state (odometry, mapped into W).
      base_velocity (3-vector): body-frame (vx, vy, wz).
      go2_status (Go2InterfaceStatus).
    State: one abstract snapshot of the newest sport-mode state, taken every command_period.
    """

    def __init__(self, link: Go2Link, config: Go2SdkConfig):
        super().__init__()
        self._link = link
        self._config = config
        self._command = self.DeclareVectorInputPort("velocity_command", 3)
        self._snap = self.DeclareAbstractState(AbstractValue.Make(_Snapshot()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(config.command_period, 0.0, self._update)
        self.DeclareInitializationUnrestrictedUpdateEvent(self._update)
        state_only = {self.abstract_state_ticket(self._snap)}
        self.DeclareAbstractOutputPort("X_WB", lambda: AbstractValue.Make(RigidTransform()), self._calc_X_WB,
                                       prerequisites_of_calc=state_only)
        self.DeclareVectorOutputPort("base_velocity", 3, self._calc_velocity, prerequisites_of_calc=state_only)
        self.DeclareAbstractOutputPort("go2_status", lambda: AbstractValue.Make(Go2InterfaceStatus()),
                                       self._calc_status, prerequisites_of_calc=state_only)

    @property
    def link(self) -> Go2Link:
        return self._link

    def _update(self, context: Context, state: State) -> None:
        if self._command.HasValue(context):
            self._link.post_command(self._command.Eval(context))
        old = context.get_abstract_state(self._snap).get_value()
        s = self._link.latest_state()
        st = self._link.stats()
        age = (time.monotonic() - s.received) if s is not None else math.inf
        status = Go2InterfaceStatus(has_state=s is not None, state_age_s=age, moves=st.moves, stops=st.stops,
                                    faults=st.faults, stopped_reason=st.stopped_reason)
        new = _Snapshot(X_WB=s.X_WB if s is not None else old.X_WB,
                        base_velocity=s.base_velocity if s is not None else old.base_velocity, status=status)
        state.get_mutable_abstract_state(self._snap).set_value(new)

    def _calc_X_WB(self, context: Context, output: AbstractValue) -> None:
        X = context.get_abstract_state(self._snap).get_value().X_WB
        output.set_value(RigidTransform(RotationMatrix.MakeZRotation(math.atan2(X[1, 0], X[0, 0])),
                                        [X[0, 3], X[1, 3], 0.0]))

    def _calc_velocity(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(context.get_abstract_state(self._snap).get_value().base_velocity)

    def _calc_status(self, context: Context, output: AbstractValue) -> None:
        output.set_value(context.get_abstract_state(self._snap).get_value().status)
