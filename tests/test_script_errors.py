"""Every script's error paths (issue 17, item 5; evaluation/cli.py, BUILD_NOTES.md "Script error paths").

A missing input file or folder, an unknown variant / world model / scenario family / suite and a
malformed seed list give exit status 2, ONE non-empty line on stderr that names the bad value, no
traceback, and no artefact: every output path of a case lies in its tmp_path, which stays empty.
The one documented exception is simulate.py, whose error result line is printed on stdout and
written to --out (its docstring); nothing else of it (--trace, --record) may appear.

Every case fails at argument checking, so each subprocess costs only its imports.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SOFA = "scenes/builtin/cat_behind_sofa.yaml"
T = "{tmp}"  # stands for the case's tmp_path in the arguments below

# (script, arguments, text the stderr line must contain)
CASES = [
    # simulate.py (result line + --out allowed, see _check_simulate)
    ("simulate.py", ["--scenario", f"{T}/nope.yaml"], "nope.yaml"),
    ("simulate.py", ["--scenario", "kitchen:3"], "unknown scenario family 'kitchen'"),
    ("simulate.py", ["--scenario", SOFA, "--variant", "bogus"], "'bogus'"),
    ("simulate.py", ["--scenario", SOFA, "--world-model", "bogus"], "'bogus'"),
    ("simulate.py", ["--scenario", "occlusion:x"], "'occlusion:x'"),
    # evaluate.py: nothing in --out, not even manifest.json
    ("evaluate.py", ["--suite", "occlusion", "--variants", "bogus", "--out", f"{T}/o"], "unknown variant(s) bogus"),
    ("evaluate.py", ["--suite", "occlusion", "--variants", "full", "--world-model", "bogus", "--out", f"{T}/o"],
     "unknown world model(s) bogus"),
    ("evaluate.py", ["--suite", "kitchen", "--out", f"{T}/o"], "unknown suite 'kitchen'"),
    ("evaluate.py", ["--suite", "occlusion", "--seeds", "1-x", "--out", f"{T}/o"], "'1-x'"),
    ("evaluate.py", ["--manifest", f"{T}/nope.json", "--out", f"{T}/o"], "nope.json"),
    # the figure scripts
    ("show_imagination.py", ["--scenario", f"{T}/nope.yaml", "--out", f"{T}/f.png"], "nope.yaml"),
    ("show_imagination.py", ["--scenario", SOFA, "--world-model", "bogus", "--out", f"{T}/f.png"], "'bogus'"),
    ("show_favm.py", ["--scenario", f"{T}/nope.yaml", "--out", f"{T}/f.png"], "nope.yaml"),
    ("show_favm.py", ["--scenario", SOFA, "--world-model", "bogus", "--out", f"{T}/f.png"], "'bogus'"),
    # results folders
    ("inspect_episode.py", [f"{T}/nodir", "key", "--out", f"{T}/f.png"], "nodir"),
    ("report.py", [f"{T}/nodir"], "nodir"),
    ("compare_runs.py", [f"{T}/nodir", f"{T}/nodir"], "nodir"),
    ("view_points.py", [f"{T}/nodir"], "nodir"),
    ("map_errors.py", [f"{T}/nodir"], "nodir"),
    ("planner_feasibility.py", [f"{T}/nodir", "--json", f"{T}/o.json"], "nodir"),
    ("replay.py", [f"{T}/nope.rec", "--out", f"{T}/r.json"], "nope.rec"),
    ("replay.py", [f"{T}/nope.rec", "--variant", "bogus", "--out", f"{T}/r.json"], "'bogus'"),
    # scene generation and calibration
    ("generate_scene.py", ["--family", "kitchen", "--seed", "1", "--out", f"{T}/s.yaml"], "'kitchen'"),
    ("check_scenes.py", ["--families", "kitchen", "--seeds", "0"], "unknown scenario family 'kitchen'"),
    ("check_scenes.py", ["--families", "occlusion", "--seeds", "1-x"], "'1-x'"),
    ("calibrate_navigator.py", ["--family", "kitchen", "--seeds", "5000", "--configs", '{"a": {}}',
                                "--out", f"{T}/o.jsonl"], "'kitchen'"),
    ("calibrate_navigator.py", ["--seeds", "5000", "--configs", '{"a": {"_variant": "bogus"}}',
                                "--out", f"{T}/o.jsonl"], "'bogus'"),
    ("calibrate_navigator.py", ["--seeds", "50x", "--configs", '{"a": {}}', "--out", f"{T}/o.jsonl"], "'50x'"),
    # world-model service and the hardware path
    ("serve_world_model.py", ["--backend", "bogus"], "'bogus'"),
    ("serve_world_model.py", ["--backend", "oracle", "--scenario", f"{T}/nope.yaml"], "nope.yaml"),
    ("serve_segmenter.py", ["--backend", "bogus"], "'bogus'"),
    ("serve_segmenter.py", ["--backend", "torchscript", "--model", f"{T}/nope.pt"], "nope.pt"),
    ("run_hardware_episode.py", ["--scenario", f"{T}/nope.yaml", "--work-dir", f"{T}/w", "--out", f"{T}/r.json"],
     "nope.yaml"),
    ("run_hardware_episode.py", ["--variant", "bogus", "--out", f"{T}/r.json"], "'bogus'"),
    ("go2_emulator.py", ["--scenario", f"{T}/nope.yaml", "--gt-out", f"{T}/gt.jsonl"], "nope.yaml"),
    ("check_go2_link.py", ["--scenario", f"{T}/nope.yaml"], "nope.yaml"),
    # tools
    ("build_language_prior.py", ["--check", "--out", f"{T}/nope.json"], "nope.json"),
    ("bench.py", ["--only", "no_such_bench", "--json", f"{T}/b.json"], "'no_such_bench'"),
    ("bench_sim.py", ["x"], "'x'"),
    # the collision monitor's option (issue 17 item 1)
    ("simulate.py", ["--scenario", SOFA, "--collision-monitor", "maybe"], "'maybe'"),
    ("simulate.py", ["--scenario", SOFA, "--collision-monitor", f"{T}/nope.yaml"], "nope.yaml"),
    ("evaluate.py", ["--suite", "occlusion", "--collision-monitor", "maybe", "--out", f"{T}/o"], "'maybe'"),
    ("run_hardware_episode.py", ["--collision-monitor", "maybe", "--out", f"{T}/r.json"], "'maybe'"),
    ("calibrate_navigator.py", ["--seeds", "5000", "--configs", '{"a": {"cm.bogus": 1}}', "--out", f"{T}/o.jsonl"],
     "bogus"),
    # the learned world model (issue 16): seeds outside their purpose's range, missing weights
    ("train_world_model.py", ["--homes-seeds", "0-9", "--out", f"{T}/w.pt", "--card", f"{T}/c.json"],
     "outside the training range"),
    ("eval_world_model.py", ["--seeds", "10000-10009", "--out", f"{T}/o.md"], "outside the evaluation range"),
    ("eval_world_model.py", ["--weights", f"{T}/nope.pt", "--out", f"{T}/o.md"], "weights not found"),
]


def _run(script: str, args: list[str], tmp: Path) -> subprocess.CompletedProcess:
    # PYTHONPATH: the scripts that do not extend sys.path import this checkout, not another install.
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    argv = [a.replace(T, str(tmp)) for a in args]
    return subprocess.run([sys.executable, str(ROOT / "scripts" / script), *argv], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL)


def _check_simulate(p: subprocess.CompletedProcess, tmp: Path) -> None:
    """simulate.py's documented contract: the error result line on stdout and in --out, nothing else."""
    out = p.stdout.strip().splitlines()
    assert len(out) == 1 and "outcome=error" in out[0], p.stdout
    assert sorted(f.name for f in tmp.iterdir()) == ["r.json"]
    r = json.loads((tmp / "r.json").read_text())
    assert r["outcome"] == "error" and r["message"] and "Traceback" not in r["message"]


@pytest.mark.parametrize("script,args,expected", CASES,
                         ids=[f"{c[0]}-{i}" for i, c in enumerate(CASES)])
def test_bad_input_is_one_line_and_exit_2(script, args, expected, tmp_path):
    work = tmp_path / "case"
    work.mkdir()
    extra = ["--out", f"{T}/r.json", "--trace", f"{T}/t.npz", "--record", f"{T}/e.html"] \
        if script == "simulate.py" else []
    p = _run(script, args + extra, work)
    both = p.stdout + p.stderr
    assert p.returncode == 2, both
    assert "Traceback" not in both, both
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"{script}: error: "), p.stderr
    assert expected in lines[0], lines[0]
    if script == "simulate.py":
        _check_simulate(p, work)
    else:
        assert p.stdout.strip() == "", p.stdout
        assert list(work.iterdir()) == [], sorted(work.rglob("*"))


def test_simulate_malformed_scenario_stays_an_error_result_with_status_1(tmp_path):
    """Not a usage error: the file exists but is rejected (outcome error, exit 1, no traceback)."""
    bad = tmp_path / "bad.yaml"
    bad.write_text("format: 1\nname: x\n")
    p = _run("simulate.py", ["--scenario", str(bad), "--out", str(tmp_path / "r.json")], tmp_path)
    assert p.returncode == 1 and "Traceback" not in p.stdout + p.stderr, p.stdout + p.stderr
    assert "scenario rejected" in json.loads((tmp_path / "r.json").read_text())["message"]


def test_cli_helpers():
    from evaluation.cli import UsageError, check_dir, check_file, check_known, one_line, parse_resolution

    assert check_known("variant", "full", ("full", "frontier")) == "full"
    with pytest.raises(UsageError, match=r"unknown variant 'x' \(known: full, frontier\)"):
        check_known("variant", "x", ("full", "frontier"))
    with pytest.raises(UsageError, match="no such file"):
        check_file(ROOT / "no_such_file.yaml")
    with pytest.raises(UsageError, match="a folder, not a file"):
        check_file(ROOT)
    with pytest.raises(UsageError, match="no such folder"):
        check_dir(ROOT / "no_such_dir")
    assert check_dir(ROOT) == ROOT
    assert parse_resolution("320x240") == (320, 240)
    for bad in ("12", "0x5", "axb"):
        with pytest.raises(UsageError, match="--resolution"):
            parse_resolution(bad)
    assert one_line("a\n\n  b  \n") == "a; b"
