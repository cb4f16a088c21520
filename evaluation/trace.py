"""Per-episode traces (issue 13 item 7): what happened at every decision step of an episode.

    cfg = EpisodeConfig(variant="no_imagination", trace=True)
    r = run_episode(scenario, cfg)          # r["trace"] is an EpisodeTrace (not JSON: pop it)
    r.pop("trace").save("out/t.npz")        # atomic; load_trace("out/t.npz") -> EpisodeTrace

A result line keeps only final values; the trace keeps, per 0.5 s decision step, the ground-truth
pose, the navigator's goal, the planner status, target sightings, the geodesic distance to the
success region, holds, collisions / hazards and faults, and the imagination triggers (with the xy
cells each published future covered). It is the input of the failure taxonomy and the top-down
inspector (issue 14).

The recorder (:class:`TraceRecorder`) only evaluates output ports the episode runner already reads
(station ground truth, navigator / planner / mapper / imagination status, the selector's goal and
the mapper's detections) once per step: it never changes the episode's outcome, and a failure
inside it is recorded in ``meta["recorder_error"]`` and stops the recording, not the episode.
Nothing in a trace is wall time: two runs of the same episode give byte-identical files (the npz
entries carry a fixed date).

File format: a zip of ``.npy`` entries (``np.load`` reads it), one per column of ``COLUMNS`` (one
row per step), the ragged ``imagined_cells`` (M, 2) int32 / ``imagined_cells_row`` (M,) int32, the
name tables ``planner_status_names`` / ``planner_detail_names`` / ``goal_kind_names`` (str) that the
int8 / int16 code columns index, the optional end-of-episode snapshot of the observed map
``final_occupancy`` (R, C) uint8 (the mapper's UNKNOWN / FREE / OCCUPIED / NEGATIVE codes, cropped to
the explored cells; (0, 0) = not recorded, e.g. traces written before it existed) with
``final_occupancy_frame`` (origin x, origin y, resolution) of its cell (0, 0), and ``meta`` (a
JSON string: format, version, scenario, variant, outcome, start pose, target centres, ...). Only
evaluation code reads ground truth; the navigator never sees a trace.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import math
import os
import re
import zipfile
from pathlib import Path

import numpy as np

from systems.control.planner_config import STATUSES as PLANNER_STATUSES
from systems.types import UNKNOWN

TRACE_FORMAT = "schrodingers-navigator-episode-trace"
TRACE_VERSION = 1
TRACES_DIR = "traces"  # DIR/traces/<file>.npz next to DIR/results.jsonl
IMAGINED_CELL_M = 0.1  # m, xy cell size of ``imagined_cells``
GOAL_KIND_NAMES = ("none", "explore", "target", "approach", "closest", "recovery")  # NavigatorStatus.goal_kind (WaypointSelector)
PLANNER_STATUS_NAMES = ("none",) + tuple(PLANNER_STATUSES)  # "none": no planner (scripted demo)
PLANNER_DETAIL_NAMES = ("",)

# Column -> (dtype, meaning). One row per decision step, sampled at the end of the step (t = k * 0.5 s).
COLUMNS = {
    "t": (np.float64, "s, sim time at the end of the step"),
    "x": (np.float64, "m, ground-truth base x (station gt_X_WB)"),
    "y": (np.float64, "m, ground-truth base y"),
    "yaw": (np.float64, "rad, ground-truth base yaw"),
    "goal_x": (np.float64, "m, the selector's goal (goal port) x; NaN = no goal"),
    "goal_y": (np.float64, "m, goal y; NaN = no goal"),
    "goal_kind": (np.int8, "code into goal_kind_names (navigator_status.goal_kind)"),
    "stop": (np.bool_, "STOP issued (navigator_status.stop; scripted: its stop port)"),
    "spinning": (np.bool_, "turning in place to look around (navigator_status.spinning)"),
    "decisions": (np.int32, "decisions taken so far (navigator_status.decisions; holds excluded)"),
    "planner_status": (np.int8, "code into planner_status_names (planner_status.status)"),
    "planner_detail": (np.int16, "code into planner_detail_names (planner_status.detail)"),
    "target_seen": (np.bool_, "a target track is new or got a frame since the previous row (mapper detections)"),
    "target_x": (np.float64, "m, centroid x of this step's sighting (the seen track with most frames); NaN"),
    "target_y": (np.float64, "m, centroid y of this step's sighting; NaN"),
    "n_verified": (np.int16, "verified target tracks now (mapper detections, verified)"),
    "dist_to_success": (np.float64, "m, ground-truth geodesic distance to the success region (DTG at this step)"),
    "hold": (np.bool_, "the selector held its decision for imagination this step (hold_decisions grew)"),
    "collisions": (np.int32, "contact onsets so far (gt_events)"),
    "hazard_entries": (np.int32, "hazard entries so far (gt_events)"),
    "in_contact": (np.bool_, "the robot touches scene geometry now (gt_events.contact_names)"),
    "in_hazard": (np.bool_, "the robot is in a hazard now (gt_events.in_hazard)"),
    "faults": (np.int32, "faults so far, all stages (the sum of the result's `faults`)"),
    "trigger": (np.bool_, "imagination triggered this step (imagination_status.triggers grew)"),
    "future_new": (np.bool_, "a new imagined future was published this step (its cells: imagined_cells)"),
    "n_imagined": (np.int32, "primitives of the current valid imagined future (0 = none)"),
    "n_imagined_cells": (np.int32, "xy cells (IMAGINED_CELL_M) the current imagined future covers"),
}
_NAME_TABLES = ("goal_kind_names", "planner_status_names", "planner_detail_names")
_OPTIONAL_ENTRIES = ("final_occupancy", "final_occupancy_frame")  # may be missing (older traces)
_CODE_TABLE = {"goal_kind": "goal_kind_names", "planner_status": "planner_status_names",
               "planner_detail": "planner_detail_names"}


class TraceError(ValueError):
    """A trace file that is missing, corrupt or not a trace."""


@dataclasses.dataclass(kw_only=True)
class EpisodeTrace:
    """One row per decision step; see ``COLUMNS`` for each array's meaning and dtype."""

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    goal_x: np.ndarray
    goal_y: np.ndarray
    goal_kind: np.ndarray
    stop: np.ndarray
    spinning: np.ndarray
    decisions: np.ndarray
    planner_status: np.ndarray
    planner_detail: np.ndarray
    target_seen: np.ndarray
    target_x: np.ndarray
    target_y: np.ndarray
    n_verified: np.ndarray
    dist_to_success: np.ndarray
    hold: np.ndarray
    collisions: np.ndarray
    hazard_entries: np.ndarray
    in_contact: np.ndarray
    in_hazard: np.ndarray
    faults: np.ndarray
    trigger: np.ndarray
    future_new: np.ndarray
    n_imagined: np.ndarray
    n_imagined_cells: np.ndarray
    # Ragged: the xy cells (i = floor(x / IMAGINED_CELL_M), j = floor(y / ...)) of each published
    # future, and the row (step index) at which that future was published.
    imagined_cells: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 2), np.int32))
    imagined_cells_row: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, np.int32))
    # Optional: the mapper's occupancy at the end of the episode (systems.types UNKNOWN / FREE /
    # OCCUPIED / NEGATIVE codes), cropped to the explored cells; rows follow y, columns x, and
    # ``final_occupancy_frame`` = (x, y of cell (0, 0)'s lower-left corner, resolution). Empty (0, 0)
    # / (0,): not recorded (a trace from before it existed, the scripted demo, a failed snapshot).
    final_occupancy: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 0), np.uint8))
    final_occupancy_frame: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, np.float64))
    goal_kind_names: tuple = GOAL_KIND_NAMES
    planner_status_names: tuple = PLANNER_STATUS_NAMES
    planner_detail_names: tuple = PLANNER_DETAIL_NAMES
    meta: dict = dataclasses.field(default_factory=dict)

    def __len__(self) -> int:
        return int(len(self.t))

    # -- names of the code columns -----------------------------------------------------------
    def planner_status_str(self) -> list[str]:
        return [self.planner_status_names[int(c)] for c in self.planner_status]

    def planner_detail_str(self) -> list[str]:
        return [self.planner_detail_names[int(c)] for c in self.planner_detail]

    def goal_kind_str(self) -> list[str]:
        return [self.goal_kind_names[int(c)] for c in self.goal_kind]

    def imagined_cells_of_row(self, row: int) -> np.ndarray:
        """(K, 2) cell centres in W (m) of the future published at ``row`` (empty if none)."""
        ij = self.imagined_cells[self.imagined_cells_row == int(row)]
        return (ij.astype(float) + 0.5) * float(self.meta.get("imagined_cell_m", IMAGINED_CELL_M))

    # -- checks and I/O ----------------------------------------------------------------------
    def validate(self, where: str = "trace") -> "EpisodeTrace":
        """Coerces dtypes and checks shapes, code ranges and the ragged index; raises TraceError."""
        n = None
        for name, (dtype, _) in COLUMNS.items():
            a = np.asarray(getattr(self, name))
            if a.ndim != 1:
                raise TraceError(f"{where}: column {name!r} has shape {a.shape}, expected (steps,)")
            if n is None:
                n = len(a)
            elif len(a) != n:
                raise TraceError(f"{where}: column {name!r} has {len(a)} rows, 't' has {n}")
            try:
                setattr(self, name, a.astype(dtype, copy=False))
            except (TypeError, ValueError) as e:
                raise TraceError(f"{where}: column {name!r}: {e}") from None
        for col, table in _CODE_TABLE.items():
            names = tuple(str(s) for s in getattr(self, table))
            setattr(self, table, names)
            codes = getattr(self, col)
            if len(codes) and (codes.min() < 0 or codes.max() >= len(names)):
                raise TraceError(f"{where}: column {col!r} has codes outside its {len(names)} names ({table})")
        cells = np.asarray(self.imagined_cells).reshape(-1, 2).astype(np.int32)
        rows = np.asarray(self.imagined_cells_row).reshape(-1).astype(np.int32)
        if len(cells) != len(rows):
            raise TraceError(f"{where}: imagined_cells has {len(cells)} rows, imagined_cells_row {len(rows)}")
        if len(rows) and (rows.min() < 0 or rows.max() >= n):
            raise TraceError(f"{where}: imagined_cells_row outside 0..{n - 1}")
        self.imagined_cells, self.imagined_cells_row = cells, rows
        occ = np.asarray(self.final_occupancy)
        frame = np.asarray(self.final_occupancy_frame, dtype=np.float64).reshape(-1)
        if occ.size == 0:
            occ, frame = np.zeros((0, 0), np.uint8), np.zeros(0, np.float64)
        elif occ.ndim != 2 or len(frame) != 3 or not np.all(np.isfinite(frame)) or frame[2] <= 0:
            raise TraceError(f"{where}: final_occupancy has shape {occ.shape} and frame {frame.tolist()}, "
                             "expected (R, C) and (origin x, origin y, resolution > 0)")
        self.final_occupancy, self.final_occupancy_frame = occ.astype(np.uint8, copy=False), frame
        if not isinstance(self.meta, dict):
            raise TraceError(f"{where}: meta is not a JSON object")
        return self

    def arrays(self) -> dict:
        out = {name: np.ascontiguousarray(getattr(self, name), dtype=dt) for name, (dt, _) in COLUMNS.items()}
        out["imagined_cells"] = np.ascontiguousarray(self.imagined_cells, np.int32).reshape(-1, 2)
        out["imagined_cells_row"] = np.ascontiguousarray(self.imagined_cells_row, np.int32).reshape(-1)
        occ = np.ascontiguousarray(self.final_occupancy, np.uint8)
        out["final_occupancy"] = occ if occ.size else np.zeros((0, 0), np.uint8)
        out["final_occupancy_frame"] = np.ascontiguousarray(self.final_occupancy_frame, np.float64).reshape(-1)
        for table in _NAME_TABLES:
            out[table] = np.array(list(getattr(self, table)), dtype=np.str_).reshape(-1)
        meta = dict(self.meta, format=TRACE_FORMAT, version=TRACE_VERSION)
        out["meta"] = np.array(json.dumps(_json_ready(meta), sort_keys=True))
        return out

    def to_bytes(self) -> bytes:
        """The npz file's bytes: deflated ``.npy`` entries with a fixed date (deterministic)."""
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zf:
            for name, a in self.arrays().items():
                info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
                info.compress_type = zipfile.ZIP_DEFLATED
                with zf.open(info, "w", force_zip64=True) as f:
                    np.lib.format.write_array(f, a, allow_pickle=False)
        return buf.getvalue()

    def save(self, path) -> Path:
        """Writes the trace atomically (temporary file in the same folder, then rename)."""
        return write_atomic(path, self.to_bytes())


def write_atomic(path, data: bytes) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def trace_from_bytes(data: bytes, where: str = "trace") -> EpisodeTrace:
    return _trace_from_npz(io.BytesIO(data), where)


def load_trace(path) -> EpisodeTrace:
    """Reads and validates a trace file; raises TraceError (with the path) if it is missing,
    corrupt, truncated, of another format / version, or inconsistent."""
    path = Path(path)
    if not path.is_file():
        raise TraceError(f"trace {path}: no such file")
    return _trace_from_npz(path, f"trace {path}")


def _trace_from_npz(src, where: str) -> EpisodeTrace:
    try:
        with np.load(src, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except Exception as e:  # noqa: BLE001 - zipfile / numpy raise many kinds for a corrupt file
        raise TraceError(f"{where}: not a readable trace file (corrupt or truncated?): {type(e).__name__}: {e}") from None
    try:
        meta = json.loads(str(data.pop("meta")[()]))
    except KeyError:
        raise TraceError(f"{where}: no 'meta' entry: not an episode trace") from None
    except (ValueError, TypeError) as e:
        raise TraceError(f"{where}: 'meta' is not JSON: {e}") from None
    if not isinstance(meta, dict) or meta.get("format") != TRACE_FORMAT:
        raise TraceError(f"{where}: not an episode trace (format {meta.get('format') if isinstance(meta, dict) else meta!r})")
    if meta.get("version") != TRACE_VERSION:
        raise TraceError(f"{where}: trace version {meta.get('version')!r}, this code reads version {TRACE_VERSION}")
    missing = [k for k in list(COLUMNS) + ["imagined_cells", "imagined_cells_row", *_NAME_TABLES] if k not in data]
    if missing:
        raise TraceError(f"{where}: missing entries {missing}")
    kw = {k: data[k] for k in COLUMNS}
    kw.update(imagined_cells=data["imagined_cells"], imagined_cells_row=data["imagined_cells_row"],
              **{t: tuple(str(s) for s in data[t].reshape(-1)) for t in _NAME_TABLES})
    for k in _OPTIONAL_ENTRIES:  # absent in traces written before they existed
        if k in data:
            kw[k] = data[k]
    return EpisodeTrace(**kw, meta=meta).validate(where)


def trace_file_name(key: str) -> str:
    """A file name for a result key (``suite/episode/variant/world_model[cond]``): readable and
    unique (the key's hash is part of it)."""
    safe = re.sub(r"[^A-Za-z0-9._=-]+", "_", key.replace("/", "."))[:150].strip("._") or "episode"
    return f"{safe}.{hashlib.sha1(key.encode()).hexdigest()[:8]}.npz"


def result_trace_path(result: dict, results_dir) -> Path | None:
    """The trace file of a result line (its ``trace`` is relative to the results folder), or
    None for a result without one (older runs, crashed workers)."""
    rel = result.get("trace")
    return (Path(results_dir) / rel) if isinstance(rel, str) and rel else None


def _json_ready(obj):
    if isinstance(obj, float) and not math.isfinite(obj):
        return None if math.isnan(obj) else ("inf" if obj > 0 else "-inf")
    if isinstance(obj, dict):
        return {str(k): _json_ready(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_ready(v) for v in obj]
    if isinstance(obj, np.generic):
        return _json_ready(obj.item())
    if isinstance(obj, np.ndarray):
        return _json_ready(obj.tolist())
    return obj


# ---------------------------------------------------------------------------------------------
# The recorder (used by evaluation.episode.run_episode with EpisodeConfig.trace).

class TraceRecorder:
    """Samples one trace row per decision step from the episode's diagram (read-only port Evals).

    ``nav`` is AddNavigator's dict (None for the scripted demo, whose stop port is ``scripted``)."""

    def __init__(self, *, gt, station, context, nav=None, scripted=None):
        self._gt = gt
        self._context = context
        self._station = station
        self._station_ctx = station.GetMyContextFromRoot(context)
        self._pose_port = station.GetOutputPort("gt_X_WB")
        self._events_port = station.GetOutputPort("gt_events")
        self._nav = nav
        self._scripted = scripted
        self._ctx = {}
        if nav is not None:
            for name in ("selector", "planner", "mapper", "imagination", "safety"):
                if name in nav:
                    self._ctx[name] = nav[name].GetMyContextFromRoot(context)
        self._rows = {k: [] for k in COLUMNS}
        self._cells, self._cells_row = [], []
        self._tables = {t: {s: i for i, s in enumerate(v)} for t, v in
                        (("goal_kind_names", GOAL_KIND_NAMES), ("planner_status_names", PLANNER_STATUS_NAMES),
                         ("planner_detail_names", PLANNER_DETAIL_NAMES))}
        self._tracks_prev = {}
        self._holds_prev = 0
        self._triggers_prev = 0
        self._future_time = -math.inf
        self._future_cells = 0
        self.error = ""

    def _code(self, table: str, name) -> int:
        names = self._tables[table]
        name = str(name)
        if name not in names:
            names[name] = len(names)
        return names[name]

    def sample(self, events=None) -> None:
        """One row, at the end of a step. Never raises: a failure ends the recording."""
        if self.error:
            return
        try:
            row = self._sample(events)
        except Exception as e:  # noqa: BLE001 - the trace must never change the episode
            self.error = f"{type(e).__name__}: {e}"
            return
        for k, v in row.items():
            self._rows[k].append(v)

    def _sample(self, events) -> dict:
        t = float(self._context.get_time())
        X = self._pose_port.Eval(self._station_ctx)
        p, R = X.translation(), X.rotation().matrix()
        ev = events if events is not None else self._events_port.Eval(self._station_ctx)
        xy = np.array([p[0], p[1]], float)
        row = dict(t=t, x=float(p[0]), y=float(p[1]), yaw=math.atan2(R[1, 0], R[0, 0]),
                   goal_x=math.nan, goal_y=math.nan, goal_kind=0, stop=False, spinning=False, decisions=0,
                   planner_status=0, planner_detail=self._code("planner_detail_names", ""),
                   target_seen=False, target_x=math.nan, target_y=math.nan, n_verified=0,
                   dist_to_success=self._gt.geodesic_to_success(xy), hold=False,
                   collisions=int(ev.collisions), hazard_entries=int(ev.hazard_entries),
                   in_contact=bool(getattr(ev, "contact_names", ())), in_hazard=bool(ev.in_hazard),
                   faults=0, trigger=False, future_new=False, n_imagined=0, n_imagined_cells=0)
        nav = self._nav
        if nav is None:
            if self._scripted is not None:
                stop = self._scripted.GetOutputPort("stop").Eval(self._scripted.GetMyContextFromRoot(self._context))
                row["stop"] = bool(stop[0] > 0.5)
            return row
        sel, sel_ctx = nav["selector"], self._ctx["selector"]
        status = sel.GetOutputPort("navigator_status").Eval(sel_ctx)
        goal = sel.GetOutputPort("goal").Eval(sel_ctx)
        st = sel.GetOutputPort("navigator_state").Eval(sel_ctx)
        if goal.xy is not None:
            g = np.asarray(goal.xy, float).reshape(-1)
            row.update(goal_x=float(g[0]), goal_y=float(g[1]))
        holds = int(getattr(st, "hold_decisions", 0))
        row.update(goal_kind=self._code("goal_kind_names", status.goal_kind), stop=bool(status.stop),
                   spinning=bool(status.spinning), decisions=int(status.decisions), hold=holds > self._holds_prev)
        self._holds_prev = holds
        planner = nav["planner"].GetOutputPort("planner_status").Eval(self._ctx["planner"])
        row.update(planner_status=self._code("planner_status_names", planner.status),
                   planner_detail=self._code("planner_detail_names", planner.detail))
        mapper_ctx = self._ctx["mapper"]
        dets = nav["mapper"].GetOutputPort("detections").Eval(mapper_ctx)
        # Seen this step: a track that is new or got a frame since the previous row (compared by
        # value, not against the row's time: a frame stamped at a tick is merged after it).
        tracks = {int(d.track_id): (float(d.last_seen), int(d.frames_seen)) for d in dets}
        seen = [d for d in dets if self._tracks_prev.get(int(d.track_id)) != tracks[int(d.track_id)]]
        self._tracks_prev = tracks
        row["n_verified"] = sum(1 for d in dets if d.verified)
        if seen:
            best = max(seen, key=lambda d: (bool(d.verified), int(d.frames_seen)))
            row.update(target_seen=True, target_x=float(best.centroid[0]), target_y=float(best.centroid[1]))
        stats = nav["mapper"].GetOutputPort("map_stats").Eval(mapper_ctx)
        faults = sum(int(v) for v in dict(getattr(stats, "faults", {})).values())
        faults += sum(int(v) for v in dict(getattr(planner, "faults", {})).values())
        faults += sum(int(v) for v in dict(status.favm_faults).values()) + int(status.pose_faults)
        if "safety" in self._ctx:
            ss = nav["safety"].GetOutputPort("safety_status").Eval(self._ctx["safety"])
            faults += sum(int(v) for v in ss.faults.values())
        if "imagination" in self._ctx:
            imag, ictx = nav["imagination"], self._ctx["imagination"]
            ist = imag.GetOutputPort("imagination_status").Eval(ictx)
            faults += sum(int(v) for v in ist.faults.values())
            row["trigger"] = int(ist.triggers) > self._triggers_prev
            self._triggers_prev = int(ist.triggers)
            fut = imag.GetOutputPort("imagined_future").Eval(ictx)
            if fut.valid:
                if float(fut.created_time) != self._future_time:
                    self._future_time = float(fut.created_time)
                    xy_img = np.asarray(fut.gaussians.means, float)[:, :2]
                    cells = np.unique(np.floor(xy_img / IMAGINED_CELL_M).astype(np.int32), axis=0)
                    self._cells.append(cells)
                    self._cells_row.append(np.full(len(cells), len(self._rows["t"]), np.int32))
                    self._future_cells = len(cells)
                    row["future_new"] = True
                row.update(n_imagined=len(fut.gaussians), n_imagined_cells=self._future_cells)
        row["faults"] = faults
        return row

    def final_occupancy(self) -> tuple[np.ndarray, np.ndarray]:
        """The mapper's occupancy now (the end of the episode), cropped to its explored cells, and
        its frame (x0, y0, resolution); empty arrays without a mapper or explored cells."""
        empty = np.zeros((0, 0), np.uint8), np.zeros(0, np.float64)
        if self._nav is None or "mapper" not in self._ctx:
            return empty
        occ = self._nav["mapper"].GetOutputPort("occupancy").Eval(self._ctx["mapper"])
        cells = np.asarray(occ.cells)
        rows, cols = np.nonzero(cells != UNKNOWN)
        if len(rows) == 0:
            return empty
        r0, r1, c0, c1 = rows.min(), rows.max() + 1, cols.min(), cols.max() + 1
        res = float(occ.resolution)
        frame = np.array([float(occ.origin[0]) + c0 * res, float(occ.origin[1]) + r0 * res, res], np.float64)
        return np.ascontiguousarray(cells[r0:r1, c0:c1], np.uint8), frame

    def finish(self, meta: dict) -> EpisodeTrace:
        """The trace so far, with the observed map's final snapshot (a failure to take it is
        recorded in ``meta["final_occupancy_error"]``, never raised)."""
        try:
            occ, occ_frame = self.final_occupancy()
        except Exception as e:  # noqa: BLE001 - the trace must never change the episode
            occ, occ_frame = np.zeros((0, 0), np.uint8), np.zeros(0, np.float64)
            meta = dict(meta, final_occupancy_error=f"{type(e).__name__}: {e}")
        cols = {k: np.array(v, dtype=COLUMNS[k][0]) if v else np.zeros(0, COLUMNS[k][0]) for k, v in self._rows.items()}
        meta = dict(meta)
        if self.error:
            meta["recorder_error"] = self.error
        meta.setdefault("imagined_cell_m", IMAGINED_CELL_M)
        tables = {t: tuple(sorted(v, key=v.get)) for t, v in self._tables.items()}
        trace = EpisodeTrace(**cols, imagined_cells=np.concatenate(self._cells) if self._cells else np.zeros((0, 2), np.int32),
                             imagined_cells_row=np.concatenate(self._cells_row) if self._cells_row else np.zeros(0, np.int32),
                             final_occupancy=occ, final_occupancy_frame=occ_frame, **tables, meta=meta)
        return trace.validate()
