"""The Go2's L1 LiDAR on the robot: its PointCloud2 over DDS into a LidarScan (issue 17).

The Go2 publishes the L1's cloud as ``sensor_msgs/PointCloud2`` (unitree_sdk2py's
``sensor_msgs.msg.dds_.PointCloud2_``): by default ``rt/utlidar/cloud_deskewed``, deskewed into the
odometry frame O of the sport-mode state (``Go2LidarConfig.frame = "odom"``); the raw
``rt/utlidar/cloud`` is in the sensor's own frame (``frame = "sensor"``, with the mount of go2.yaml
``lidar:``). The topic names follow Unitree's Go2 ROS 2 interface and are config, not code.

:func:`decode_pointcloud2` is pure (the published layout: ``fields`` with name / offset / datatype /
count, ``point_step``, ``row_step``, ``is_bigendian``, ``data`` as bytes; x, y, z FLOAT32 or FLOAT64;
NaN points dropped; a malformed message is a ValueError naming the problem). :class:`Go2LidarLink`
holds the newest decoded cloud from the DDS thread (messages and decode failures counted, a cloud
over ``max_points`` refused); :class:`Go2LidarSource` is the Drake system: every ``period`` it turns
a newer cloud into a LidarScan in the base frame, with the odometry pose of that tick (the input
``X_WB``). What the collision monitor does with it is systems/control/collision_monitor.py.
"""

import dataclasses
import math
import threading
import time

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import Context, LeafSystem, State

from models.go2.params import LidarMount
from systems.types import LidarScan

LIDAR_TOPIC = "rt/utlidar/cloud_deskewed"
FRAMES = ("odom", "sensor")
_DTYPES = {7: "f4", 8: "f8"}  # sensor_msgs/PointField FLOAT32, FLOAT64


@dataclasses.dataclass(kw_only=True)
class Go2LidarConfig:
    enabled: bool = False  # the hardware station subscribes and exports ``lidar_scan``
    topic: str = LIDAR_TOPIC  # DDS topic of the PointCloud2
    frame: str = "odom"  # the cloud's frame: "odom" (the sport-mode odometry O) or "sensor" (go2.yaml lidar mount)
    world_from_odom: tuple = (0.0, 0.0, 0.0)  # (x, y, yaw rad) of O in W; the hardware station sets it from Go2SdkConfig
    period: float = 0.05  # s, how often the system looks for a newer cloud (20 Hz; the L1 gives ~11 Hz)
    max_points: int = 200_000  # a larger cloud is refused (counted), never decoded
    queue: int = 2  # DDS reader queue length

    def __post_init__(self):
        if self.frame not in FRAMES:
            raise ValueError(f"lidar frame {self.frame!r}: expected one of {', '.join(FRAMES)}")
        if not self.period > 0:
            raise ValueError(f"lidar period must be > 0 (got {self.period})")


def decode_pointcloud2(msg, max_points: int = 200_000) -> np.ndarray:
    """(N, 3) float64 finite x, y, z of a PointCloud2 message (any object with its fields)."""
    fields = {f.name: f for f in msg.fields}
    missing = [n for n in ("x", "y", "z") if n not in fields]
    if missing:
        raise ValueError(f"PointCloud2 without field(s) {', '.join(missing)}")
    n = int(msg.width) * int(msg.height)
    step = int(msg.point_step)
    if n < 0 or (step <= 0 and n > 0):
        raise ValueError(f"PointCloud2 point_step {step} for {n} points")
    if n > max_points:
        raise ValueError(f"PointCloud2 of {n} points is over the limit of {max_points}")
    if n == 0:
        return np.zeros((0, 3))
    data = bytes(msg.data) if not isinstance(msg.data, (bytes, bytearray, memoryview)) else bytes(msg.data)
    row_step = int(msg.row_step) or step * int(msg.width)
    if row_step < step * int(msg.width) or len(data) < row_step * (int(msg.height) - 1) + step * int(msg.width):
        raise ValueError(f"PointCloud2 data of {len(data)} bytes is short of {msg.height} rows of {msg.width} "
                         f"points ({step} bytes each, row_step {row_step})")
    order = ">" if msg.is_bigendian else "<"
    cols = []
    for name in ("x", "y", "z"):
        f = fields[name]
        if int(f.datatype) not in _DTYPES:
            raise ValueError(f"PointCloud2 field {name} has datatype {f.datatype} (expected FLOAT32 7 or FLOAT64 8)")
        size = 4 if int(f.datatype) == 7 else 8
        if int(f.offset) + size > step:
            raise ValueError(f"PointCloud2 field {name} at offset {f.offset} does not fit point_step {step}")
        cols.append((name, order + _DTYPES[int(f.datatype)], int(f.offset)))
    dt = np.dtype({"names": [c[0] for c in cols], "formats": [c[1] for c in cols],
                   "offsets": [c[2] for c in cols], "itemsize": step})
    rows = [np.frombuffer(data, dtype=dt, count=int(msg.width), offset=r * row_step) for r in range(int(msg.height))]
    pts = np.concatenate(rows) if len(rows) > 1 else rows[0]
    P = np.column_stack([pts["x"], pts["y"], pts["z"]]).astype(float)
    return P[np.all(np.isfinite(P), axis=1)]


def encode_pointcloud2(P: np.ndarray, *, frame_id: str = "odom", stamp_s: float = 0.0):
    """A PointCloud2_ (unitree_sdk2py's IDL type) of points (N, 3): x, y, z, intensity FLOAT32
    (point_step 16), little-endian, one row: what the DDS emulator (scripts/go2_emulator.py
    ``--lidar``) publishes; :func:`decode_pointcloud2` reads it back."""
    from unitree_sdk2py.idl.builtin_interfaces.msg.dds_ import Time_
    from unitree_sdk2py.idl.sensor_msgs.msg.dds_ import PointCloud2_, PointField_
    from unitree_sdk2py.idl.std_msgs.msg.dds_ import Header_

    P = np.asarray(P, np.float32).reshape(-1, 3)
    rec = np.zeros((len(P), 4), "<f4")
    rec[:, :3] = P
    fields = [PointField_(name=n, offset=4 * i, datatype=7, count=1) for i, n in enumerate(("x", "y", "z", "intensity"))]
    sec = int(math.floor(stamp_s))
    return PointCloud2_(header=Header_(stamp=Time_(sec=sec, nanosec=int((stamp_s - sec) * 1e9)), frame_id=frame_id),
                        height=1, width=len(P), fields=fields, is_bigendian=False, point_step=16,
                        row_step=16 * len(P), data=list(rec.tobytes()), is_dense=True)


def cloud_in_base(P: np.ndarray, frame: str, X_WB: np.ndarray, X_WO: np.ndarray, mount: LidarMount) -> np.ndarray:
    """The cloud's points in the base frame B: from the odometry frame O (p_B = X_WB^-1 X_WO p_O)
    or from the sensor frame (B's axes at the mount, p_B = p_BL + p_L)."""
    P = np.asarray(P, float)
    if frame == "sensor":
        return P + mount.p_BL()
    X_BO = np.linalg.inv(np.asarray(X_WB, float)) @ np.asarray(X_WO, float)
    return P @ X_BO[:3, :3].T + X_BO[:3, 3]


@dataclasses.dataclass(frozen=True)
class Go2LidarStats:
    messages: int = 0
    refused: int = 0  # malformed or over max_points (decode_pointcloud2's ValueError)
    last_error: str = ""


class Go2LidarLink:
    """The newest decoded cloud from the DDS thread. ``subscribe(handler)`` may be injected
    (tests); by default a ``ChannelSubscriber`` on ``config.topic`` (DDS initialised by the Go2 link)."""

    def __init__(self, config: Go2LidarConfig, *, subscribe=None, clock=time.monotonic):
        self._config = config
        self._clock = clock
        self._lock = threading.Lock()
        self._cloud: tuple | None = None  # (points (N, 3) in the cloud's frame, sequence number)
        self._seq = 0
        self._stats = Go2LidarStats()
        self._subscription = (subscribe or self._subscribe_sdk)(self.on_cloud)

    def _subscribe_sdk(self, handler):
        from unitree_sdk2py.core.channel import ChannelSubscriber
        from unitree_sdk2py.idl.sensor_msgs.msg.dds_ import PointCloud2_

        sub = ChannelSubscriber(self._config.topic, PointCloud2_)
        sub.Init(handler, self._config.queue)
        return sub

    def on_cloud(self, msg) -> None:
        try:
            P = decode_pointcloud2(msg, self._config.max_points)
        except Exception as e:  # noqa: BLE001 - a bad message is counted, never raised into the DDS thread
            with self._lock:
                self._stats = dataclasses.replace(self._stats, messages=self._stats.messages + 1,
                                                  refused=self._stats.refused + 1, last_error=str(e))
            return
        with self._lock:
            self._seq += 1
            self._cloud = (P, self._seq)
            self._stats = dataclasses.replace(self._stats, messages=self._stats.messages + 1)

    def latest(self) -> tuple | None:
        with self._lock:
            return self._cloud

    def stats(self) -> Go2LidarStats:
        with self._lock:
            return self._stats


@dataclasses.dataclass(frozen=True)
class _Held:
    scan: LidarScan
    seq: int

    def __deepcopy__(self, memo):
        return self


class Go2LidarSource(LeafSystem):
    """The L1's clouds as LidarScans.

    Input ports: X_WB (RigidTransform; the odometry pose, for clouds in frame O).
    Output ports: lidar_scan (LidarScan; timestamp < 0 before the first cloud).
    State: abstract [the latest scan and the link's sequence number it came from].
    """

    def __init__(self, link: Go2LidarLink, config: Go2LidarConfig, mount: LidarMount):
        super().__init__()
        self._link, self._config, self._mount = link, config, mount
        x, y, yaw = config.world_from_odom
        self._X_WO = np.eye(4)
        self._X_WO[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
        self._X_WO[:2, 3] = [x, y]
        self._X_WB = self.DeclareAbstractInputPort("X_WB", AbstractValue.Make(RigidTransform()))
        self._held = self.DeclareAbstractState(AbstractValue.Make(_Held(LidarScan(), 0)))
        self.DeclarePeriodicUnrestrictedUpdateEvent(config.period, 0.0, self._update)
        self.DeclareAbstractOutputPort("lidar_scan", lambda: AbstractValue.Make(LidarScan()), self._calc,
                                       {self.abstract_state_ticket(self._held)})

    @property
    def link(self) -> Go2LidarLink:
        return self._link

    def _update(self, context: Context, state: State) -> None:
        latest = self._link.latest()
        held = context.get_abstract_state(self._held).get_value()
        if latest is None or latest[1] == held.seq:
            return
        X_WB = self._X_WB.Eval(context).GetAsMatrix4()
        P = cloud_in_base(latest[0], self._config.frame, X_WB, self._X_WO, self._mount)
        scan = LidarScan(points_B=P.astype(np.float32), X_WB=X_WB, timestamp=context.get_time(), source="go2_utlidar")
        state.get_mutable_abstract_state(self._held).set_value(_Held(scan, latest[1]))

    def _calc(self, context: Context, output) -> None:
        output.set_value(context.get_abstract_state(self._held).get_value().scan)
