"""The RealSense source of the hardware station: RGB-D frames through pyrealsense2's own API.

Optional extra ``realsense`` (pyrealsense2, imported lazily). Three sources, one read path
(``rs.align`` depth -> colour, intrinsics from the colour stream profile, depth units from the
depth sensor), all giving this project's :class:`~systems.types.RgbdFrame` (rgb uint8 HxWx3,
depth float32 metres with 0 = invalid, labels int32):

- ``live``: a D435i through ``rs.pipeline`` (depth z16 + colour rgb8, 640x480 at 30 fps).
- ``bag``: a ``.bag`` recording (``rs.config.enable_device_from_file``, no real-time pacing
  unless asked).
- ``software``: an ``rs.software_device`` fed with frames (tests, and the Go2 emulator:
  scripts/go2_emulator.py publishes its rendered colour + depth on the DDS topic
  ``rt/emulator/rgbd`` (:func:`frame_msg_type`, CDR on the same loopback DDS as the Go2), and
  :class:`DdsFrameFeed` pushes each into the software device).

Labels: a camera gives none, so a hardware frame has an EMPTY (0x0) label image; the Mapper
then counts ``label_shape_mismatch`` and maps geometry only, and a hardware run needs a real
segmenter (an open-vocabulary one; none ships with this project). The emulator also sends its
renderer's ground-truth labels (a simulation-only channel, like the station's gt_ ports), and
the software feed attaches them to the frame with the same frame number, so an emulated
episode uses the "ground_truth" segmenter exactly as a simulation run does.
"""


import base64
import dataclasses
import functools
import math
import threading
import time

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import Context, LeafSystem, State

from systems.types import RgbdFrame

FRAME_TOPIC = "rt/emulator/rgbd"
DEPTH_SCALE = 0.001  # m per z16 unit, the D435's default


def _rs():
    try:
        import pyrealsense2 as rs
    except ImportError as e:
        raise ImportError("the RealSense source needs the optional extra 'realsense' (pyrealsense2)") from e
    return rs


# ------------------------------------------------------------------------------------------
# The emulator's frame message (CDR over DDS). The pixel blocks travel as base64 ``string``s:
# cyclonedds-python serializes a sequence<uint8> element by element (~90 ms for 640x480
# colour) and cannot build an XTypes type object for a ``bytes`` field; a base64 string costs
# ~10 ms to encode and ~8 ms to decode at 640x480 (a quarter of that at 320x240).

@functools.cache
def frame_msg_type():
    import dataclasses as dc

    from cyclonedds.idl import IdlStruct
    from cyclonedds.idl import types as t

    @dc.dataclass
    class RgbdFrameMsg(IdlStruct, typename="schrodinger_nav.msg.RgbdFrame_"):
        stamp: t.float64  # s, emulator sim time of the render
        frame_number: t.uint32
        width: t.uint16
        height: t.uint16
        fx: t.float64
        fy: t.float64
        cx: t.float64
        cy: t.float64
        depth_scale: t.float64  # m per depth unit
        rgb: str  # base64 of H*W*3 uint8, row-major
        depth: str  # base64 of H*W uint16 (z16, little-endian), 0 = invalid
        labels: str  # base64 of H*W int32 ground-truth labels (emulator only), or ""

    return RgbdFrameMsg


def encode_frame(frame: RgbdFrame, frame_number: int, *, with_labels: bool = True, depth_scale: float = DEPTH_SCALE):
    """An RgbdFrame (simulated) -> the DDS message. Depth in metres -> z16 (invalid / out of
    range -> 0)."""
    depth = np.asarray(frame.depth, np.float32)
    units = np.where(np.isfinite(depth) & (depth > 0), np.round(depth / depth_scale), 0)
    z16 = np.clip(units, 0, 65535).astype(np.uint16)
    h, w = depth.shape
    rgb = np.ascontiguousarray(frame.rgb, np.uint8)
    if rgb.shape != (h, w, 3):
        raise ValueError(f"encode_frame: colour {rgb.shape} does not match depth {(h, w)}")
    labels = ""
    if with_labels and np.asarray(frame.labels).shape == (h, w):
        labels = _b64(np.ascontiguousarray(frame.labels, "<i4"))
    K = np.asarray(frame.K, float)
    return frame_msg_type()(stamp=float(frame.timestamp), frame_number=int(frame_number) & 0xFFFFFFFF,
                            width=w, height=h, fx=K[0, 0], fy=K[1, 1], cx=K[0, 2], cy=K[1, 2],
                            depth_scale=depth_scale, rgb=_b64(rgb), depth=_b64(z16.astype("<u2")), labels=labels)


def _b64(a: np.ndarray) -> str:
    return base64.b64encode(a.tobytes()).decode("ascii")


def decode_frame(msg) -> dict:
    """The DDS message -> arrays (rgb HxWx3 uint8, depth_z16 HxW uint16, labels HxW int32 or
    None, K 3x3). Raises ValueError on inconsistent sizes."""
    h, w = int(msg.height), int(msg.width)
    try:
        rgb, depth, lab = (base64.b64decode(x, validate=True) for x in (msg.rgb, msg.depth, msg.labels))
    except (ValueError, TypeError) as e:
        raise ValueError(f"frame message {msg.frame_number}: bad base64 ({e})") from None
    if len(rgb) != h * w * 3 or len(depth) != h * w * 2:
        raise ValueError(f"frame message {msg.frame_number}: sizes do not match {w}x{h}")
    labels = None
    if len(lab) == h * w * 4:
        labels = np.frombuffer(lab, "<i4").reshape(h, w).astype(np.int32)
    K = np.array([[msg.fx, 0.0, msg.cx], [0.0, msg.fy, msg.cy], [0.0, 0.0, 1.0]])
    return dict(rgb=np.frombuffer(rgb, np.uint8).reshape(h, w, 3),
                depth_z16=np.frombuffer(depth, "<u2").reshape(h, w).astype(np.uint16), labels=labels, K=K,
                stamp=float(msg.stamp), frame_number=int(msg.frame_number), depth_scale=float(msg.depth_scale))


# ------------------------------------------------------------------------------------------
# pyrealsense2 read path (shared by all sources).

def intrinsics_matrix(intr) -> np.ndarray:
    """3x3 K from ``rs.intrinsics`` (fx, fy, ppx, ppy)."""
    return np.array([[intr.fx, 0.0, intr.ppx], [0.0, intr.fy, intr.ppy], [0.0, 0.0, 1.0]])


def frameset_to_arrays(frames, align, depth_scale: float) -> dict | None:
    """An ``rs.composite_frame`` -> aligned arrays (rgb, depth metres float32, K, frame number),
    or None if it lacks colour or depth. Depth is aligned to the colour stream by ``align``."""
    aligned = align.process(frames)
    color, depth = aligned.get_color_frame(), aligned.get_depth_frame()
    if not color or not depth:
        return None
    intr = color.get_profile().as_video_stream_profile().get_intrinsics()
    rgb = np.asanyarray(color.get_data())
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"colour frame of shape {rgb.shape}: expected rgb8")
    z = np.asanyarray(depth.get_data()).astype(np.float32) * np.float32(depth_scale)
    return dict(rgb=np.array(rgb, np.uint8), depth=z, K=intrinsics_matrix(intr),
                frame_number=int(color.get_frame_number()), device_timestamp_ms=float(color.get_timestamp()))


class SoftwareCamera:
    """An ``rs.software_device`` with a depth and a colour sensor: :meth:`push` frames in,
    :meth:`poll` reads them back through a syncer and ``rs.align`` (pyrealsense2's own API)."""

    def __init__(self, width: int, height: int, K: np.ndarray, fps: int = 30, depth_scale: float = DEPTH_SCALE):
        rs = _rs()
        self._rs = rs
        self.width, self.height, self.depth_scale = int(width), int(height), float(depth_scale)
        self._dev = rs.software_device()
        self._depth_sensor = self._dev.add_sensor("Depth")
        self._color_sensor = self._dev.add_sensor("Color")
        intr = rs.intrinsics()
        intr.width, intr.height = self.width, self.height
        intr.fx, intr.fy, intr.ppx, intr.ppy = float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])
        intr.model = rs.distortion.none
        intr.coeffs = [0.0] * 5
        self._profiles = {}
        for name, sensor, stype, fmt, bpp, uid in (
                ("depth", self._depth_sensor, rs.stream.depth, rs.format.z16, 2, 0),
                ("color", self._color_sensor, rs.stream.color, rs.format.rgb8, 3, 1)):
            vs = rs.video_stream()
            vs.type, vs.index, vs.uid = stype, 0, uid
            vs.width, vs.height, vs.fps, vs.bpp, vs.fmt = self.width, self.height, int(fps), bpp, fmt
            vs.intrinsics = intr
            self._profiles[name] = sensor.add_video_stream(vs)
        self._depth_sensor.add_read_only_option(rs.option.depth_units, self.depth_scale)
        # Colour and depth come from one renderer: identity extrinsics (align is a resample).
        identity = rs.extrinsics()
        identity.rotation = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]  # default is all zeros
        identity.translation = [0.0, 0.0, 0.0]
        self._profiles["depth"].register_extrinsics_to(self._profiles["color"], identity)
        self._dev.create_matcher(rs.matchers.dlr_c)
        self._sync = rs.syncer()
        self._depth_sensor.open(self._profiles["depth"])
        self._color_sensor.open(self._profiles["color"])
        self._depth_sensor.start(self._sync)
        self._color_sensor.start(self._sync)
        self._align = rs.align(rs.stream.color)
        self._keep: list = []  # pixel buffers must outlive the frames that point at them

    def push(self, rgb: np.ndarray, depth_z16: np.ndarray, frame_number: int, timestamp_ms: float) -> None:
        rs = self._rs
        rgb = np.ascontiguousarray(rgb, np.uint8)
        z16 = np.ascontiguousarray(depth_z16, np.uint16)
        if rgb.shape != (self.height, self.width, 3) or z16.shape != (self.height, self.width):
            raise ValueError(f"push: expected {self.width}x{self.height} frames, got {rgb.shape} / {z16.shape}")
        self._keep = (self._keep + [rgb, z16])[-8:]
        for sensor, name, pixels, bpp in ((self._depth_sensor, "depth", z16, 2), (self._color_sensor, "color", rgb, 3)):
            f = rs.software_video_frame()
            f.pixels = pixels
            f.bpp = bpp
            f.stride = self.width * bpp
            f.timestamp = float(timestamp_ms)
            f.domain = rs.timestamp_domain.hardware_clock
            f.frame_number = int(frame_number)
            f.profile = self._profiles[name].as_video_stream_profile()
            if name == "depth":
                f.depth_units = self.depth_scale  # align reads the units from the frame
            sensor.on_video_frame(f)

    def poll(self, timeout_ms: int = 0) -> dict | None:
        """The newest aligned frame, or None. ``timeout_ms`` > 0 waits that long for one."""
        frames = None
        if timeout_ms > 0:
            ok, fs = self._sync.try_wait_for_frames(int(timeout_ms))
            frames = fs if ok else None
        else:
            fs = self._sync.poll_for_frames()
            frames = fs if fs else None
        if frames is None:
            return None
        return frameset_to_arrays(frames, self._align, self.depth_scale)

    def close(self) -> None:
        for sensor in (self._depth_sensor, self._color_sensor):
            try:
                sensor.stop()
                sensor.close()
            except Exception:  # noqa: BLE001
                pass


class PipelineCamera:
    """A live D435(i) or a ``.bag`` file through ``rs.pipeline`` (written against the real API,
    not exercised here: no device in this sandbox)."""

    def __init__(self, bag_path: str = "", width: int = 640, height: int = 480, fps: int = 30,
                 serial: str = "", realtime_playback: bool = True):
        rs = _rs()
        self._pipe = rs.pipeline()
        cfg = rs.config()
        if bag_path:
            cfg.enable_device_from_file(bag_path, repeat_playback=False)
        else:
            if serial:
                cfg.enable_device(serial)
            cfg.enable_stream(rs.stream.depth, width, height, rs.format.z16, fps)
            cfg.enable_stream(rs.stream.color, width, height, rs.format.rgb8, fps)
        profile = self._pipe.start(cfg)
        if bag_path:
            profile.get_device().as_playback().set_real_time(realtime_playback)
        self.depth_scale = float(profile.get_device().first_depth_sensor().get_depth_scale())
        self._align = rs.align(rs.stream.color)

    def poll(self, timeout_ms: int = 0) -> dict | None:
        if timeout_ms > 0:
            ok, fs = self._pipe.try_wait_for_frames(int(timeout_ms))
            frames = fs if ok else None
        else:
            fs = self._pipe.poll_for_frames()
            frames = fs if fs else None
        return None if frames is None else frameset_to_arrays(frames, self._align, self.depth_scale)

    def close(self) -> None:
        try:
            self._pipe.stop()
        except Exception:  # noqa: BLE001
            pass


class DdsFrameFeed:
    """Subscribes to the emulator's frame topic and pushes each frame into a SoftwareCamera
    (created on the first frame, with its size and intrinsics). ``poll`` reads back through
    pyrealsense2 and attaches the emulator's labels (matched by frame number)."""

    def __init__(self, topic: str = FRAME_TOPIC):
        from unitree_sdk2py.core.channel import ChannelSubscriber  # DDS must be initialized (init_dds)
        self._lock = threading.Lock()
        self._camera: SoftwareCamera | None = None
        self._labels: dict[int, np.ndarray] = {}
        self.received = 0
        self.errors = 0
        self.convert_s: list[float] = []
        self._sub = ChannelSubscriber(topic, frame_msg_type())
        self._sub.Init(self._on_msg, 2)

    def _on_msg(self, msg) -> None:
        try:
            d = decode_frame(msg)
            with self._lock:
                if self._camera is None or (self._camera.width, self._camera.height) != d["rgb"].shape[1::-1]:
                    self._camera = SoftwareCamera(d["rgb"].shape[1], d["rgb"].shape[0], d["K"],
                                                  depth_scale=d["depth_scale"])
                if d["labels"] is not None:
                    self._labels.pop(d["frame_number"], None)
                    self._labels[d["frame_number"]] = d["labels"]
                    while len(self._labels) > 4:  # oldest by arrival (a restarted emulator counts from 1 again)
                        del self._labels[next(iter(self._labels))]
                self._camera.push(d["rgb"], d["depth_z16"], d["frame_number"], 1e3 * d["stamp"])
                self.received += 1
        except Exception:  # noqa: BLE001 - a bad message is counted, not fatal
            self.errors += 1

    def poll(self, timeout_ms: int = 0) -> dict | None:
        with self._lock:
            if self._camera is None:
                return None
            t0 = time.perf_counter()
            out = self._camera.poll(timeout_ms)
            if out is not None:
                out["labels"] = self._labels.get(out["frame_number"])
                self.convert_s = (self.convert_s + [time.perf_counter() - t0])[-1000:]
            return out

    def close(self) -> None:
        try:
            self._sub.Close()
        except Exception:  # noqa: BLE001
            pass
        if self._camera is not None:
            self._camera.close()


# ------------------------------------------------------------------------------------------
# The Drake system.

def arrays_to_rgbd(d: dict, X_WC: np.ndarray, timestamp: float, source: str = "realsense") -> RgbdFrame:
    """Read-back arrays -> RgbdFrame (depth metres, 0 = invalid; labels 0x0 unless given)."""
    depth = np.where(np.isfinite(d["depth"]) & (d["depth"] > 0), d["depth"], 0).astype(np.float32)
    labels = d.get("labels")
    labels = np.zeros((0, 0), np.int32) if labels is None else np.asarray(labels, np.int32)
    return RgbdFrame(rgb=d["rgb"], depth=depth, labels=labels, K=np.asarray(d["K"], float),
                     X_WC=np.asarray(X_WC, float), timestamp=float(timestamp), source=source)


@dataclasses.dataclass(kw_only=True)
class RealSenseConfig:
    source: str = "software_dds"  # "live" | "bag" | "software_dds" (the emulator's frames)
    bag_path: str = ""  # for source "bag"
    serial: str = ""  # for source "live": a device serial, "" = the first one
    width: int = 640  # px, live stream size (the D435i's 640x480)
    height: int = 480
    fps: int = 30
    poll_period: float = 1.0 / 30  # s, how often the Drake system polls for a new frame


class RealSenseSource(LeafSystem):
    """Polls a camera (SoftwareCamera feed / PipelineCamera) every ``poll_period`` and holds the
    newest frame as an RgbdFrame stamped with the Drake time of its arrival, its X_WC from the
    base pose and the camera mount. A camera that stops leaves the timestamp old: the safety
    layer's sensor watchdog then stops the robot.

    Input ports: X_WB (RigidTransform).
    Output ports: rgbd (RgbdFrame).
    State: the newest frame (abstract).
    """

    def __init__(self, camera, X_BC: np.ndarray, config: RealSenseConfig | None = None):
        super().__init__()
        self._camera = camera
        self._X_BC = np.asarray(X_BC, float)
        self._config = config or RealSenseConfig()
        self._X_WB = self.DeclareAbstractInputPort("X_WB", AbstractValue.Make(RigidTransform()))
        self._frame = self.DeclareAbstractState(AbstractValue.Make(RgbdFrame()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(self._config.poll_period, 0.0, self._update)
        self.DeclareAbstractOutputPort("rgbd", lambda: AbstractValue.Make(RgbdFrame()), self._calc,
                                       prerequisites_of_calc={self.abstract_state_ticket(self._frame)})

    @property
    def camera(self):
        return self._camera

    def _update(self, context: Context, state: State) -> None:
        d = self._camera.poll(0)
        if d is None:
            return
        X_WB = self._X_WB.Eval(context).GetAsMatrix4() if self._X_WB.HasValue(context) else np.eye(4)
        frame = arrays_to_rgbd(d, X_WB @ self._X_BC, context.get_time())
        state.get_mutable_abstract_state(self._frame).set_value(frame)

    def _calc(self, context: Context, output: AbstractValue) -> None:
        output.set_value(context.get_abstract_state(self._frame).get_value())


def make_camera(config: RealSenseConfig):
    """The camera object for ``config.source`` (DDS must be initialized for software_dds)."""
    if config.source == "software_dds":
        return DdsFrameFeed()
    if config.source == "bag":
        if not config.bag_path:
            raise ValueError("RealSenseConfig.source 'bag' needs bag_path")
        return PipelineCamera(bag_path=config.bag_path)
    if config.source == "live":
        return PipelineCamera(width=config.width, height=config.height, fps=config.fps, serial=config.serial)
    raise ValueError(f"RealSenseConfig.source {config.source!r}: expected live | bag | software_dds")
