"""Episode inspector (evaluation/inspect.py, scripts/inspect_episode.py, simulate.py --trace-png):
figures from a real (short) harness run, the trace's optional final-occupancy snapshot, and the
command line's error paths (exit 2, one line, no traceback)."""

import io
import json
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from evaluation.inspect import (InspectError, describe_trace, figure_file_name, find_results, inspect_figure,
                                load_result_trace, load_results, scenario_of_result)
from evaluation.runner import EpisodeSpec, read_results, run_specs
from evaluation.suites import build_manifest, write_manifest
from evaluation.trace import load_trace, trace_from_bytes

ROOT = Path(__file__).resolve().parent.parent
SOFA = ROOT / "scenes/builtin/cat_behind_sofa.yaml"
SCRIPT = ROOT / "scripts/inspect_episode.py"
STEPS = 10


def _load_script():
    import importlib.util

    spec = importlib.util.spec_from_file_location("inspect_episode_script", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def results_dir(tmp_path_factory):
    """A results folder as scripts/evaluate.py writes it: cat_behind_sofa, no_imagination and
    frontier, 10 steps each (two timeouts), one worker process."""
    root = tmp_path_factory.mktemp("inspect")
    suite = root / "rooms"
    suite.mkdir()
    shutil.copy(SOFA, suite / SOFA.name)
    manifest = build_manifest(str(suite))
    out = root / "out"
    write_manifest(manifest, out / "manifest.json")
    ep = manifest.episodes[0]
    specs = [EpisodeSpec(suite=manifest.suite, episode_id=ep.episode_id, scenario=ep.scenario, variant=v,
                         max_steps=STEPS, start_xy=tuple(ep.start_xy), start_yaw_deg=ep.start_yaw_deg,
                         target=ep.target, instruction=ep.instruction, scene_sha=ep.scene_sha)
             for v in ("no_imagination", "frontier")]
    run_specs(specs, out, workers=1, episodes_per_worker=2, timeout_s=600)
    lines = read_results(out / "results.jsonl")
    assert len(lines) == 2 and all(r.get("trace") for r in lines), [r.get("message") for r in lines]
    return out


def _png(path: Path) -> np.ndarray:
    from PIL import Image

    with Image.open(path) as im:
        assert im.size == (1600, 1200)
        return np.asarray(im.convert("RGB"), float) / 255.0


def _not_blank(img: np.ndarray) -> None:
    assert img.std() > 0.1  # a white page has 0; a drawn map, legend and plots far more
    assert len(np.unique((img * 15).astype(int).reshape(-1, 3), axis=0)) > 50  # many colours, not two


def test_cli_draws_one_figure_by_key(results_dir, tmp_path, capsys):
    key = next(r["key"] for r in read_results(results_dir / "results.jsonl") if r["variant"] == "frontier")
    out = tmp_path / "fig.png"
    assert _load_script().main([str(results_dir), key, "--out", str(out)]) == 0
    assert key in capsys.readouterr().out
    _not_blank(_png(out))
    # a unique substring of the key works as well
    out2 = tmp_path / "fig2.png"
    assert _load_script().main([str(results_dir), "/frontier/", "--out", str(out2)]) == 0
    assert out2.stat().st_size > 10_000


def test_all_failures_writes_one_figure_per_non_success_episode(results_dir, tmp_path, capsys):
    outdir = tmp_path / "fails"
    assert _load_script().main([str(results_dir), "--all-failures", str(outdir)]) == 0
    keys = [r["key"] for r in read_results(results_dir / "results.jsonl") if r["outcome"] != "success"]
    assert len(keys) == 2  # 10 steps: both time out
    assert sorted(p.name for p in outdir.glob("*.png")) == sorted(figure_file_name(k) for k in keys)
    index = (outdir / "index.md").read_text()
    assert all(k in index for k in keys)
    for p in outdir.glob("*.png"):
        _not_blank(_png(p))
    assert "wrote 2 figures" in capsys.readouterr().out


def test_figure_content_and_the_final_occupancy_snapshot(results_dir, tmp_path):
    from matplotlib.text import Text

    results = load_results(results_dir)
    r = next(r for r in results if r["variant"] == "no_imagination")
    trace = load_result_trace(results_dir, r)
    assert len(trace) == STEPS == r["steps"]
    # the harness's traces now carry the observed map at the end (cropped to the explored cells)
    occ, frame = trace.final_occupancy, trace.final_occupancy_frame
    assert occ.ndim == 2 and occ.size > 0 and occ.dtype == np.uint8 and frame.shape == (3,) and frame[2] > 0
    assert set(np.unique(occ)) <= {0, 1, 2, 3} and np.any(occ == 1) and np.any(occ == 2)
    sc = scenario_of_result(results_dir, r)
    (x0, y0), (x1, y1) = sc.floor_rect()  # the snapshot lies on the scene (walls included)
    assert x0 - 0.5 <= frame[0] and frame[0] + occ.shape[1] * frame[2] <= x1 + 0.5
    assert y0 - 0.5 <= frame[1] and frame[1] + occ.shape[0] * frame[2] <= y1 + 0.5
    fig = inspect_figure(sc, trace, r, tmp_path / "a.png")
    texts = " ".join(t.get_text() for t in fig.findobj(Text))
    assert r["key"] in texts and "TIMEOUT" in texts and "TARGET cat" in texts and "START" in texts
    assert f"failure class {r['failure_class']}" in texts and "not recorded" not in texts
    d = describe_trace(trace)
    assert d["steps"] == STEPS and d["observed_map"]


def test_old_traces_without_the_snapshot_still_load_and_draw(results_dir, tmp_path):
    from matplotlib.text import Text

    r = next(r for r in load_results(results_dir) if r["variant"] == "no_imagination")
    path = results_dir / r["trace"]
    # rewrite the file without the two optional entries (as traces written before them)
    buf = io.BytesIO()
    with zipfile.ZipFile(path) as src, zipfile.ZipFile(buf, "w") as dst:
        for name in src.namelist():
            if not name.startswith("final_occupancy"):
                dst.writestr(name, src.read(name))
    old = trace_from_bytes(buf.getvalue())
    assert old.final_occupancy.shape == (0, 0) and old.final_occupancy_frame.shape == (0,)
    new = load_trace(path)
    for name in ("x", "y", "goal_x", "dist_to_success", "imagined_cells"):
        np.testing.assert_array_equal(getattr(old, name), getattr(new, name))
    assert old.meta == new.meta
    fig = inspect_figure(scenario_of_result(results_dir, r), old, r, tmp_path / "old.png")
    assert any("not recorded" in t.get_text() for t in fig.findobj(Text))
    _not_blank(_png(tmp_path / "old.png"))
    # saved again, the empty snapshot round-trips
    again = trace_from_bytes(old.to_bytes())
    assert again.final_occupancy.shape == (0, 0)


def test_find_results_exact_before_substring():
    rs = [{"key": "s/a/full/layout"}, {"key": "s/a/full/layout[latency=fixed:1]"}, {"key": "s/b/full/layout"}]
    assert [r["key"] for r in find_results(rs, "s/a/full/layout")] == ["s/a/full/layout"]
    assert len(find_results(rs, "full/layout")) == 3 and find_results(rs, "nope") == []
    assert figure_file_name("s/a/full/layout[latency=fixed:1]") == "s.a.full.layout_latency=fixed_1.png"


def _run_cli(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *map(str, args)], capture_output=True, text=True,
                          timeout=300, cwd=ROOT)


def _one_error_line(p: subprocess.CompletedProcess, pattern: str) -> None:
    assert p.returncode == 2, (p.stdout, p.stderr)
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in p.stderr and pattern in lines[0], p.stderr


def test_cli_error_paths_exit_2_with_one_line(results_dir, tmp_path):
    _one_error_line(_run_cli(tmp_path / "missing", "x", "--out", tmp_path / "f.png"), "no such directory")
    _one_error_line(_run_cli(results_dir, "no_such_episode", "--out", tmp_path / "f.png"), "no result key")
    p = _run_cli(results_dir, "cat_behind_sofa", "--out", tmp_path / "f.png")  # both variants match
    _one_error_line(p, "matches 2 result keys")
    assert sorted(p.stdout.split()) == sorted(r["key"] for r in read_results(results_dir / "results.jsonl"))
    assert not (tmp_path / "f.png").exists()
    # a folder without results.jsonl, and a result whose trace file is gone
    (tmp_path / "empty").mkdir()
    _one_error_line(_run_cli(tmp_path / "empty", "x", "--out", tmp_path / "f.png"), "no results.jsonl")
    broken = tmp_path / "broken"
    shutil.copytree(results_dir, broken)
    for f in (broken / "traces").glob("*.npz"):
        f.unlink()
    _one_error_line(_run_cli(broken, "/frontier/", "--out", tmp_path / "f.png"), "no such file")
    (broken / "manifest.json").unlink()
    _one_error_line(_run_cli(broken, "--all-failures", tmp_path / "o"), "manifest")


def test_missing_manifest_entry_is_an_inspect_error(results_dir):
    r = dict(next(iter(load_results(results_dir))), episode_id="not_there")
    with pytest.raises(InspectError, match="not in"):
        scenario_of_result(results_dir, r)
    with pytest.raises(InspectError, match="no trace"):
        load_result_trace(results_dir, {"key": "k"})


def test_simulate_trace_png(tmp_path):
    out, res = tmp_path / "sim.png", tmp_path / "r.json"
    p = subprocess.run([sys.executable, str(ROOT / "scripts/simulate.py"), "--scenario", str(SOFA), "--variant",
                        "no_imagination", "--max-steps", "4", "--trace-png", str(out), "--out", str(res)],
                       capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert p.returncode == 0, p.stderr
    _not_blank(_png(out))
    assert json.loads(res.read_text())["trace_png"] == str(out)

