"""AsyncImagination: triggers, trajectory selection, latency models, and failing world models."""

import time

import numpy as np
import pytest

from evaluation.episode import EpisodeConfig, navigator_config_for_variant, run_episode
from scenes.scenario import load_scenario
from systems.imagination.async_imagination import (AsyncImaginationParams, _State, select_trajectories, trigger_reason,
                                                   widen_trajectory)
from systems.gaussians import make_gaussians
from systems.imagination.occluder_sampler import CameraTrajectory, Occluder, SamplerResult, look_at_poses
from systems.imagination.world_models.base import ImaginedScene
from pathlib import Path

BUILTIN = Path(__file__).resolve().parent.parent / "scenes" / "builtin" / "cat_behind_sofa.yaml"


def _traj(kind, arc, center=(3.0, 0.0)):
    pos = np.array([[1.0, 0.5, 0.45], [1.2, 1.0, 0.45]])
    return CameraTrajectory(kind=kind, poses=look_at_poses(pos, np.array([center[0], center[1], 0.45])),
                            valid=True, arc_length=arc)


def _sampler(center=(3.0, 0.0)):
    occ = Occluder(center=np.array(center))
    return SamplerResult(occluder=occ, trajectories=[_traj("L", 1.5), _traj("R", 2.5), _traj("U", 0.0)], reason="ok")


def test_trigger_rules():
    p = AsyncImaginationParams(min_interval_s=10.0, refresh_interval_s=30.0, progress_window_s=10.0,
                               low_progress_cells=100)
    st = _State()
    assert trigger_reason(st, now=0.0, sampler=_sampler(), explored=0, detections=0, params=p) == "occluder"
    st = _State(last_trigger_time=0.0, last_done_time=2.0, occluders_xy=((3.0, 0.0),))
    # Too soon after the last job.
    assert trigger_reason(st, now=5.0, sampler=_sampler((9.0, 9.0)), explored=0, detections=0, params=p) == ""
    # A new occluder far from every imagined one.
    assert trigger_reason(st, now=12.5, sampler=_sampler((9.0, 9.0)), explored=0, detections=0, params=p) == "occluder"
    # The same occluder again, exploration stalled over the window: low progress.
    st = _State(last_trigger_time=0.0, last_done_time=2.0, occluders_xy=((3.0, 0.0),),
                explored_history=((1.0, 5000), (12.0, 5050)))
    assert trigger_reason(st, now=12.5, sampler=_sampler(), explored=5050, detections=0, params=p) == "low_progress"
    # Good progress: no trigger until the refresh interval.
    assert trigger_reason(st, now=12.5, sampler=_sampler(), explored=9000, detections=0, params=p) == ""
    assert trigger_reason(st, now=31.0, sampler=_sampler(), explored=9000, detections=0, params=p) == "refresh"
    # No valid trajectory: never (the observation map is used).
    empty = SamplerResult(occluder=None, trajectories=[], reason="no forward candidates")
    assert trigger_reason(_State(), now=0.0, sampler=empty, explored=0, detections=0, params=p) == ""
    # A job in flight blocks triggers.
    from systems.imagination.async_imagination import _Job
    busy = _State(job=_Job(started=0.0, available_at=9.0))
    assert trigger_reason(busy, now=50.0, sampler=_sampler(), explored=0, detections=0, params=p) == ""


def test_trajectory_selection_n1_n5():
    s = _sampler()
    assert [t.kind for t in select_trajectories(s, "all", 0.75)] == ["L", "R", "U"]
    assert [t.kind for t in select_trajectories(s, "n1", 0.75)] == ["R"]  # the longer lateral arc
    n5 = select_trajectories(s, "n5", 0.75)
    assert [t.kind for t in n5] == ["L", "R", "U", "L2", "R2"]
    wide = widen_trajectory(s.trajectories[0], np.array([3.0, 0.0]), 0.75, "L2")
    r0 = np.linalg.norm(s.trajectories[0].poses[:, :2, 3] - [3.0, 0.0], axis=1)
    r1 = np.linalg.norm(wide.poses[:, :2, 3] - [3.0, 0.0], axis=1)
    assert np.allclose(r1 - r0, 0.75)
    z_C = wide.poses[:, :3, 2]  # optical axes still point at the occluder centre
    to_c = np.array([3.0, 0.0, 0.45]) - wide.poses[:, :3, 3]
    to_c /= np.linalg.norm(to_c, axis=1, keepdims=True)
    assert np.allclose((z_C * to_c).sum(1), 1.0, atol=1e-9)


def test_variant_presets_are_one_flag_each():
    full = navigator_config_for_variant("full")
    assert full.use_favm and full.navigator.selector.beta == 0.5 and full.imagination.trajectory_selection == "all"
    assert not navigator_config_for_variant("no_imagination").use_favm
    assert navigator_config_for_variant("beta02").navigator.selector.beta == 0.2
    assert navigator_config_for_variant("beta08").navigator.selector.beta == 0.8
    assert not navigator_config_for_variant("no_E").favm.use_E
    assert not navigator_config_for_variant("no_S").favm.use_S
    assert not navigator_config_for_variant("no_R").favm.use_R
    assert navigator_config_for_variant("n1").imagination.trajectory_selection == "n1"
    assert navigator_config_for_variant("n5").imagination.trajectory_selection == "n5"
    fixed = navigator_config_for_variant("full", latency="fixed:3.0", wait=False)
    assert fixed.imagination.latency == "fixed" and fixed.imagination.fixed_latency_per_trajectory_s == 3.0
    assert not fixed.imagination.wait
    with pytest.raises(ValueError):
        navigator_config_for_variant("full", latency="slow")


class _Raising:
    name = "raising (test)"
    is_oracle = False

    def imagine(self, request):
        raise RuntimeError("backend exploded")


class _NaN:
    name = "nan (test)"
    is_oracle = False

    def imagine(self, request):
        g = make_gaussians(np.full((50, 3), np.nan))
        return ImaginedScene(gaussians=g, backend="nan", is_oracle=False, wall_time_s=0.0)


class _Hanging:
    name = "hanging (test)"
    is_oracle = False

    def imagine(self, request):
        time.sleep(3.0)
        raise RuntimeError("too late")


@pytest.mark.parametrize("backend, expect", [(_Raising(), "rejected_future"), (_NaN(), "rejected_future"),
                                             (_Hanging(), "backend_hung")])
def test_failing_world_models_never_stop_control(backend, expect, monkeypatch):
    import dataclasses

    import evaluation.episode as ep

    sc = load_scenario(BUILTIN)
    cfg = navigator_config_for_variant("full")
    # test backends have no modelled latency figure: a fixed one; the wall-clock hang guard at 0.5 s
    cfg = dataclasses.replace(cfg, imagination=dataclasses.replace(
        cfg.imagination, latency="fixed", fixed_latency_per_trajectory_s=0.1, hang_guard_wall_s=0.5, min_interval_s=2.0))
    original = ep.AddNavigator

    def add_with_backend(*args, **kw):
        kw["world_model"] = backend
        return original(*args, **kw)

    monkeypatch.setattr(ep, "AddNavigator", add_with_backend)
    r = run_episode(sc, EpisodeConfig(variant="full", navigator=cfg, max_steps=60))
    assert r["outcome"] in ("success", "timeout", "false_stop"), r
    assert r["triggers"] >= 1
    assert r["faults"].get(f"imagination.{expect}", 0) >= 1, r["faults"]
    assert r["max_speed_mps"] <= 0.5 + 1e-3


def test_fixed_latency_sets_the_wait_ratio():
    sc = load_scenario(BUILTIN)
    r = run_episode(sc, EpisodeConfig(variant="full", world_model="layout", latency="fixed:3.0", max_steps=60))
    assert r["outcome"] != "error", r
    assert r["triggers"] >= 1
    assert 3.0 - 1e-9 <= r["latency_per_trigger_s"] <= 9.0 + 1e-9  # 3 s per trajectory, 1-3 trajectories
    assert r["wait_ratio"] > 0.05


def test_latency_models_are_per_backend_figures_and_never_the_clock():
    from systems.imagination.latency import FLASHWORLD, MODELLED_LATENCY, latency_per_trajectory

    assert latency_per_trajectory("modelled", "layout") == MODELLED_LATENCY["layout"].per_trajectory_s > 0
    assert latency_per_trajectory("modelled", "remote") == FLASHWORLD.per_trajectory_s == 3.0
    assert [latency_per_trajectory("flashworld", "layout") * n for n in (1, 3, 5)] == [3.0, 9.0, 15.0]  # paper Table 2
    assert latency_per_trajectory("fixed", "anything", 0.25) == 0.25
    assert latency_per_trajectory("measured", "layout") is None
    with pytest.raises(ValueError, match="no modelled latency for world model 'mine'"):
        latency_per_trajectory("modelled", "mine")
    with pytest.raises(ValueError, match="unknown latency model"):
        latency_per_trajectory("slow", "layout")
    assert navigator_config_for_variant("full").imagination.latency == "modelled"  # the simulation default
    assert navigator_config_for_variant("full", latency="flashworld").imagination.latency == "flashworld"
    with pytest.raises(ValueError, match="fixed:SECONDS"):
        navigator_config_for_variant("full", latency="fixed:-1")


def test_modelled_latency_past_the_deadline_is_abandoned_deterministically():
    import dataclasses

    sc = load_scenario(BUILTIN)
    cfg = navigator_config_for_variant("full", latency="flashworld")  # 3 s per trajectory
    cfg = dataclasses.replace(cfg, imagination=dataclasses.replace(cfg.imagination, deadline_s=2.0))
    runs = [run_episode(sc, EpisodeConfig(variant="full", navigator=cfg, max_steps=40)) for _ in range(2)]
    r = runs[0]
    assert r["triggers"] >= 1 and r["faults"].get("imagination.deadline_abandoned", 0) >= 1, r["faults"]
    assert r["futures_accepted"] == 0
    drop = ("wall_time_s", "worker_rss_mb")
    assert {k: v for k, v in runs[0].items() if k not in drop} == {k: v for k, v in runs[1].items() if k not in drop}


def test_wait_ratio_is_the_time_actually_held():
    """n1 with fixed 0.7 s: each trigger's job is in flight for 0.7 s, so the selector (deciding just
    after the imagination update of each 0.5 s tick) holds the trigger's decision and the next one:
    2 x 0.5 s per completed trigger; the modelled wait is 0.7 s per trigger."""
    sc = load_scenario(BUILTIN)
    r = run_episode(sc, EpisodeConfig(variant="n1", world_model="layout", latency="fixed:0.7", max_steps=80))
    assert r["outcome"] != "error", r
    assert r["triggers"] >= 1 and r["completed_triggers"] == r["triggers"]
    assert r["latency_per_trigger_s"] == pytest.approx(0.7)
    assert r["held_time_s"] == pytest.approx(2 * 0.5 * r["completed_triggers"])
    assert r["wait_ratio"] == pytest.approx(r["held_time_s"] / r["sim_time_s"])
    assert r["modelled_wait_s"] == pytest.approx(0.7 * r["completed_triggers"])


WALL_CLOCK_FIELDS = ("wall_time_s",)


def test_a_full_layout_episode_is_a_function_of_its_inputs_even_on_a_loaded_machine():
    """issue 13: modelled latency (the default) never reads the host's clock, so the same episode
    gives the same result line, also while another process loads the CPU."""
    import subprocess
    import sys

    sc = load_scenario(BUILTIN)
    cfg = EpisodeConfig(variant="full", world_model="layout", max_steps=40)
    quiet = run_episode(sc, cfg)
    burners = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)]
    try:
        loaded = run_episode(sc, cfg)
    finally:
        for b in burners:
            b.kill()
            b.wait()
    assert quiet["outcome"] != "error" and quiet["triggers"] >= 1, quiet
    assert quiet["latency_model"] == "modelled"
    drop = set(WALL_CLOCK_FIELDS)
    assert {k: v for k, v in quiet.items() if k not in drop} == {k: v for k, v in loaded.items() if k not in drop}
