"""Versioned generator and fixed seed ranges (issue 13 item 2): manifests record the generator
version and each scene's hash, a resume on a manifest of another version fails cleanly (exit 2,
one line), and evaluation suites only take seeds of their purpose's range."""

import importlib.util
import json
import shutil
from pathlib import Path

import pytest

from evaluation.suites import (DEFAULT_SEEDS, MANIFEST_FORMAT, SuiteError, build_manifest, load_manifest,
                               manifest_from_json, manifest_to_json, resolve_manifest, scene_hash, version_mismatch)
from scenes import seeds
from scenes.generator import GENERATOR_VERSION, generate

ROOT = Path(__file__).resolve().parent.parent
V1_MANIFEST = ROOT / "docs" / "results" / "occlusion50" / "manifest.json"  # format 1: generator version 1


def load_evaluate():
    spec = importlib.util.spec_from_file_location("evaluate_cli", ROOT / "scripts/evaluate.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_manifest_records_the_generator_version_and_each_scene_hash():
    m = build_manifest("occlusion", [0, 1])
    assert (m.generator_version, m.purpose, m.format) == (GENERATOR_VERSION, "evaluation", MANIFEST_FORMAT)
    doc = json.loads(manifest_to_json(m))
    assert doc["generator_version"] == GENERATOR_VERSION >= 2 and doc["purpose"] == "evaluation"
    for e, s in zip(doc["episodes"], (0, 1)):
        sc = generate("occlusion", s)
        assert sc.generator.version == GENERATOR_VERSION
        assert e["scene_sha"] == scene_hash(sc)
    assert manifest_from_json(manifest_to_json(m)) == m
    assert version_mismatch(m) is None  # this checkout's version


def test_version_1_manifests_load_and_their_scenes_differ():
    old = load_manifest(V1_MANIFEST)
    assert old.generator_version == 1 and old.purpose is None
    assert "version 1" in version_mismatch(old) and f"version {GENERATOR_VERSION}" in version_mismatch(old)
    # The footprint change altered scenes (that is why it is a new version).
    new = build_manifest("occlusion", list(range(5)))
    changed = [a.episode_id for a, b in zip(old.episodes, new.episodes) if a.scene_sha != b.scene_sha]
    assert changed


def test_resume_on_a_manifest_of_another_generator_version_is_a_clean_error(tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    shutil.copy(V1_MANIFEST, out / "manifest.json")
    with pytest.raises(SuiteError, match="generator version 1.*new --out"):
        resolve_manifest(out, "occlusion", None, resume=True)
    with pytest.raises(SuiteError, match="generator version 1"):
        resolve_manifest(out, None)  # reusing it implicitly is refused too
    ev = load_evaluate()
    assert ev.main(["--suite", "occlusion", "--variants", "no_imagination", "--out", str(out), "--resume"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert "scene generator version 1" in err and "new --out" in err and "regenerate" in err
    assert ev.main(["--manifest", str(V1_MANIFEST), "--out", str(tmp_path / "other")]) == 2
    err = capsys.readouterr().err
    assert "version 1" in err and "Traceback" not in err
    # Without --resume (a fresh run) the manifest is regenerated, at this version.
    m, how = resolve_manifest(out, "occlusion", [0, 1])
    assert how == "replaced" and load_manifest(out / "manifest.json").generator_version == GENERATOR_VERSION
    assert resolve_manifest(out, "occlusion", [0], resume=True)[1] == "reused"


def test_seed_ranges_per_purpose():
    assert (seeds.EVALUATION, seeds.CALIBRATION, seeds.TRAINING.start) == (range(0, 1000), range(5000, 6000), 10000)
    assert [seeds.purpose_of(s) for s in (0, 999, 1000, 5000, 5999, 6000, 10000, 123456)] == [
        "evaluation", "evaluation", None, "calibration", "calibration", None, "training", "training"]
    assert all(set(v) <= set(seeds.EVALUATION) for v in DEFAULT_SEEDS.values())
    seeds.check_seeds(range(50))
    with pytest.raises(seeds.SeedRangeError, match="seeds 1000, 5000 lie outside the evaluation range 0-999"):
        seeds.check_seeds([3, 1000, 5000])
    with pytest.raises(seeds.SeedRangeError, match="outside the training range 10000 and up"):
        seeds.check_seeds([42], "training")
    with pytest.raises(SuiteError, match="suite occlusion: seeds 5000 lie outside the evaluation range"):
        build_manifest("occlusion", [5000])
    m = build_manifest("occlusion", [5000], purpose="calibration")
    assert m.purpose == "calibration" and m.episodes[0].episode_id == "occlusion_5000"
    with pytest.raises(SuiteError, match="outside the calibration range 5000-5999"):
        build_manifest("occlusion", [0], purpose="calibration")


def test_cli_enforces_the_seed_range(tmp_path, capsys):
    ev = load_evaluate()
    out = tmp_path / "o"
    assert ev.main(["--suite", "occlusion", "--seeds", "1000", "--out", str(out), "--manifest-only"]) == 2
    err = capsys.readouterr().err
    assert "outside the evaluation range 0-999" in err and "--purpose" in err and "Traceback" not in err
    assert ev.main(["--suite", "occlusion", "--seeds", "5000", "--purpose", "calibration", "--out", str(out),
                    "--manifest-only"]) == 0
    assert load_manifest(out / "manifest.json").purpose == "calibration"
    # Resuming those results as an evaluation run is refused.
    assert ev.main(["--suite", "occlusion", "--seeds", "5000", "--out", str(out), "--resume",
                    "--variants", "no_imagination"]) == 2
    assert "for calibration, not evaluation" in capsys.readouterr().err
