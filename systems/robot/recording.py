"""Episode recording and reading (issue 7, item 5): RgbdFrames, poses and commands to disk, so a
run on the robot (or in simulation) can be replayed through the navigator at a desk
(scripts/replay.py).

Format ``schrodinger_nav.recording`` version 1: a DIRECTORY (the path given, e.g. ``run.rec``)

    header.json          written at open: format, version, metadata (scenario, variant, ...),
                         and ``fields``: for every array its chunk key, dtype, shape, units, frame
    chunk_000000.npz     plain ``np.savez`` archives (numpy arrays only; read with
    chunk_000001.npz     allow_pickle=False), each holding up to ``frames_per_chunk`` frames and
    ...                  the samples taken since the previous chunk
    index.json           written at close: per chunk its file, sha256, byte size, frame / sample
                         counts and time span; ``complete: true``

Two streams, both on the Drake clock (s):

- samples, one per Simulator step (a per-step publish event): ``sample_t``, ``X_WB`` (4x4,
  base B in world W, m), ``base_velocity`` (body frame vx vy [m/s] wz [rad/s]),
  ``velocity_command`` (the navigator's command, body frame, same units) and ``frame_index``
  (global index of the rgbd frame on the port at that step, -1 = none yet). A per-step
  publish at time t sees the inputs exactly as the update events at t read them, so a replay
  that holds sample k from ``sample_t[k]`` on feeds the navigator what it saw.
- frames, one per new ``RgbdFrame.timestamp``: ``frame_t`` (when first seen), ``timestamp``,
  ``rgb`` (HxWx3 uint8), ``depth`` (HxW float32 m, 0 = invalid), ``labels`` (int32 category
  ids; ``labels_valid`` False = the frame had none, e.g. a camera without a segmenter: stored as
  zeros, read back as a 0x0 array), ``K`` (3x3, px), ``X_WC`` (4x4, camera C in W, Drake camera
  frame x right y down z forward), ``source``.

Only one chunk's frames are held in memory while recording. A recording without index.json
(the writer was killed) or with a chunk that fails its checksum / does not load is refused
with a :class:`RecordingError` naming the problem; ``allow_incomplete=True`` reads the chunks
that pass.

The recorder is a sink with an external side effect (a file), like Drake's LCM publisher; it
keeps the writer outside the Context and must be closed (``close()``) when the run ends.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import time
import zipfile
from pathlib import Path

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, Context, DiagramBuilder, EventStatus, LeafSystem, OutputPort

from systems.types import RgbdFrame

FORMAT = "schrodinger_nav.recording"
VERSION = 1

FIELDS = {
    # key: (stream, dtype, shape, units, frame / meaning)
    "sample_t": ("samples", "float64", "(m,)", "s", "Drake time of the sample (one per Simulator step)"),
    "X_WB": ("samples", "float64", "(m,4,4)", "m", "base pose B in world W (homogeneous)"),
    "base_velocity": ("samples", "float64", "(m,3)", "m/s, m/s, rad/s", "body frame B (vx, vy, wz)"),
    "velocity_command": ("samples", "float64", "(m,3)", "m/s, m/s, rad/s", "navigator command, body frame B"),
    "frame_index": ("samples", "int64", "(m,)", "-", "global index of the current rgbd frame, -1 = none"),
    "frame_t": ("frames", "float64", "(n,)", "s", "Drake time the frame first appeared on the port"),
    "timestamp": ("frames", "float64", "(n,)", "s", "RgbdFrame.timestamp"),
    "rgb": ("frames", "uint8", "(n,H,W,3)", "-", "colour"),
    "depth": ("frames", "float32", "(n,Hd,Wd)", "m", "depth along the optical axis, 0 = invalid"),
    "labels": ("frames", "int32", "(n,H,W)", "-", "category ids (scenes/categories.yaml), 0 = unknown"),
    "labels_valid": ("frames", "bool", "(n,)", "-", "False: the frame had no label image (read back as 0x0)"),
    "K": ("frames", "float64", "(n,3,3)", "px", "depth camera intrinsics"),
    "X_WC": ("frames", "float64", "(n,4,4)", "m", "camera C in world W (Drake camera frame: x right, y down, z fwd)"),
    "source": ("frames", "<U16", "(n,)", "-", "RgbdFrame.source"),
}
SAMPLE_KEYS = [k for k, v in FIELDS.items() if v[0] == "samples"]
FRAME_KEYS = [k for k, v in FIELDS.items() if v[0] == "frames"]


class RecordingError(ValueError):
    """A recording that cannot be read as written (incomplete, corrupt, wrong format)."""


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _json_safe(obj):
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {str(k): _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


# ------------------------------------------------------------------------------------------
# Writer.

class RecordingWriter:
    """Appends samples and frames; writes a chunk every ``frames_per_chunk`` frames (or
    ``samples_per_chunk`` samples); ``close()`` writes the last chunk and index.json."""

    def __init__(self, path, metadata: dict | None = None, *, frames_per_chunk: int = 20,
                 samples_per_chunk: int = 5000, overwrite: bool = True):
        self.path = Path(path)
        if self.path.exists():
            if not overwrite:
                raise FileExistsError(self.path)
            if not (self.path / "header.json").exists() and any(self.path.iterdir()):
                raise FileExistsError(f"{self.path} exists and is not a recording; refusing to overwrite")
            for p in self.path.glob("*"):
                if p.name in ("header.json", "index.json") or (p.name.startswith("chunk_") and p.suffix == ".npz"):
                    p.unlink()
        self.path.mkdir(parents=True, exist_ok=True)
        self.frames_per_chunk, self.samples_per_chunk = int(frames_per_chunk), int(samples_per_chunk)
        header = dict(format=FORMAT, version=VERSION, created_unix=time.time(),
                      layout="header.json + chunk_NNNNNN.npz (np.savez, no pickle) + index.json (at close)",
                      streams=dict(samples="one per Simulator step (per-step publish): the inputs the update "
                                           "events at that time read",
                                   frames="one per new RgbdFrame.timestamp"),
                      fields={k: dict(stream=s, dtype=d, shape=sh, units=u, description=desc)
                              for k, (s, d, sh, u, desc) in FIELDS.items()},
                      metadata=_json_safe(metadata or {}))
        (self.path / "header.json").write_text(json.dumps(header, indent=2) + "\n")
        self._samples: dict[str, list] = {k: [] for k in SAMPLE_KEYS}
        self._frames: dict[str, list] = {k: [] for k in FRAME_KEYS}
        self._chunks: list[dict] = []
        self._n_frames = 0
        self._n_samples = 0
        self._last_timestamp = None
        self._label_shape = None
        self.closed = False
        self.write_s = 0.0

    @property
    def n_frames(self) -> int:
        return self._n_frames

    @property
    def n_samples(self) -> int:
        return self._n_samples

    def add(self, t: float, frame: RgbdFrame | None, X_WB: np.ndarray, base_velocity, velocity_command) -> None:
        """One sample; a frame with a new timestamp is stored once."""
        if self.closed:
            raise RuntimeError("recording is closed")
        frame_index = self._n_frames - 1
        if frame is not None and frame.valid and frame.timestamp != self._last_timestamp:
            self._add_frame(t, frame)
            frame_index = self._n_frames - 1
        s = self._samples
        s["sample_t"].append(float(t))
        s["X_WB"].append(np.asarray(X_WB, float).reshape(4, 4))
        s["base_velocity"].append(np.asarray(base_velocity, float).reshape(3))
        s["velocity_command"].append(np.asarray(velocity_command, float).reshape(3))
        s["frame_index"].append(frame_index)
        self._n_samples += 1
        if len(self._frames["rgb"]) >= self.frames_per_chunk or len(s["sample_t"]) >= self.samples_per_chunk:
            self._flush()

    def _add_frame(self, t: float, frame: RgbdFrame) -> None:
        f = self._frames
        labels = np.asarray(frame.labels)
        rgb = np.asarray(frame.rgb, np.uint8)
        valid = labels.ndim == 2 and labels.size > 0
        if self._label_shape is None:
            self._label_shape = labels.shape if valid else rgb.shape[:2]
        if valid and labels.shape != self._label_shape:
            raise ValueError(f"recording: label image {labels.shape} differs from the first {self._label_shape}")
        f["frame_t"].append(float(t))
        f["timestamp"].append(float(frame.timestamp))
        f["rgb"].append(rgb)
        f["depth"].append(np.asarray(frame.depth, np.float32))
        f["labels"].append(labels.astype(np.int32) if valid else np.zeros(self._label_shape, np.int32))
        f["labels_valid"].append(valid)
        f["K"].append(np.asarray(frame.K, float))
        f["X_WC"].append(np.asarray(frame.X_WC, float))
        f["source"].append(str(frame.source)[:16])
        self._last_timestamp = frame.timestamp
        self._n_frames += 1

    def _flush(self) -> None:
        if not self._samples["sample_t"] and not self._frames["rgb"]:
            return
        t0 = time.perf_counter()
        arrays = {}
        for k in SAMPLE_KEYS:
            arrays[k] = np.asarray(self._samples[k], dtype=FIELDS[k][1])
        for k in FRAME_KEYS:
            v = self._frames[k]
            if v:
                arrays[k] = np.stack(v).astype(FIELDS[k][1]) if k != "source" else np.asarray(v, "<U16")
            else:
                arrays[k] = np.zeros((0,), FIELDS[k][1])
        name = f"chunk_{len(self._chunks):06d}.npz"
        tmp = self.path / (name + ".tmp")
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)
        tmp.rename(self.path / name)
        first_frame = self._n_frames - len(self._frames["rgb"])
        st = arrays["sample_t"]
        self._chunks.append(dict(file=name, sha256=_sha256(self.path / name), bytes=(self.path / name).stat().st_size,
                                 n_frames=len(self._frames["rgb"]), first_frame=first_frame, n_samples=len(st),
                                 t0=float(st[0]) if len(st) else None, t1=float(st[-1]) if len(st) else None))
        self._samples = {k: [] for k in SAMPLE_KEYS}
        self._frames = {k: [] for k in FRAME_KEYS}
        self.write_s += time.perf_counter() - t0

    def close(self, summary: dict | None = None) -> None:
        if self.closed:
            return
        self._flush()
        index = dict(format=FORMAT, version=VERSION, complete=True, n_frames=self._n_frames,
                     n_samples=self._n_samples, chunks=self._chunks, summary=_json_safe(summary or {}))
        tmp = self.path / "index.json.tmp"
        tmp.write_text(json.dumps(index, indent=2) + "\n")
        tmp.rename(self.path / "index.json")
        self.closed = True


# ------------------------------------------------------------------------------------------
# Reader.

@dataclasses.dataclass
class Recording:
    """A whole recording's samples in memory; frames loaded chunk by chunk on demand."""

    path: Path
    header: dict
    index: dict
    samples: dict  # SAMPLE_KEYS -> concatenated arrays
    chunks: list  # the index's chunk entries that were read
    complete: bool
    _cache: tuple = (None, None)  # (chunk number, its frame arrays)

    @property
    def metadata(self) -> dict:
        return self.header.get("metadata", {})

    @property
    def n_frames(self) -> int:
        return sum(c["n_frames"] for c in self.chunks)

    def frame(self, i: int) -> RgbdFrame:
        """Frame ``i`` (global index) as an RgbdFrame."""
        for ci, c in enumerate(self.chunks):
            if c["first_frame"] <= i < c["first_frame"] + c["n_frames"]:
                break
        else:
            raise IndexError(f"frame {i} not in the recording ({self.n_frames} frames)")
        if self._cache[0] != ci:
            self._cache = (ci, _load_chunk(self.path, c))
        a = self._cache[1]
        j = i - c["first_frame"]
        labels = a["labels"][j] if bool(a["labels_valid"][j]) else np.zeros((0, 0), np.int32)
        return RgbdFrame(rgb=a["rgb"][j], depth=a["depth"][j], labels=labels, K=a["K"][j], X_WC=a["X_WC"][j],
                         timestamp=float(a["timestamp"][j]), source=str(a["source"][j]))

    def frames(self):
        for i in range(self.n_frames):
            yield self.frame(i)


def _load_chunk(path: Path, entry: dict, verify: bool = False) -> dict:
    f = path / entry["file"]
    if not f.exists():
        raise RecordingError(f"{path}: chunk {entry['file']} listed in index.json is missing")
    if verify:
        if f.stat().st_size != entry["bytes"]:
            raise RecordingError(f"{path}: chunk {entry['file']} is {f.stat().st_size} bytes, index.json says "
                                 f"{entry['bytes']} (truncated?)")
        if _sha256(f) != entry["sha256"]:
            raise RecordingError(f"{path}: chunk {entry['file']} fails its sha256 (corrupt)")
    try:
        with np.load(f, allow_pickle=False) as z:
            a = {k: z[k] for k in z.files}
    except (zipfile.BadZipFile, OSError, ValueError, EOFError) as e:
        raise RecordingError(f"{path}: chunk {entry['file']} does not load ({type(e).__name__}: {e})") from None
    missing = [k for k in SAMPLE_KEYS + FRAME_KEYS if k not in a]
    if missing:
        raise RecordingError(f"{path}: chunk {entry['file']} lacks fields {missing}")
    if len(a["sample_t"]) != entry["n_samples"] or len(a["timestamp"]) != entry["n_frames"]:
        raise RecordingError(f"{path}: chunk {entry['file']} counts do not match index.json")
    return a


def read_recording(path, *, allow_incomplete: bool = False, verify: bool = True) -> Recording:
    """Opens a recording (checks format, index and every chunk's checksum). Raises
    RecordingError with the reason when it is incomplete or corrupt, unless
    ``allow_incomplete`` (then the chunks that load are used; ``complete`` says so)."""
    path = Path(path)
    if not path.is_dir():
        raise RecordingError(f"{path}: not a recording directory")
    try:
        header = json.loads((path / "header.json").read_text())
    except FileNotFoundError:
        raise RecordingError(f"{path}: no header.json (not a recording)") from None
    except json.JSONDecodeError as e:
        raise RecordingError(f"{path}: header.json is not JSON ({e})") from None
    if header.get("format") != FORMAT:
        raise RecordingError(f"{path}: format {header.get('format')!r}, expected {FORMAT!r}")
    if header.get("version") != VERSION:
        raise RecordingError(f"{path}: version {header.get('version')} not supported (this reader: {VERSION})")
    complete = True
    try:
        index = json.loads((path / "index.json").read_text())
        entries = index["chunks"]
    except (FileNotFoundError, json.JSONDecodeError, KeyError) as e:
        if not allow_incomplete:
            raise RecordingError(f"{path}: index.json missing or unreadable ({type(e).__name__}): the recording "
                                 f"was not closed (killed writer?); pass allow_incomplete=True to read the "
                                 f"chunks present") from None
        complete = False
        index = {}
        entries = []
        first = 0
        for f in sorted(path.glob("chunk_*.npz")):
            try:
                with np.load(f, allow_pickle=False) as z:
                    n_f, n_s = len(z["timestamp"]), len(z["sample_t"])
            except Exception:  # noqa: BLE001 - the torn last chunk
                break
            entries.append(dict(file=f.name, n_frames=n_f, first_frame=first, n_samples=n_s))
            first += n_f
    chunks, parts = [], {k: [] for k in SAMPLE_KEYS}
    for entry in entries:
        try:
            a = _load_chunk(path, entry, verify=verify and complete)
        except RecordingError:
            if not allow_incomplete:
                raise
            complete = False
            break
        for k in SAMPLE_KEYS:
            parts[k].append(a[k])
        chunks.append(entry)
    samples = {k: (np.concatenate(v) if v else np.zeros((0,) + ((4, 4) if k == "X_WB" else (3,) if k in (
        "base_velocity", "velocity_command") else ()), FIELDS[k][1])) for k, v in parts.items()}
    return Recording(path=path, header=header, index=index, samples=samples, chunks=chunks, complete=complete)


# ------------------------------------------------------------------------------------------
# The Drake systems.

class EpisodeRecorder(LeafSystem):
    """Records the navigator's inputs and its command at every Simulator step.

    Input ports: rgbd (RgbdFrame), X_WB (RigidTransform), base_velocity (3), velocity_command (3).
    No outputs, no state: a per-step publish event hands the inputs to a RecordingWriter
    (``writer``; call ``close()`` when the run ends).
    """

    def __init__(self, writer: RecordingWriter):
        super().__init__()
        self._writer = writer
        self._rgbd = self.DeclareAbstractInputPort("rgbd", AbstractValue.Make(RgbdFrame()))
        self._X_WB = self.DeclareAbstractInputPort("X_WB", AbstractValue.Make(RigidTransform()))
        self._v = self.DeclareVectorInputPort("base_velocity", 3)
        self._cmd = self.DeclareVectorInputPort("velocity_command", 3)
        self.DeclarePerStepPublishEvent(self._publish)

    @property
    def writer(self) -> RecordingWriter:
        return self._writer

    def _publish(self, context: Context):
        if self._writer.closed:
            return EventStatus.DidNothing()
        frame = self._rgbd.Eval(context) if self._rgbd.HasValue(context) else None
        X_WB = self._X_WB.Eval(context).GetAsMatrix4() if self._X_WB.HasValue(context) else np.eye(4)
        v = self._v.Eval(context) if self._v.HasValue(context) else np.zeros(3)
        cmd = self._cmd.Eval(context) if self._cmd.HasValue(context) else np.zeros(3)
        self._writer.add(context.get_time(), frame, X_WB, v, cmd)
        return EventStatus.Succeeded()

    def close(self, summary: dict | None = None) -> None:
        self._writer.close(summary)

    def summary(self) -> dict:
        return dict(path=str(self._writer.path), frames=self._writer.n_frames, samples=self._writer.n_samples,
                    chunks=len(self._writer._chunks), write_s=round(self._writer.write_s, 3))


def AddEpisodeRecorder(builder: DiagramBuilder, path, *, rgbd: OutputPort, X_WB: OutputPort,
                       base_velocity: OutputPort, velocity_command: OutputPort, metadata: dict | None = None,
                       frames_per_chunk: int = 20, name: str = "recorder") -> EpisodeRecorder:
    """Adds an EpisodeRecorder writing to ``path`` and connects it; returns it (close it!)."""
    rec = builder.AddNamedSystem(name, EpisodeRecorder(RecordingWriter(path, metadata,
                                                                       frames_per_chunk=frames_per_chunk)))
    builder.Connect(rgbd, rec.GetInputPort("rgbd"))
    builder.Connect(X_WB, rec.GetInputPort("X_WB"))
    builder.Connect(base_velocity, rec.GetInputPort("base_velocity"))
    builder.Connect(velocity_command, rec.GetInputPort("velocity_command"))
    return rec


class RecordingSource(LeafSystem):
    """Plays a recording back in place of a station: at time t its outputs are sample k, the
    last with ``sample_t[k] <= t`` (so at the recorded step times exactly what the navigator
    saw), held in between.

    Output ports: rgbd (RgbdFrame), X_WB (RigidTransform), base_velocity (3),
    recorded_command (3: the navigator's recorded command, for comparison).
    """

    TIME_TOL = 1e-9

    def __init__(self, recording: Recording):
        super().__init__()
        self._rec = recording
        self._t = recording.samples["sample_t"]
        time_only = {self.time_ticket()}
        self.DeclareAbstractOutputPort("rgbd", lambda: AbstractValue.Make(RgbdFrame()), self._calc_rgbd,
                                       prerequisites_of_calc=time_only)
        self.DeclareAbstractOutputPort("X_WB", lambda: AbstractValue.Make(RigidTransform()), self._calc_X_WB,
                                       prerequisites_of_calc=time_only)
        self.DeclareVectorOutputPort("base_velocity", 3, self._calc_v, prerequisites_of_calc=time_only)
        self.DeclareVectorOutputPort("recorded_command", 3, self._calc_cmd, prerequisites_of_calc=time_only)

    def sample_index(self, t: float) -> int:
        return int(np.searchsorted(self._t, t + self.TIME_TOL, side="right")) - 1

    def _calc_rgbd(self, context: Context, output: AbstractValue) -> None:
        k = self.sample_index(context.get_time())
        fi = int(self._rec.samples["frame_index"][k]) if k >= 0 else -1
        output.set_value(self._rec.frame(fi) if fi >= 0 else RgbdFrame())

    def _calc_X_WB(self, context: Context, output: AbstractValue) -> None:
        k = max(0, self.sample_index(context.get_time()))
        output.set_value(RigidTransform(self._rec.samples["X_WB"][k]) if len(self._t) else RigidTransform())

    def _calc_v(self, context: Context, output: BasicVector) -> None:
        k = max(0, self.sample_index(context.get_time()))
        output.SetFromVector(self._rec.samples["base_velocity"][k] if len(self._t) else np.zeros(3))

    def _calc_cmd(self, context: Context, output: BasicVector) -> None:
        k = max(0, self.sample_index(context.get_time()))
        output.SetFromVector(self._rec.samples["velocity_command"][k] if len(self._t) else np.zeros(3))


class RecordingHook:
    """Wraps ``diagrams.navigator.ConnectNavigator`` so that the diagram it wires also records
    what the navigator sees (the rgbd / X_WB / base_velocity it is connected to) and its
    command: a way to record a run built by code that calls ConnectNavigator (e.g.
    evaluation/episode.run_episode, which scripts/simulate.py --record-data hooks)."""

    def __init__(self, connect, path, metadata: dict | None = None, frames_per_chunk: int = 20):
        self._connect = connect
        self._path, self._metadata, self._fpc = path, metadata, frames_per_chunk
        self.recorder: EpisodeRecorder | None = None

    def __call__(self, builder, nav, *, rgbd, X_WB, base_velocity, velocity_command=None, **kwargs):
        self._connect(builder, nav, rgbd=rgbd, X_WB=X_WB, base_velocity=base_velocity,
                      velocity_command=velocity_command, **kwargs)
        if self.recorder is not None:
            raise RuntimeError("RecordingHook: one recording per hook")
        self.recorder = AddEpisodeRecorder(builder, self._path, rgbd=rgbd, X_WB=X_WB, base_velocity=base_velocity,
                                           velocity_command=nav["mux"].GetOutputPort("velocity_command"),
                                           metadata=self._metadata, frames_per_chunk=self._fpc)

    def close(self, summary: dict | None = None) -> None:
        if self.recorder is not None:
            self.recorder.close(summary)
