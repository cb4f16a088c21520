"""End-to-end episodes of the observation navigator on small hand-made scenarios."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from evaluation.episode import EpisodeConfig, run_episode
from scenes.scenario import parse_scenario

ROOT = Path(__file__).resolve().parent.parent

# The cat sits 2.4 m straight ahead of the start camera: in view from the first frame.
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

# The cat is sealed in a closet (no door): the navigator can never reach it.
UNREACHABLE = """\
format: 1
name: cat_in_closet
target: cat
start: {xy: [1.0, 1.0], yaw_deg: 0}
walls:
  - {start: [0, 0], end: [5, 0]}
  - {start: [5, 0], end: [5, 4]}
  - {start: [5, 4], end: [0, 4]}
  - {start: [0, 4], end: [0, 0]}
  - {start: [3.5, 2.5], end: [4.9, 2.5]}
  - {start: [3.5, 2.5], end: [3.5, 3.9]}
objects:
  - {category: cat, center: [4.3, 3.3], size: [0.45, 0.2, 0.3]}
"""


def test_stop_when_target_in_view():
    sc = parse_scenario(IN_VIEW)
    r = run_episode(sc, EpisodeConfig(variant="no_imagination", max_steps=80))
    assert r["outcome"] == "success", r
    assert r["first_target_sighting_step"] >= 1
    assert r["dtg_m"] == 0.0 and 0 < r["spl"] <= 1.0
    assert r["collisions"] == 0
    assert r["max_speed_mps"] <= 0.5 + 1e-3  # navigation runs at ≤ 0.5 m/s
    # The robot never issues STOP from afar: it stopped within 0.8 m (+ margin) of the cat surface.
    assert abs(r["final_xy"][0] - 3.7) < 1.3


@pytest.mark.parametrize("variant", ["frontier", "random"])
def test_baselines_run_to_an_outcome(variant):
    sc = parse_scenario(IN_VIEW)
    r = run_episode(sc, EpisodeConfig(variant=variant, max_steps=60, seed=3))
    assert r["outcome"] in ("success", "timeout", "false_stop"), r
    assert r["message"] == ""


def test_bad_frames_and_pose_faults_are_counted_not_fatal():
    sc = parse_scenario(IN_VIEW)
    faults = ["nan_depth@0.6", "empty_depth@0.8", "invalid_depth@1.0", "partial_nan@1.2",
              "pose_jump@1.4-1.7", "nan_pose@1.8-2.1"]
    r = run_episode(sc, EpisodeConfig(variant="no_imagination", max_steps=80, faults=faults))
    assert r["outcome"] == "success", r  # a pose glitch near the target must not cause a false STOP
    f = r["faults"]
    assert f.get("mapper.empty_depth", 0) >= 1
    assert f.get("mapper.all_invalid_depth", 0) + f.get("mapper.nonfinite_depth", 0) >= 2
    assert f.get("mapper.pose_jump", 0) >= 1
    assert any(k.startswith("planner.") and "pose" in k for k in f), f
    assert f.get("navigator.pose_jump_or_nan", 0) >= 1
    assert r["max_speed_mps"] <= 0.5 + 1e-3
    assert r["steps"] >= 5  # the episode ran past the faults


def test_unreachable_target_times_out_cleanly():
    sc = parse_scenario(UNREACHABLE)
    r = run_episode(sc, EpisodeConfig(variant="no_imagination", max_steps=60))
    assert r["outcome"] == "timeout", r
    assert r["message"] == "" and r["collisions"] == 0


def test_simulate_cli_writes_the_result_json(tmp_path):
    out = tmp_path / "r.json"
    scen = tmp_path / "s.yaml"
    scen.write_text(IN_VIEW)
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "simulate.py"), "--scenario", str(scen),
                           "--variant", "no_imagination", "--max-steps", "60", "--out", str(out)],
                          capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert proc.returncode == 0, proc.stderr
    r = json.loads(out.read_text())
    for key in ("scenario", "variant", "outcome", "success", "spl", "dtg_m", "path_length_m", "steps",
                "sim_time_s", "wall_time_s", "collisions", "hazard_entries", "triggers",
                "latency_per_trigger_s", "wait_ratio", "waypoint_change_rate"):
        assert key in r, key
    assert "outcome=" in proc.stdout
    # A malformed scenario is an error result, not a traceback.
    bad = tmp_path / "bad.yaml"
    bad.write_text("format: 1\nname: x\n")
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "simulate.py"), "--scenario", str(bad),
                           "--out", str(out)], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert proc.returncode == 1
    r = json.loads(out.read_text())
    assert r["outcome"] == "error" and "scenario rejected" in r["message"]


def test_random_policy_seed_differs_per_scenario_and_is_stable():
    from evaluation.episode import random_policy_seed

    a, b = random_policy_seed(0, "apartment_0001"), random_policy_seed(0, "apartment_0002")
    assert a != b and a == random_policy_seed(0, "apartment_0001")
    assert random_policy_seed(1, "apartment_0001") != a and 0 <= a < 2 ** 31
