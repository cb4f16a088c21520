"""Suites, manifests and the runner: deterministic manifests reused by every run, failures recorded
as results, kill-and-resume equals an uninterrupted run, the Ray executor path (a fake ``ray``)."""

import gzip
import importlib.util
import io
import json
import math
import os
import signal
import subprocess
import sys
import time
import types
from pathlib import Path

import pytest

from evaluation.runner import (EpisodeSpec, ExecutorError, apply_episode, pending_specs, read_results, run_spec,
                               run_specs, world_model_config_of)
from evaluation.suites import (SuiteError, build_manifest, load_manifest, manifest_from_json, manifest_to_json,
                               parse_seeds, resolve_manifest, scene_hash, select_episodes)
from scenes.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent

# Two tiny rooms (cheap to render): the cat in view, and the cat behind a wall stub.
ROOM = """\
format: 1
name: {name}
target: cat
start: {{xy: [1.0, 2.0], yaw_deg: {yaw}}}
walls:
  - {{start: [0, 0], end: [5, 0]}}
  - {{start: [5, 0], end: [5, 4]}}
  - {{start: [5, 4], end: [0, 4]}}
  - {{start: [0, 4], end: [0, 0]}}
objects:
  - {{category: cat, center: [3.7, {cat_y}], size: [0.45, 0.2, 0.3]}}
  - {{category: table, center: [2.5, 3.3], size: [1.0, 0.6, 0.75]}}
"""


def write_folder_suite(d: Path) -> Path:
    d.mkdir(parents=True, exist_ok=True)
    (d / "a_cat_ahead.yaml").write_text(ROOM.format(name="a_cat_ahead", yaw=0, cat_y=2.0))
    (d / "b_cat_aside.yaml").write_text(ROOM.format(name="b_cat_aside", yaw=180, cat_y=1.0))
    return d


def load_evaluate():
    spec = importlib.util.spec_from_file_location("evaluate_cli", ROOT / "scripts/evaluate.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


# ---- episode functions for the runner tests (module level: the workers import them) -----------

def chaos_episode(spec: EpisodeSpec) -> dict:
    """A fake episode: behaves by its episode_id (raise, hang, crash) or succeeds on even ids."""
    if "raise" in spec.episode_id:
        raise RuntimeError("episode blew up")
    if "hang" in spec.episode_id:
        time.sleep(120)
    if "crash" in spec.episode_id:
        os._exit(3)
    k = int(spec.episode_id.split("_")[-1])
    ok = k % 2 == 0
    return dict(outcome="success" if ok else "timeout", success=ok, spl=0.5 if ok else 0.0,
                dtg_m=0.0 if ok else 1.5, steps=5, wall_time_s=0.01)


def _specs(ids, variant="no_imagination"):
    return [EpisodeSpec(suite="t", episode_id=i, scenario="none", variant=variant) for i in ids]


# ---- seeds and manifests ----------------------------------------------------------------------

def test_parse_seeds():
    assert parse_seeds("0-3,7,9-10") == [0, 1, 2, 3, 7, 9, 10]
    assert parse_seeds("3,1,3") == [3, 1]
    for bad in ("", "a", "5-2", "-1", "1-x"):
        with pytest.raises(SuiteError, match="seed"):
            parse_seeds(bad)


def test_named_suites_have_fixed_default_lists_and_deterministic_manifests():
    from evaluation.suites import DEFAULT_SEEDS, SUITES
    from scenes.generator import generate

    assert set(SUITES) >= {"objectnav", "occlusion", "unknown_risk"}
    assert all(len(DEFAULT_SEEDS[s]) == 50 for s in ("objectnav", "occlusion", "unknown_risk"))
    a = build_manifest("occlusion", [0, 1])
    b = build_manifest("occlusion", [0, 1])
    assert manifest_to_json(a) == manifest_to_json(b)
    assert manifest_from_json(manifest_to_json(a)) == a
    sc = generate("occlusion", 1)
    e = a.episodes[1]
    assert (e.episode_id, e.scenario, e.target) == ("occlusion_0001", "occlusion:1", sc.target)
    assert list(e.start_xy) == sc.start.xy and e.start_yaw_deg == sc.start.yaw_deg and e.scene_sha == scene_hash(sc)
    ob = build_manifest("objectnav", [2])
    assert ob.episodes[0].scenario == "apartment:2" and ob.suite == "objectnav"
    assert [x.episode_id for x in select_episodes(a, 1)] == ["occlusion_0000"]
    with pytest.raises(SuiteError, match="only 2 episodes"):
        select_episodes(a, 5)
    with pytest.raises(SuiteError, match="unknown suite 'kitchen'"):
        build_manifest("kitchen")


def test_manifest_is_written_once_and_reused(tmp_path):
    out = tmp_path / "run"
    m, how = resolve_manifest(out, "occlusion", [0, 1])
    assert how == "built"
    text, mtime = (out / "manifest.json").read_text(), (out / "manifest.json").stat().st_mtime_ns
    for seeds in (None, [1], [0, 1]):  # another variant's run, a subset, the same list
        m2, how = resolve_manifest(out, "occlusion", seeds, resume=True)
        assert how == "reused" and m2 == m
    assert (out / "manifest.json").read_text() == text and (out / "manifest.json").stat().st_mtime_ns == mtime
    with pytest.raises(SuiteError, match="lacks seeds 5"):
        resolve_manifest(out, "occlusion", [0, 5], resume=True)
    with pytest.raises(SuiteError, match="for suite 'occlusion', not 'unknown_risk'"):
        resolve_manifest(out, "unknown_risk", [0], resume=True)
    m3, how = resolve_manifest(out, "unknown_risk", [0])  # a fresh run (no --resume) may replace it
    assert how == "replaced" and m3.suite == "unknown_risk"
    # --manifest: a given manifest is used as is and copied into the output folder.
    other = tmp_path / "other"
    m4, how = resolve_manifest(other, None, manifest_path=out / "manifest.json")
    assert how == "given" and m4 == m3 and load_manifest(other / "manifest.json") == m3


def test_folder_suite_and_manifest_start_applied(tmp_path):
    d = write_folder_suite(tmp_path / "rooms")
    m = build_manifest(str(d))
    assert m.suite == "rooms" and [e.episode_id for e in m.episodes] == ["a_cat_ahead", "b_cat_aside"]
    assert m.episodes[1].start_yaw_deg == 180.0
    sc = load_scenario(m.episodes[0].scenario)
    spec = EpisodeSpec(suite="rooms", episode_id="a", scenario=m.episodes[0].scenario, variant="no_imagination",
                       start_xy=(1.5, 2.5), start_yaw_deg=90.0, target="cat", instruction="find the cat",
                       scene_sha=m.episodes[0].scene_sha)
    out = apply_episode(sc, spec)
    assert out.start.xy == [1.5, 2.5] and out.start.yaw_deg == 90.0 and out.instruction == "find the cat"
    assert apply_episode(sc, EpisodeSpec(suite="rooms", episode_id="a", scenario="x", variant="random")) is sc
    # The scene changed since the manifest was written: the episode is an error, not another scene.
    bad = EpisodeSpec(suite="rooms", episode_id="a", scenario=m.episodes[0].scenario, variant="no_imagination",
                      scene_sha="0123456789abcdef")
    r = run_spec(bad)
    assert r["outcome"] == "error" and "no longer matches the suite manifest" in r["message"]
    with pytest.raises(SuiteError, match="no scenario files"):
        build_manifest(str(tmp_path))


@pytest.mark.parametrize("edit, pattern", [
    (lambda d: "{not json", "not valid JSON"),
    (lambda d: dict(d, format=7), "format: expected 2"),
    (lambda d: dict(d, generator_version="v2"), "generator_version: expected a positive integer"),
    (lambda d: dict(d, purpose="tuning"), "purpose: expected one of evaluation"),
    (lambda d: dict(d, format=1), "unknown keys"),  # format 1 has no generator_version / purpose
    (lambda d: dict(d, episodes=[]), "episodes: expected a non-empty list"),
    (lambda d: dict(d, extra=1), "unknown keys"),
    (lambda d: {**d, "episodes": [{k: v for k, v in d["episodes"][0].items() if k != "target"}]},
     r"episodes\[0\]\.target: missing required field"),
    (lambda d: {**d, "episodes": [dict(d["episodes"][0], start_xy=[1.0])]}, r"episodes\[0\]\.start_xy"),
    (lambda d: {**d, "episodes": [dict(d["episodes"][0], max_steps=0)]}, r"episodes\[0\]\.max_steps"),
    (lambda d: {**d, "episodes": d["episodes"] * 2}, "duplicate episode_id"),
])
def test_malformed_manifests_are_clear_errors(tmp_path, edit, pattern):
    d = json.loads(manifest_to_json(build_manifest(str(write_folder_suite(tmp_path / "rooms")))))
    doc = edit(d)
    p = tmp_path / "m.json"
    p.write_text(doc if isinstance(doc, str) else json.dumps(doc))
    with pytest.raises(SuiteError, match=pattern):
        load_manifest(p)


def test_hm3d_suite_lists_episodes_or_says_the_data_is_missing(tmp_path):
    with pytest.raises(SuiteError, match="HM3D episode file not found.*licensed"):
        build_manifest(f"hm3d:{tmp_path / 'val/content/x.json.gz'}")
    ep = {"episode_id": "7", "scene_id": "hm3d/val/00800-TEEsavR23oF/TEEsavR23oF.basis.glb",
          "start_position": [1.0, 0.1, -2.0], "start_rotation": [0.0, 0.0, 0.0, 1.0], "object_category": "couch"}
    f = tmp_path / "e.json.gz"
    f.write_bytes(gzip.compress(json.dumps({"episodes": [ep]}).encode()))
    m = build_manifest(f"hm3d:{f}")
    e = m.episodes[0]
    assert m.suite == "hm3d" and e.target == "sofa" and e.episode_id == "hm3d_7"
    assert e.start_xy == pytest.approx((1.0, 2.0)) and e.start_yaw_deg == pytest.approx(90.0)
    ev = load_evaluate()
    assert ev.main(["--suite", f"hm3d:{f}", "--out", str(tmp_path / "o"), "--manifest-only"]) == 0
    # Running it without the scene files records each episode as an error that says what is missing
    # (tests/test_hm3d_episode.py runs a complete HM3D scene).
    assert ev.main(["--suite", f"hm3d:{f}", "--out", str(tmp_path / "o"), "--resume", "--no-report"]) == 0
    (row,) = [json.loads(line) for line in (tmp_path / "o" / "results.jsonl").read_text().splitlines()]
    assert row["outcome"] == "error" and "TEEsavR23oF.basis.glb' not found" in row["message"]
    assert "scenes_dir" in row["message"]
    # Each invocation that runs episodes leaves its provenance (code commit, arguments).
    (run,) = [json.loads(line) for line in (tmp_path / "o" / "runs.jsonl").read_text().splitlines()]
    assert run["args"]["resume"] is True and run["specs"] == 1 and run["to_run"] == 1
    assert len(run["commit"]) in (0, 40) and run["modified"] in (True, False, None)


# ---- CLI input errors: one line, exit code 2 ---------------------------------------------------

@pytest.mark.parametrize("argv, pattern", [
    (["--suite", "kitchen"], "unknown suite 'kitchen'"),
    (["--suite", "occlusion", "--seeds", "0-1", "--variants", "full,flying"], "unknown variant"),
    (["--suite", "occlusion", "--seeds", "0", "--variants", "full", "--world-model", "dream"], "unknown world model"),
    (["--suite", "occlusion", "--seeds", "x"], "bad seed list"),
    (["--suite", "occlusion", "--seeds", "0", "--sweep"], "--sweep needs an imagination variant"),
    (["--suite", "occlusion", "--seeds", "0", "--variants", "full", "--sweep", "depth=1"], "not a numeric noisy_oracle"),
    (["--suite", "occlusion", "--seeds", "0", "--episodes", "3"], "has only 1 episodes"),
    (["--suite", "occlusion", "--seeds", "0", "--executor", "ray"], "optional dependency 'ray'"),
    (["--suite", "occlusion", "--seeds", "0", "--instruction", "whispered"], "--instruction: unknown mode"),
    (["--suite", "occlusion", "--seeds", "0", "--segmenter", "glee"], "--segmenter: unknown segmenter(s) glee"),
])
def test_cli_bad_input_exit_code_2(tmp_path, capsys, monkeypatch, argv, pattern):
    monkeypatch.setitem(sys.modules, "ray", None)  # ray is not installed (and must not be found)
    ev = load_evaluate()
    assert ev.main(argv + ["--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert pattern in err and "Traceback" not in err


def test_cli_malformed_manifest_exit_code_2(tmp_path, capsys):
    bad = tmp_path / "m.json"
    bad.write_text('{"format": 1, "suite": "x", "source": "y", "episodes": [{"episode_id": "a"}]}')
    ev = load_evaluate()
    assert ev.main(["--manifest", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "episodes[0]" in capsys.readouterr().err


def test_specs_sweep_and_world_models(tmp_path):
    ev = load_evaluate()
    args = ev.make_parser().parse_args(["--suite", "occlusion", "--variants", "no_imagination,full,frontier",
                                        "--world-model", "layout,oracle", "--sweep", "--out", str(tmp_path)])
    eps = build_manifest("occlusion", [0]).episodes
    specs = ev.build_specs(args, eps)
    keys = [s.key for s in specs]
    assert len(keys) == len(set(keys)) == 1 + 1 + 2 + 9  # baselines once; full x (layout, oracle, 3x3 sweep)
    assert "occlusion/occlusion_0000/no_imagination/none" in keys  # the same key format as before
    sweep = [s for s in specs if s.world_model_config]
    assert {s.world_model for s in sweep} == {"noisy_oracle"}
    assert "occlusion/occlusion_0000/full/noisy_oracle[hallucination_rate=0.5,miss_rate=0.3]" in keys
    assert all(s.start_xy == eps[0].start_xy and s.scene_sha == eps[0].scene_sha for s in specs)
    # Default world model: layout for the imagination variants; --sweep alone runs only the grid.
    args = ev.make_parser().parse_args(["--suite", "occlusion", "--variants", "full", "--out", str(tmp_path)])
    assert [s.world_model for s in ev.build_specs(args, eps)] == ["layout"]
    args = ev.make_parser().parse_args(["--suite", "occlusion", "--variants", "n1", "--out", str(tmp_path),
                                        "--sweep", "miss_rate=0,1", "--latency", "modelled,fixed:3"])
    specs = ev.build_specs(args, eps)
    assert sorted(s.condition for s in specs) == ["miss_rate=0", "miss_rate=0,latency=fixed:3", "miss_rate=1",
                                                  "miss_rate=1,latency=fixed:3"]


def test_instruction_modes_are_conditions_and_rephrase_only_the_instruction(tmp_path):
    from evaluation.instructions import hint_landmark, instruction_for, plain_instruction
    from evaluation.runner import apply_episode, load_spec_scenario

    ev = load_evaluate()
    args = ev.make_parser().parse_args(["--suite", "occlusion", "--variants", "no_imagination", "--out", str(tmp_path),
                                        "--instruction", "manifest,plain,hinted"])
    eps = build_manifest("occlusion", [0, 1, 2, 3]).episodes
    specs = ev.build_specs(args, eps)
    assert [s.condition for s in specs[:3]] == ["", "instruction=plain", "instruction=hinted"]
    assert specs[0].key == "occlusion/occlusion_0000/no_imagination/none"  # manifest: the key as before
    for spec in specs:
        sc = apply_episode(load_spec_scenario(spec), spec)
        assert sc.target == spec.target and list(sc.start.xy) == list(spec.start_xy)  # the episode is unchanged
        if spec.instruction_mode == "manifest":
            assert sc.instruction == spec.instruction
        elif spec.instruction_mode == "plain":
            assert sc.instruction == plain_instruction(spec.target) and " near " not in sc.instruction
        else:
            lm = hint_landmark(sc)
            assert lm is not None  # the occlusion family always has furniture beside its target
            assert sc.instruction.endswith(f"near the {lm.replace('_', ' ').replace('tv monitor', 'tv')}")
    assert plain_instruction("trash_can") == "find a trash can" and plain_instruction("armchair") == "find an armchair"
    with pytest.raises(ValueError, match="unknown instruction mode"):
        instruction_for("whispered", sc)


def test_noisy_segmenter_is_a_condition_and_reaches_the_episode_config(tmp_path):
    from evaluation.episode import EPISODE_SEGMENTERS, EpisodeConfig

    ev = load_evaluate()
    args = ev.make_parser().parse_args(["--suite", "occlusion", "--variants", "no_imagination,full", "--out",
                                        str(tmp_path), "--segmenter", "ground_truth,noisy"])
    specs = ev.build_specs(args, build_manifest("occlusion", [0]).episodes)
    keys = [s.key for s in specs]
    assert keys == ["occlusion/occlusion_0000/no_imagination/none",  # ground truth: the key as before
                    "occlusion/occlusion_0000/no_imagination/none[segmenter=noisy]",
                    "occlusion/occlusion_0000/full/layout",
                    "occlusion/occlusion_0000/full/layout[segmenter=noisy]"]
    gt, noisy = specs[0], specs[1]
    assert "segmenter" not in dict(gt.extra)  # a ground-truth run's spec is unchanged
    cfg = EpisodeConfig(variant="no_imagination", **dict(noisy.extra))
    assert cfg.segmenter == "noisy" and cfg.segmenter in EPISODE_SEGMENTERS


def test_world_model_config_reaches_the_episode_world_model():
    from evaluation.episode import EpisodeConfig, run_episode
    from scenes.scenario import parse_scenario
    from systems.imagination.world_models.oracle import NoisyOracleConfig

    cfg = world_model_config_of("noisy_oracle", {"miss_rate": 0.9, "hallucination_rate": 0.0})
    assert isinstance(cfg, NoisyOracleConfig) and cfg.miss_rate == 0.9 and cfg.hallucination_rate == 0.0
    assert world_model_config_of("noisy_oracle", {}) is None  # the registry's default
    with pytest.raises(ValueError, match="no field"):
        world_model_config_of("noisy_oracle", {"nonsense": 1.0})
    with pytest.raises(ValueError, match="no config"):
        world_model_config_of("none", {"miss_rate": 0.5})
    sc = parse_scenario(ROOM.format(name="r", yaw=0, cat_y=2.0))
    r = run_episode(sc, EpisodeConfig(variant="full", world_model="noisy_oracle", world_model_config=cfg,
                                      max_steps=1, width=64, height=48))
    assert r["outcome"] != "error", r.get("message")
    assert r["world_model_config"]["miss_rate"] == 0.9 and r["world_model"] == "noisy_oracle"


def test_progress_postfix_without_a_terminal():
    ev = load_evaluate()
    buf = io.StringIO()
    prior = [dict(variant="full", world_model="layout", success=True)]
    p = ev.Progress(3, prior, bar=False, stream=buf)
    p(dict(key="k1", variant="full", world_model="layout", success=False, outcome="timeout", spl=0.0))
    p(dict(key="k2", variant="no_imagination", world_model="none", success=True, outcome="success", spl=0.4))
    assert p.postfix == "full@layout SR 0.50 (2) | no_imagination SR 1.00 (1)"
    assert "[2/3] k2 outcome=success" in buf.getvalue() and "no_imagination SR 1.00 (1)" in buf.getvalue()


# ---- the runner: failures are results, resume skips, executors -------------------------------

def test_raise_crash_and_timeout_are_recorded_and_the_run_continues(tmp_path):
    specs = _specs(["e_0", "raise_1", "hang_2", "crash_3", "e_4"])
    t0 = time.monotonic()
    res = run_specs(specs, tmp_path, workers=2, timeout_s=4.0, episode_fn=chaos_episode, episodes_per_worker=3)
    assert time.monotonic() - t0 < 60
    by = {r["episode_id"]: r for r in read_results(tmp_path / "results.jsonl")}
    assert len(res) == 5 and set(by) == {s.episode_id for s in specs}
    assert by["e_0"]["outcome"] == "success" and by["e_4"]["outcome"] == "success"
    assert by["raise_1"]["outcome"] == "error" and "episode blew up" in by["raise_1"]["message"]
    assert by["hang_2"]["outcome"] == "error" and "timeout" in by["hang_2"]["message"]
    assert by["crash_3"]["outcome"] == "error" and "code 3" in by["crash_3"]["message"]
    assert all(r["key"] == s.key for s in specs for r in [by[s.episode_id]])
    assert by["e_0"]["worker_peak_rss_mb"] > 10 and by["e_0"]["settings"]["max_steps"] is None


def test_resume_skips_finished_and_retries_errors(tmp_path):
    specs = _specs(["e_0", "raise_1", "e_2"])
    path = tmp_path / "results.jsonl"
    old = dict(key=specs[0].key, outcome="success", success=True)  # a line in the previous format
    path.write_text(json.dumps(old) + "\n" + json.dumps(dict(key=specs[1].key, outcome="error")) + '\n{"key": "tor')
    assert [s.episode_id for s in pending_specs(specs, path, resume=True)] == ["e_2"]
    assert [s.episode_id for s in pending_specs(specs, path, resume=True, retry_errors=True)] == ["raise_1", "e_2"]
    res = run_specs(specs, tmp_path, resume=True, episode_fn=chaos_episode, timeout_s=30)
    assert [r["episode_id"] for r in res] == ["e_2"]
    lines = read_results(path)
    assert [r["key"] for r in lines] == [specs[0].key, specs[1].key, specs[2].key]  # the torn line is skipped


class FakeRay(types.ModuleType):
    """The slice of Ray's API the executor uses: init / is_initialized / remote / wait / get / cancel."""

    class TaskError(Exception):
        pass

    class Ref:
        def __init__(self, value=None, error=None, ready=True):
            self.value, self.error, self.ready = value, error, ready

    def __init__(self):
        super().__init__("ray")
        self.initialized, self.init_kwargs, self.cancelled, self.remote_options = False, None, [], None

    def is_initialized(self):
        return self.initialized

    def init(self, address=None, **kw):
        self.initialized, self.init_kwargs = True, dict(address=address, **kw)

    def cluster_resources(self):
        return {"CPU": 2.0}

    def remote(self, *args, **options):
        ray = self
        ray.remote_options = options

        class Remote:
            def __init__(self, fn):
                self.fn = fn

            def remote(self, spec, episode_fn):
                if "hang" in spec.episode_id:
                    return FakeRay.Ref(ready=False)
                if "crash" in spec.episode_id:  # the worker process died: get() raises
                    return FakeRay.Ref(error=FakeRay.TaskError("The worker died unexpectedly"))
                return FakeRay.Ref(value=self.fn(spec, episode_fn))  # eager: the task body runs here

        return Remote(args[0]) if args and callable(args[0]) else Remote

    def wait(self, refs, num_returns=1, timeout=None):
        ready = [r for r in refs if r.ready][:num_returns]
        if not ready and timeout:
            time.sleep(min(timeout, 0.05))
        return ready, [r for r in refs if r not in ready]

    def get(self, ref):
        if ref.error is not None:
            raise ref.error
        return ref.value

    def cancel(self, ref, force=False):
        self.cancelled.append((ref, force))


def test_ray_executor_with_a_fake_ray(tmp_path, monkeypatch):
    fake = FakeRay()
    monkeypatch.setitem(sys.modules, "ray", fake)
    specs = _specs(["e_0", "raise_1", "hang_2", "crash_3", "e_4"])
    res = run_specs(specs, tmp_path, executor="ray", ray_address="ray://head:10001", workers=None, timeout_s=0.5,
                    episode_fn=chaos_episode)
    assert fake.init_kwargs["address"] == "ray://head:10001"
    assert fake.remote_options == dict(num_cpus=1, max_retries=0)
    by = {r["episode_id"]: r for r in res}
    assert set(by) == {s.episode_id for s in specs}
    assert by["e_0"]["outcome"] == "success" and by["e_0"]["worker_peak_rss_mb"] > 0
    assert by["raise_1"]["outcome"] == "error" and "episode blew up" in by["raise_1"]["message"]
    assert by["hang_2"]["outcome"] == "error" and "timeout" in by["hang_2"]["message"]
    assert fake.cancelled and fake.cancelled[0][1] is True
    assert by["crash_3"]["outcome"] == "error" and "worker died" in by["crash_3"]["message"]
    assert [r["key"] for r in read_results(tmp_path / "results.jsonl")] == [r["key"] for r in res]


def test_ray_missing_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)
    with pytest.raises(ExecutorError, match="pip install"):
        run_specs(_specs(["e_0"]), tmp_path, executor="ray", episode_fn=chaos_episode)
    with pytest.raises(ExecutorError, match="unknown executor"):
        run_specs(_specs(["e_0"]), tmp_path, executor="slurm", episode_fn=chaos_episode)


# ---- kill and resume on a tiny real suite -----------------------------------------------------

def _comparable(summary: dict) -> dict:
    drop = {"wall_time_s"}
    return {k: {m: v for m, v in s.items() if m not in drop} for k, s in summary.items()}


def test_kill_and_resume_gives_the_same_summary(tmp_path):
    suite = write_folder_suite(tmp_path / "rooms")
    common = ["--suite", str(suite), "--variants", "no_imagination,frontier", "--max-steps", "5", "--timeout", "300",
              "--no-report", "--progress", "lines"]
    ev = load_evaluate()
    whole = tmp_path / "whole"
    # Uninterrupted, one worker serving every episode (also checks that reusing a worker changes nothing).
    assert ev.main(common + ["--out", str(whole), "--episodes-per-worker", "4"]) == 0
    whole_results = read_results(whole / "results.jsonl")
    assert len(whole_results) == 4 and not [r["message"] for r in whole_results if r["outcome"] == "error"]
    # Interrupted: kill the whole process group once the first result is written, leave a torn line.
    cut = tmp_path / "cut"
    p = subprocess.Popen([sys.executable, str(ROOT / "scripts/evaluate.py")] + common + ["--out", str(cut)],
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and p.poll() is None:
            if len(read_results(cut / "results.jsonl")) >= 1:
                break
            time.sleep(0.1)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
        p.wait()
    n_before = len(read_results(cut / "results.jsonl"))
    assert 1 <= n_before < 4, f"killed after {n_before} of 4 results"
    with open(cut / "results.jsonl", "a") as f:
        f.write('{"suite": "rooms", "episode_id": "b_cat_as')
    assert ev.main(common + ["--out", str(cut), "--resume"]) == 0
    res = read_results(cut / "results.jsonl")
    assert sorted(r["key"] for r in res) == sorted(r["key"] for r in read_results(whole / "results.jsonl"))
    a = json.loads((whole / "summary.json").read_text())
    b = json.loads((cut / "summary.json").read_text())
    assert _comparable(a) == _comparable(b)
    assert set(a) == {"no_imagination", "frontier"} and all(math.isfinite(s["spl"]) for s in a.values())


# ---- per-episode traces (issue 13 item 7) ------------------------------------------------------

def test_harness_writes_a_trace_per_episode_and_resume_keeps_them(tmp_path):
    from evaluation.trace import load_trace

    suite = write_folder_suite(tmp_path / "rooms")
    out = tmp_path / "out"
    (out / "traces").mkdir(parents=True)
    (out / "traces" / "stale.npz").write_bytes(b"from an older run")
    common = ["--suite", str(suite), "--variants", "no_imagination", "--max-steps", "4", "--timeout", "300",
              "--progress", "lines", "--episodes-per-worker", "2", "--out", str(out)]
    ev = load_evaluate()
    assert ev.main(common) == 0
    assert not (out / "traces" / "stale.npz").exists()  # a fresh run drops the old run's traces
    lines = read_results(out / "results.jsonl")
    assert len(lines) == 2 and all("_trace_npz" not in r for r in lines)
    for r in lines:
        assert r["trace"].startswith("traces/") and r["trace"].endswith(".npz")
        tr = load_trace(out / r["trace"])
        assert len(tr) == r["steps"] == 4 and tr.meta["scenario"] == r["scenario"]
        assert tr.dist_to_success[-1] == r["dtg_m"]
    assert sorted(p.name for p in (out / "traces").iterdir()) == sorted(Path(r["trace"]).name for r in lines)
    assert (out / "report.md").exists()  # the report reads lines with a trace field
    # Resume: a's result (and trace) is kept untouched; b has no result line, so it is rerun and
    # its (here: broken) trace file is overwritten.
    a, b = sorted(lines, key=lambda r: r["episode_id"])
    a_path, b_path = out / a["trace"], out / b["trace"]
    a_bytes, a_mtime = a_path.read_bytes(), a_path.stat().st_mtime_ns
    (out / "results.jsonl").write_text(json.dumps(a) + "\n")
    b_path.write_bytes(b"torn")
    assert ev.main(common + ["--resume"]) == 0
    again = {r["episode_id"]: r for r in read_results(out / "results.jsonl")}
    assert set(again) == {a["episode_id"], b["episode_id"]} and again[b["episode_id"]]["trace"] == b["trace"]
    assert a_path.read_bytes() == a_bytes and a_path.stat().st_mtime_ns == a_mtime
    assert len(load_trace(b_path)) == 4
