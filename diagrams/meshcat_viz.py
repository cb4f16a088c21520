"""Meshcat visualisation of the navigation station, and a self-contained HTML replay.

- :func:`MakeLocalMeshcat`: a Meshcat server bound to localhost only.
- :func:`AddMeshcatVisualization`: a ``MeshcatVisualizer`` of the illustration geometry (the
  scene in its category colours, scenes/drake_scene.py, and the Go2) plus a
  :class:`CameraFrustumVisualizer` drawing the head camera's view frustum as line segments
  that follow the camera over time.
- :class:`MeshcatRecorder`: start recording before the simulation, then ``save(path)``
  publishes the recording as an animation and writes ``meshcat.StaticHtml()`` (the page embeds
  the viewer's JavaScript and all geometry: it replays offline, e.g. from file://).
- :func:`recorded_animations` / :func:`visibility_tracks`: read the animation back out of such a
  page (the ``set_animation`` command it embeds, msgpack in base64), e.g. to check when each
  navigator layer is visible in the replay (tests/test_replay_layers.py).
"""

import base64
import math
import re
import struct
from pathlib import Path

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import (
    Meshcat,
    MeshcatParams,
    MeshcatVisualizer,
    MeshcatVisualizerParams,
    Rgba,
    Role,
    SceneGraph,
)
from pydrake.math import RigidTransform
from pydrake.systems.framework import Context, DiagramBuilder, LeafSystem, OutputPort

FRUSTUM_PATH = "/camera_frustum"


def MakeLocalMeshcat(port: int | None = None) -> Meshcat:
    """A Meshcat server listening on localhost only (never on external interfaces)."""
    params = MeshcatParams()
    params.host = "localhost"
    if port is not None:
        params.port = int(port)
    return Meshcat(params)


def frustum_segments(K: np.ndarray, width: int, height: int, length: float) -> tuple[np.ndarray, np.ndarray]:
    """Start and end points (3 x 8) of a pinhole frustum in the camera frame C (z forward):
    four rays from the optical centre to the image corners at depth ``length``, and the
    rectangle joining them."""
    xs = np.array([0.0, width, width, 0.0])
    ys = np.array([0.0, 0.0, height, height])
    corners = np.stack([(xs - K[0, 2]) / K[0, 0] * length, (ys - K[1, 2]) / K[1, 1] * length,
                        np.full(4, length)])
    start = np.concatenate([np.zeros((3, 4)), corners], axis=1)
    end = np.concatenate([corners, np.roll(corners, -1, axis=1)], axis=1)
    return start, end


class CameraFrustumVisualizer(LeafSystem):
    """Draws the camera frustum in Meshcat and moves it with the camera (recorded over time).

    Input ports: X_WC (RigidTransform of the camera frame)
    """

    def __init__(self, meshcat: Meshcat, *, K: np.ndarray, width: int, height: int,
                 length: float = 1.0, publish_period: float = 0.05, path: str = FRUSTUM_PATH,
                 rgba: Rgba = Rgba(1.0, 0.45, 0.0, 1.0)):
        super().__init__()
        self._meshcat = meshcat
        self._path = path
        self._segments = frustum_segments(np.asarray(K, float), width, height, length)
        self._rgba = rgba
        self._X_WC = self.DeclareAbstractInputPort("X_WC", AbstractValue.Make(RigidTransform()))
        self.DeclareInitializationPublishEvent(self._initialize)
        self.DeclarePeriodicPublishEvent(publish_period, 0.0, self._publish)

    def _initialize(self, context: Context):
        start, end = self._segments
        self._meshcat.SetLineSegments(self._path, start, end, 2.0, self._rgba)
        self._publish(context)

    def _publish(self, context: Context):
        self._meshcat.SetTransform(self._path, self._X_WC.Eval(context), context.get_time())


def AddMeshcatVisualization(builder: DiagramBuilder, scene_graph: SceneGraph, meshcat: Meshcat, *,
                            X_WC_port: OutputPort | None = None, K: np.ndarray | None = None,
                            width: int = 640, height: int = 480, frustum_length: float = 1.0,
                            publish_period: float = 0.05) -> MeshcatVisualizer:
    """Adds the illustration-geometry visualizer and (if ``X_WC_port`` and ``K`` are given) the
    camera frustum. Returns the MeshcatVisualizer."""
    params = MeshcatVisualizerParams()
    params.role = Role.kIllustration
    params.publish_period = publish_period
    params.prefix = "station"
    visualizer = MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat, params)
    if X_WC_port is not None and K is not None:
        frustum = builder.AddNamedSystem("camera_frustum_visualizer", CameraFrustumVisualizer(
            meshcat, K=K, width=width, height=height, length=frustum_length,
            publish_period=publish_period))
        builder.Connect(X_WC_port, frustum.GetInputPort("X_WC"))
    return visualizer


def look_at_scene(meshcat: Meshcat, floor_min, floor_max) -> None:
    """Points Meshcat's camera steeply down at the floor (the replay's first view) and hides
    Meshcat's ground grid (it would z-fight with the floor at z = 0)."""
    (x0, y0), (x1, y1) = floor_min, floor_max
    c = np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0])
    span = max(x1 - x0, y1 - y0, 1.0)
    eye = c + np.array([-0.05 * span, -0.55 * span, 1.05 * span])
    meshcat.SetCameraPose(eye, c)
    meshcat.SetProperty("/Grid", "visible", False)


class MeshcatRecorder:
    """Records a Meshcat session into a self-contained HTML replay.

    Usage: ``rec = MeshcatRecorder(meshcat, fps)``; ``rec.start()``; simulate; ``rec.save(path)``.
    (A thin helper over Meshcat's own recording; the recording lives in the Meshcat object.)
    """

    def __init__(self, meshcat: Meshcat, frames_per_second: float = 20.0):
        if not (math.isfinite(frames_per_second) and frames_per_second > 0):
            raise ValueError(f"frames_per_second must be > 0 (got {frames_per_second})")
        self.meshcat = meshcat
        self.frames_per_second = float(frames_per_second)

    def start(self) -> None:
        self.meshcat.StartRecording(frames_per_second=self.frames_per_second,
                                    set_visualizations_while_recording=True)

    def publish(self) -> None:
        """Stops the recording and publishes it to the connected browsers as an animation."""
        self.meshcat.StopRecording()
        self.meshcat.PublishRecording()

    def save(self, path: str | Path) -> Path:
        """Stops the recording, publishes it as an animation and writes the static HTML."""
        self.publish()
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(self.meshcat.StaticHtml())
        return path


# ---------------------------------------------------------------------------------------------
# Reading a replay back: the animation a StaticHtml page embeds.

_COMMAND = re.compile(r"data:application/octet-binary;base64,([A-Za-z0-9+/=]+)")


def recorded_commands(html: str, types: tuple = ("set_animation",)) -> list[dict]:
    """The Meshcat commands of a ``Meshcat.StaticHtml()`` page whose ``type`` is in ``types``
    ("set_object", "set_transform", "set_property", "set_animation", ...), decoded, in page order."""
    want = [t.encode() for t in types]
    out = []
    for b64 in _COMMAND.findall(html):
        raw = base64.b64decode(b64)
        if not any(w in raw[:48] for w in want):
            continue  # the type comes first in every command: skip the others undecoded
        msg = _unpackb(raw)
        if isinstance(msg, dict) and msg.get("type") in types:
            out.append(msg)
    return out


def recorded_animations(html: str) -> list[dict]:
    """The ``set_animation`` commands of a ``Meshcat.StaticHtml()`` page, decoded: each a dict
    ``{"animations": [{"path", "clip": {"fps", "tracks": [{"name", "type", "keys": [{"time":
    frame, "value"}]}]}}], "options": {...}}`` (key times are frame numbers)."""
    return recorded_commands(html, ("set_animation",))


def visibility_tracks(html: str, prefix: str = "") -> tuple[dict[str, list[tuple[int, bool]]], float]:
    """``({path: [(frame, visible), ...] sorted by frame}, fps)`` of every animated ``visible``
    property under ``prefix`` (a Meshcat path such as "/drake/navigator") in the page's last
    recording; ``fps`` is the recording's frame rate (nan if none)."""
    anims = recorded_animations(html)
    if not anims:
        return {}, math.nan
    tracks, fps = {}, math.nan
    for a in anims[-1].get("animations", []):
        path = a.get("path", "")
        if not path.startswith(prefix):
            continue
        fps = float(a.get("clip", {}).get("fps", fps))
        for tr in a.get("clip", {}).get("tracks", []):
            if tr.get("name") == ".visible":
                tracks[path] = sorted((int(k["time"]), bool(k["value"])) for k in tr.get("keys", []))
    return tracks, fps


def _unpackb(buf: bytes):
    """Decodes one msgpack object (the subset Meshcat writes: nil, bool, int, float, str, bin,
    array, map, ext)."""
    out, _ = _dec(memoryview(buf), 0)
    return out

def _dec(b, i):
    t = b[i]
    i += 1
    if t <= 0x7f:
        return t, i
    if t >= 0xe0:
        return t - 0x100, i
    if 0x80 <= t <= 0x8f:
        return _map(b, i, t & 0x0f)
    if 0x90 <= t <= 0x9f:
        return _arr(b, i, t & 0x0f)
    if 0xa0 <= t <= 0xbf:
        n = t & 0x1f
        return bytes(b[i:i + n]).decode("utf-8"), i + n
    if t == 0xc0:
        return None, i
    if t == 0xc2:
        return False, i
    if t == 0xc3:
        return True, i
    fixed = {0xca: ">f", 0xcb: ">d", 0xcc: ">B", 0xcd: ">H", 0xce: ">I", 0xcf: ">Q",
             0xd0: ">b", 0xd1: ">h", 0xd2: ">i", 0xd3: ">q"}
    if t in fixed:
        fmt = fixed[t]
        n = struct.calcsize(fmt)
        return struct.unpack(fmt, b[i:i + n])[0], i + n
    lens = {0xc4: 1, 0xc5: 2, 0xc6: 4, 0xd9: 1, 0xda: 2, 0xdb: 4, 0xdc: 2, 0xdd: 4, 0xde: 2, 0xdf: 4,
            0xc7: 1, 0xc8: 2, 0xc9: 4}
    if t in lens:
        k = lens[t]
        n = int.from_bytes(b[i:i + k], "big")
        i += k
        if t in (0xc4, 0xc5, 0xc6):
            return bytes(b[i:i + n]), i + n
        if t in (0xd9, 0xda, 0xdb):
            return bytes(b[i:i + n]).decode("utf-8"), i + n
        if t in (0xdc, 0xdd):
            return _arr(b, i, n)
        if t in (0xde, 0xdf):
            return _map(b, i, n)
        code = struct.unpack(">b", b[i:i + 1])[0]
        return ("ext", code, bytes(b[i + 1:i + 1 + n])), i + 1 + n
    fixext = {0xd4: 1, 0xd5: 2, 0xd6: 4, 0xd7: 8, 0xd8: 16}
    if t in fixext:
        n = fixext[t]
        code = struct.unpack(">b", b[i:i + 1])[0]
        return ("ext", code, bytes(b[i + 1:i + 1 + n])), i + 1 + n
    raise ValueError(f"msgpack: unsupported type byte 0x{t:02x} at {i - 1}")

def _arr(b, i, n):
    out = []
    for _ in range(n):
        v, i = _dec(b, i)
        out.append(v)
    return out, i

def _map(b, i, n):
    out = {}
    for _ in range(n):
        k, i = _dec(b, i)
        v, i = _dec(b, i)
        out[k] = v
    return out, i
