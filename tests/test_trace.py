"""Per-episode traces (evaluation/trace.py): the recorder on real episodes, the file round trip,
clear errors for bad files, and the fast ground-truth distance against the reference."""

import dataclasses
import json
import math
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from evaluation.episode import EpisodeConfig, run_episode
from evaluation.trace import (COLUMNS, TRACE_VERSION, EpisodeTrace, TraceError,
                              load_trace, trace_file_name, trace_from_bytes)
from scenes.scenario import load_scenario, parse_scenario

ROOT = Path(__file__).resolve().parent.parent
SOFA = ROOT / "scenes/builtin/cat_behind_sofa.yaml"

# The cat 2.4 m ahead of the start camera (as in tests/test_episode.py): a quick STOP.
IN_VIEW = """\
format: 1
name: cat_in_view
target: cat
start: {xy: [1.0, 2.0], yaw_deg: 0}
walls:
  - {start: [0, 0], end: [5, 0]}
  - {start: [5, 0], end: [5, 4]}
  - {start: [5, 4], end: [0, 4]}
  - {start: [0, 4], end: [0, 0]}
objects:
  - {category: cat, center: [3.7, 2.0], size: [0.45, 0.2, 0.3]}
  - {category: table, center: [2.5, 3.3], size: [1.0, 0.6, 0.75]}
"""


def _comparable(r: dict) -> dict:
    return {k: v for k, v in r.items() if k not in ("wall_time_s", "trace")}


@pytest.fixture(scope="module")
def sofa_runs():
    """cat_behind_sofa, no_imagination, 24 steps: with a trace (twice) and without."""
    sc = load_scenario(SOFA)
    cfg = EpisodeConfig(variant="no_imagination", max_steps=24)
    with_trace = run_episode(sc, dataclasses.replace(cfg, trace=True))
    again = run_episode(sc, dataclasses.replace(cfg, trace=True))
    without = run_episode(sc, cfg)
    return with_trace, again, without


def test_recorder_has_one_row_per_step_and_does_not_change_the_episode(sofa_runs):
    r, again, plain = sofa_runs
    assert "trace" not in plain and "trace_error" not in r
    assert _comparable(r) == _comparable(plain)  # read-only: same outcome, path, counters
    tr = r["trace"]
    assert isinstance(tr, EpisodeTrace) and len(tr) == r["steps"] == 24
    assert np.allclose(tr.t, 0.5 * np.arange(1, 25))
    assert np.all(np.isfinite(tr.x)) and np.all(np.isfinite(tr.y)) and np.all(np.isfinite(tr.yaw))
    assert [tr.x[-1], tr.y[-1]] == r["final_xy"]
    assert tr.dist_to_success[-1] == r["dtg_m"]
    assert tr.collisions[-1] == r["collisions"] and tr.hazard_entries[-1] == r["hazard_entries"]
    assert tr.faults[-1] == sum(r["faults"].values())
    assert tr.decisions[-1] == r["decisions"]
    assert tr.spinning[0] and not tr.stop.any()  # the look-around turn first; a timeout, no STOP
    assert set(tr.planner_status_str()) <= set(tr.planner_status_names)
    moving = ~np.isnan(tr.goal_x)
    assert moving.any() and set(np.array(tr.goal_kind_str())[moving]) <= {"explore", "target"}
    assert tr.meta["outcome"] == r["outcome"] and tr.meta["scenario"] == "cat_behind_sofa"
    assert tr.meta["start_xy"] == [1.0, 1.0] and "recorder_error" not in tr.meta
    # Deterministic, and no wall time inside: the same episode gives the same bytes.
    assert tr.to_bytes() == again["trace"].to_bytes()
    assert "wall" not in json.dumps(tr.meta)


def test_stop_episode_ends_with_stop_and_a_sighting():
    r = run_episode(parse_scenario(IN_VIEW), EpisodeConfig(variant="no_imagination", max_steps=80, trace=True))
    assert r["outcome"] == "success", r
    tr = r["trace"]
    assert len(tr) == r["steps"] and tr.stop[-1] and not tr.stop[:-1].all()
    assert tr.dist_to_success[-1] == r["dtg_m"] == 0.0
    assert tr.target_seen.any() and tr.n_verified[-1] >= 1
    k = int(np.flatnonzero(tr.target_seen)[0])
    assert abs(tr.target_x[k] - 3.7) < 0.5 and abs(tr.target_y[k] - 2.0) < 0.5  # the cat's centroid
    assert np.isnan(tr.target_x[~tr.target_seen]).all()


def test_scripted_demo_trace_has_stop_and_no_navigator_fields():
    r = run_episode(parse_scenario(IN_VIEW), EpisodeConfig(variant="scripted", max_steps=60, trace=True))
    tr = r["trace"]
    assert r["outcome"] == "success" and len(tr) == r["steps"] and tr.stop[-1]
    assert tr.planner_status_str() == ["none"] * len(tr) and np.isnan(tr.goal_x).all()


def test_imagination_triggers_and_imagined_cells_are_traced():
    r = run_episode(load_scenario(SOFA), EpisodeConfig(variant="full", max_steps=4, trace=True))
    tr = r["trace"]
    assert len(tr) == 4 and tr.trigger.sum() == r["triggers"] >= 1
    assert tr.hold.any()  # wait mode: the selector holds while the first trigger runs
    rows = np.flatnonzero(tr.future_new)
    assert len(rows) >= 1 and set(np.unique(tr.imagined_cells_row)) == set(rows)
    k = rows[0]
    assert tr.n_imagined[k] > 0 and tr.n_imagined_cells[k] == len(tr.imagined_cells_of_row(k)) > 0
    assert tr.imagined_cells_of_row(k).shape[1] == 2


def _small_trace(n: int = 5) -> EpisodeTrace:
    cols = {k: np.zeros(n, dt) for k, (dt, _) in COLUMNS.items()}
    cols["t"] = 0.5 * np.arange(1, n + 1)
    cols["x"] = np.linspace(0.123456789012345, 1.0, n)
    cols["goal_x"] = np.where(np.arange(n) % 2 == 0, np.nan, 2.0)
    cols["planner_status"][:] = 1
    cols["planner_detail"][-1] = 1
    cols["dist_to_success"][0] = math.inf
    cols["stop"][-1] = True
    return EpisodeTrace(**cols, imagined_cells=np.array([[1, 2], [3, -4]], np.int32),
                        imagined_cells_row=np.array([1, 1], np.int32),
                        planner_detail_names=("", "goal_snapped"), meta=dict(scenario="s", outcome="success"))


def test_save_load_round_trip(tmp_path):
    tr = _small_trace()
    path = tr.save(tmp_path / "sub" / "t.npz")
    assert path.exists() and [p.name for p in path.parent.iterdir()] == ["t.npz"]  # no temp file left
    back = load_trace(path)
    for k, (dt, _) in COLUMNS.items():
        a, b = getattr(tr, k), getattr(back, k)
        assert b.dtype == dt and np.array_equal(a, b, equal_nan=a.dtype.kind == "f"), k
    assert np.array_equal(back.imagined_cells, tr.imagined_cells)
    assert back.planner_detail_str()[-1] == "goal_snapped" and back.planner_status_str()[0] == "tracking"
    assert back.meta["scenario"] == "s" and back.meta["version"] == TRACE_VERSION
    assert trace_from_bytes(tr.to_bytes()).meta == back.meta
    assert np.allclose(back.imagined_cells_of_row(1), [[0.15, 0.25], [0.35, -0.35]]) and len(back.imagined_cells_of_row(0)) == 0
    # np.load reads it as a plain npz.
    with np.load(path) as z:
        assert set(z.files) >= set(COLUMNS)


def _write_zip(path: Path, entries: dict) -> Path:
    with zipfile.ZipFile(path, "w") as zf:
        for k, a in entries.items():
            with zf.open(f"{k}.npy", "w") as f:
                np.lib.format.write_array(f, np.asarray(a))
    return path


def test_bad_trace_files_are_clear_errors(tmp_path):
    with pytest.raises(TraceError, match="no such file"):
        load_trace(tmp_path / "missing.npz")
    good = _small_trace().to_bytes()
    (tmp_path / "torn.npz").write_bytes(good[: len(good) // 2])
    with pytest.raises(TraceError, match=r"torn\.npz.*corrupt or truncated"):
        load_trace(tmp_path / "torn.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip at all")
    with pytest.raises(TraceError, match="corrupt or truncated"):
        load_trace(tmp_path / "junk.npz")
    with pytest.raises(TraceError, match="no 'meta'"):
        load_trace(_write_zip(tmp_path / "other.npz", {"x": np.zeros(3)}))
    arrays = _small_trace().arrays()
    meta = json.loads(str(arrays["meta"][()]))
    with pytest.raises(TraceError, match="version 99"):
        load_trace(_write_zip(tmp_path / "v99.npz", {**arrays, "meta": np.array(json.dumps({**meta, "version": 99}))}))
    with pytest.raises(TraceError, match="missing entries.*'yaw'"):
        load_trace(_write_zip(tmp_path / "noyaw.npz", {k: v for k, v in arrays.items() if k != "yaw"}))
    with pytest.raises(TraceError, match="'y' has 4 rows"):
        load_trace(_write_zip(tmp_path / "short.npz", {**arrays, "y": np.zeros(4)}))
    with pytest.raises(TraceError, match="planner_status.*outside"):
        load_trace(_write_zip(tmp_path / "code.npz", {**arrays, "planner_status": np.full(5, 42, np.int8)}))


def test_trace_file_names_are_safe_and_unique():
    a = trace_file_name("occlusion/occlusion_0003/full/noisy_oracle[miss_rate=0.5,latency=fixed:3]")
    b = trace_file_name("occlusion/occlusion_0003/full/noisy_oracle[miss_rate=0.5,latency=fixed_3]")
    assert a != b and a.endswith(".npz") and "/" not in a and ":" not in a and a.startswith("occlusion.occlusion_0003.full")


def test_simulate_cli_writes_a_trace(tmp_path):
    out, trace = tmp_path / "r.json", tmp_path / "t.npz"
    proc = subprocess.run([sys.executable, str(ROOT / "scripts/simulate.py"), "--scenario", str(SOFA),
                           "--variant", "no_imagination", "--max-steps", "3", "--out", str(out), "--trace", str(trace)],
                          capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert proc.returncode == 0, proc.stderr
    r = json.loads(out.read_text())
    tr = load_trace(trace)
    assert r["trace"] == str(trace) and len(tr) == r["steps"] == 3 and tr.dist_to_success[-1] == r["dtg_m"]
