"""Oracle / noisy-oracle world models (simulation-only upper bounds) and the registry."""

from pathlib import Path

import numpy as np
import pytest

from scenes import categories
from scenes.scenario import load_scenario
from systems.gaussians import SOURCE_IMG, Gaussians, gaussians_problems
from systems.imagination.pipeline import imagine_futures
from systems.imagination.imagination_viz import render_start_frame
from systems.imagination.occluder_sampler import SamplerParams, sample_trajectories
from systems.imagination.world_models.base import ImaginationRequest, NoImagination, WorldModel, WorldModelError, X_WhatC_from_world
from systems.imagination.world_models.oracle import NoisyOracleConfig, NoisyOracleWorldModel, OracleConfig, OracleWorldModel
from systems.imagination.world_models.registry import make_world_model

ROOT = Path(__file__).resolve().parent.parent
CAT = categories.id_of("cat")


@pytest.fixture(scope="module")
def start():
    sc = load_scenario(ROOT / "scenes" / "builtin" / "cat_behind_sofa.yaml")
    frame, X_WB, caster = render_start_frame(sc, width=320, height=240)
    sr = sample_trajectories(frame, X_WB, None, SamplerParams())
    assert len(sr.valid_trajectories) == 3, sr.reason
    return sc, frame, caster, sr


def _request(frame, traj, seed=0, traj_id=0, prompt="find the cat"):
    return ImaginationRequest(rgb=frame.rgb, depth=frame.depth, labels=frame.labels, K=frame.K, X_WC=frame.X_WC,
                              kind=traj.kind, X_WhatC=X_WhatC_from_world(frame.X_WC, traj.poses), traj_id=traj_id,
                              seed=seed, text_prompt=prompt)


def _footprint_distance(xy, obj):
    """Horizontal distance of points to an object's (yawed) footprint rectangle."""
    yaw = np.radians(obj.yaw_deg)
    d = np.asarray(xy) - obj.center
    c, s = np.cos(yaw), np.sin(yaw)
    local = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], 1)
    excess = np.maximum(np.abs(local) - np.array(obj.size[:2]) / 2, 0)
    return np.linalg.norm(excess, axis=1)


def test_oracle_is_marked_and_named(start):
    sc, frame, caster, sr = start
    for name, cfg in (("oracle", {"pose_stride": 6}), ("noisy_oracle", {"oracle": {"pose_stride": 6}})):
        wm = make_world_model(name, cfg, scenario=caster)
        assert isinstance(wm, WorldModel)
        assert wm.is_oracle and "oracle" in wm.name
        scene = wm.imagine(_request(frame, sr.trajectories[0]))
        assert scene.is_oracle and "oracle" in scene.backend and "simulation" in scene.backend
        assert scene.info["simulation_only"]
        res = imagine_futures(frame, sr.trajectories, wm, Gaussians(), seed=0)
        assert res.is_oracle and all(f.is_oracle for f in res.futures)
        assert "oracle" in res.backend
    # A failed oracle run is still marked as the oracle's.
    res = imagine_futures(frame, [], make_world_model("oracle", scenario=caster), Gaussians())
    assert res.is_oracle


def test_registry():
    sc = load_scenario(ROOT / "scenes" / "builtin" / "cat_behind_sofa.yaml")
    assert isinstance(make_world_model("none"), NoImagination)
    with pytest.raises(ValueError, match="simulation-only"):
        make_world_model("oracle")
    with pytest.raises(ValueError, match="unknown world model"):
        make_world_model("flashworld9000")
    wm = make_world_model("oracle", {"fixed_scale": 2.0, "view_width": 40, "view_height": 30}, scenario=sc)
    assert wm.config.fixed_scale == 2.0 and wm.config.view_width == 40
    wm = make_world_model("noisy_oracle", {"miss_rate": 0.5, "oracle": {"voxel": 0.1}}, scenario=sc)
    assert wm.noise.miss_rate == 0.5 and wm.config.voxel == 0.1
    with pytest.raises(Exception, match="fixed_scael"):
        make_world_model("oracle", {"fixed_scael": 2.0}, scenario=sc)
    with pytest.raises(ValueError):
        make_world_model("oracle", NoisyOracleConfig(), scenario=sc)
    try:
        import systems.imagination.world_models.layout  # noqa: F401 - written in parallel; lazily imported
    except ImportError:
        return
    layout = make_world_model("layout")
    assert layout.name == "layout" and not layout.is_oracle


def test_oracle_output_is_in_hat_frame_at_the_recorded_scale(start):
    _, frame, caster, sr = start
    wm = OracleWorldModel(caster, OracleConfig(pose_stride=4))
    req = _request(frame, sr.trajectories[1], seed=7, traj_id=1)
    scene = wm.imagine(req)
    g = scene.gaussians
    assert not gaussians_problems(g) and len(g) > 1000
    assert np.all(g.source == SOURCE_IMG) and np.all(g.traj_id == 1)
    assert np.all(g.confidences == 1) and np.all(g.opacities == 1)
    s = scene.info["true_scale"]
    assert 0.3 <= s <= 3.0
    p_W = (s * g.means) @ frame.X_WC[:3, :3].T + frame.X_WC[:3, 3]
    floor = g.labels == categories.FLOOR
    assert np.percentile(np.abs(p_W[floor, 2]), 95) < 0.01  # metric floor at z = 0 once scaled back (pit rims aside)
    assert np.all((p_W[:, :2] > -0.2) & (p_W[:, :2] < [8.2, 6.2]))  # inside the room
    # Deterministic for a seed; another seed draws another scale.
    assert wm.imagine(req).info["true_scale"] == s
    req.seed = 8
    assert wm.imagine(req).info["true_scale"] != s
    # The virtual views come in the backend's frame and scale.
    v = scene.info["views"][0]
    assert v["depth"].shape == (60, 80) and v["labels"].shape == (60, 80)
    X = v["X_WhatC"].copy()
    X[:3, 3] *= s
    assert frame.X_WC @ X == pytest.approx(sr.trajectories[1].poses[0], abs=1e-9)
    req.X_WhatC = np.full((3, 4, 4), np.nan)
    with pytest.raises(WorldModelError):
        wm.imagine(req)


def test_oracle_future_shows_the_cat_behind_the_sofa(start):
    sc, frame, caster, sr = start
    assert not np.any(frame.labels == CAT)  # hidden at the start view
    res = imagine_futures(frame, sr.trajectories, OracleWorldModel(caster), Gaussians(), seed=5)
    assert res.num_accepted == 3
    cat = res.g_img.labels == CAT
    assert cat.sum() >= 10
    obj = sc.target_objects()[0]
    sofa = next(o for o in sc.objects if o.category == "sofa")
    d = _footprint_distance(res.g_img.means[cat, :2], obj)
    assert np.all(d < 0.2)
    assert np.all(res.g_img.means[cat, 1] > sofa.center[1] + sofa.size[1] / 2)  # behind the sofa (in W)
    assert np.all(res.g_img.means[cat, 2] < obj.size[2] + 0.1)
    assert res.g_img.confidences[cat].min() > 0.3


def test_noisy_oracle_failure_modes(start):
    sc, frame, caster, sr = start
    traj = sr.trajectories[0]
    base = NoisyOracleConfig(oracle=OracleConfig(pose_stride=3, return_views=False), hallucination_rate=0.0,
                             miss_rate=0.0, depth_drift=0.0, scale_bias=0.0, label_noise=0.0)
    req = _request(frame, traj, seed=3)
    clean = NoisyOracleWorldModel(caster, base).imagine(req)
    # Deterministic and seeded.
    cfg = NoisyOracleConfig(oracle=base.oracle)
    a = NoisyOracleWorldModel(caster, cfg).imagine(req)
    b = NoisyOracleWorldModel(caster, cfg).imagine(req)
    assert np.array_equal(a.gaussians.means, b.gaussians.means) and np.array_equal(a.gaussians.labels, b.gaussians.labels)
    # Hallucination: target blobs (the prompt's "cat") in space the current view does not observe.
    hal = NoisyOracleWorldModel(caster, NoisyOracleConfig(
        oracle=base.oracle, hallucination_rate=1.0, hallucination_count=2, miss_rate=0.0, depth_drift=0.0,
        scale_bias=0.0, label_noise=0.0)).imagine(_request(frame, traj, seed=3, prompt="where is the cat?"))
    assert hal.info["num_hallucinated_blobs"] == 2 and hal.info["hallucination_category"] == "cat"
    extra = (hal.gaussians.labels == CAT).sum() - (clean.gaussians.labels == CAT).sum()
    assert extra == 2 * 80
    xy = np.array(hal.info["hallucination_xy_W"]).reshape(-1, 2)
    sofa = next(o for o in sc.objects if o.category == "sofa")
    assert np.all(np.linalg.norm(xy - sofa.center, axis=1) < 2.5)  # near the occluder
    # Missed evidence: miss_rate 1 drops every primitive hidden from the current view.
    miss = NoisyOracleWorldModel(caster, NoisyOracleConfig(
        oracle=base.oracle, hallucination_rate=0.0, miss_rate=1.0, depth_drift=0.0, scale_bias=0.0,
        label_noise=0.0)).imagine(req)
    assert miss.info["num_missed"] > 0 and len(miss.gaussians) < len(clean.gaussians)
    assert not np.any(miss.gaussians.labels == CAT)  # the hidden cat is missed
    # Label noise: relabels the given fraction to another category.
    ln = NoisyOracleWorldModel(caster, NoisyOracleConfig(
        oracle=base.oracle, hallucination_rate=0.0, miss_rate=0.0, depth_drift=0.0, scale_bias=0.0,
        label_noise=0.5)).imagine(req)
    changed = np.mean(ln.gaussians.labels != clean.gaussians.labels)
    assert 0.4 < changed < 0.6
    # Drift / scale bias: the future disagrees with the present; alignment still runs.
    res = imagine_futures(frame, [traj], NoisyOracleWorldModel(caster, NoisyOracleConfig(
        oracle=base.oracle, hallucination_rate=0.0, miss_rate=0.0, depth_drift=0.3, scale_bias=0.2,
        label_noise=0.0)), Gaussians(), seed=0)
    f = res.futures[0]
    assert f.accepted and f.scale == pytest.approx(f.backend_info["true_scale"], rel=0.1)
    assert f.alignment_confidence < 1.0
