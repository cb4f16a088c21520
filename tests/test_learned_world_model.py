"""The `learned` world model (issue 16): network, weights, training, the backend's contract, the
protocol growth (observed map, metric scale, own labels), leakage and the free-space invariant.
CPU, torch threads 1, no timed assertions (speed: scripts/bench.py --only bench_learned)."""

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
torch.set_num_threads(1)

from scenes import categories  # noqa: E402
from scenes.scenario import load_scenario  # noqa: E402
from systems.gaussians import Gaussians, make_gaussians, SOURCE_IMG  # noqa: E402
from systems.imagination.imagination_viz import render_start_frame  # noqa: E402
from systems.imagination.observed_map import ObservedMapSpec, build_observed_map, egocentric_frame  # noqa: E402
from systems.imagination.occluder_sampler import SamplerParams, sample_trajectories  # noqa: E402
from systems.imagination.pipeline import imagine_futures  # noqa: E402
from systems.imagination.world_models import learned as L  # noqa: E402
from systems.imagination.world_models.base import ImaginationRequest, ImaginedScene, WorldModelError  # noqa: E402
from systems.imagination.world_models.registry import check_available, make_world_model  # noqa: E402
from systems.imagination.world_models.wm_net import classes as C  # noqa: E402
from systems.imagination.world_models.wm_net.data import SampleConfig, make_samples  # noqa: E402
from systems.imagination.world_models.wm_net.net import Ensemble, NetConfig, load_weights, save_weights  # noqa: E402
from systems.imagination.world_models.wm_net.train import TrainConfig, evaluate_loss, train  # noqa: E402
from systems.perception.mapper_config import MapperConfig  # noqa: E402
from systems.perception.mapping import empty_mapper_state, integrate_frame  # noqa: E402
from systems.perception.occupancy import occupancy_map  # noqa: E402
from systems.perception.voxel_map import gaussians_from_voxels  # noqa: E402
from systems.types import FREE, OCCUPIED, UNKNOWN, OccupancyMap  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
CAT_YAML = ROOT / "scenes" / "builtin" / "cat_behind_sofa.yaml"
WEIGHTS = ROOT / "models" / "world_model" / "learned.pt"


@pytest.fixture(scope="module")
def dut():
    return L.LearnedWorldModel()


def observe(sc, width=320, height=240):
    """The start frame, the mapper's own maps after it (OccupancyMap, G_obs) and the L/R/U trajectories."""
    frame, X_WB, caster = render_start_frame(sc, width=width, height=height)
    st = integrate_frame(empty_mapper_state(MapperConfig()), frame, MapperConfig())
    occ, g_obs = occupancy_map(st.grid), gaussians_from_voxels(st.voxels)
    trajs = sample_trajectories(frame, X_WB, None, SamplerParams()).valid_trajectories
    return frame, occ, g_obs, trajs


@pytest.fixture(scope="module")
def start():
    return observe(load_scenario(CAT_YAML))


@pytest.fixture(scope="module")
def requests(start):
    frame, occ, g_obs, trajs = start
    from systems.imagination.world_models.base import X_WhatC_from_world
    obs = build_observed_map(occ, g_obs, frame.X_WC)
    return [ImaginationRequest(rgb=frame.rgb, depth=frame.depth, labels=frame.labels, K=frame.K, X_WC=frame.X_WC,
                               kind=t.kind, X_WhatC=X_WhatC_from_world(frame.X_WC, t.poses), traj_id=i,
                               text_prompt="find the cat", observed_map=obs)
            for i, t in enumerate(trajs)]


# ---------------------------------------------------------------------------- network and weights

def test_forward_shapes_and_dtype():
    torch.manual_seed(0)
    m = Ensemble(NetConfig())
    x = torch.zeros(2, C.NUM_INPUT_CHANNELS, 64, 64)
    logits, h = m(x)
    assert logits.shape == (3, 2, C.NUM_CLASSES, 64, 64) and h.shape == (3, 2, 1, 64, 64)
    assert logits.dtype == torch.float32
    p, hm, spread = m.predict(x)
    assert p.shape == (2, C.NUM_CLASSES, 64, 64) and hm.shape == (2, 64, 64) and spread.shape == (2, 64, 64)
    assert torch.allclose(p.sum(1), torch.ones(2, 64, 64), atol=1e-5)
    assert float(spread.min()) >= 0 and float(spread.max()) <= 1
    n = sum(q.numel() for q in m.parameters())
    assert 200_000 <= n <= 1_000_000


def test_shipped_weights_load_and_are_small():
    assert WEIGHTS.is_file(), "models/world_model/learned.pt is shipped in the repository"
    assert WEIGHTS.stat().st_size <= 20e6
    model, meta = load_weights(WEIGHTS)
    assert meta["classes"] == list(C.CLASS_NAMES)
    card = WEIGHTS.with_name("MODEL_CARD.json")
    assert card.is_file()
    import json
    doc = json.loads(card.read_text())
    for key in ("seed_ranges", "n_samples", "git_commit", "train_time_s", "torch_version", "val_loss_hidden_cells"):
        assert key in doc
    from evaluation.suites import parse_seeds
    from scenes.seeds import check_seeds
    for fam in ("homes", "apartment"):
        check_seeds(parse_seeds(doc["seed_ranges"][fam]), "training")  # never evaluation / calibration seeds


def test_short_training_lowers_the_hidden_cell_loss():
    s = make_samples(["homes", "apartment"], [10000, 10001], SampleConfig(walks_per_scene=4), purpose="training")
    cfg = TrainConfig(max_steps=40, batch=8)
    m0, _ = train(s, NetConfig(members=1), dataclasses.replace(cfg, max_steps=0), seed=0, minutes=5)
    m1, hist = train(s, NetConfig(members=1), cfg, seed=0, minutes=5)
    assert hist["steps"] == 40
    before, after = evaluate_loss(m0, s, cfg), evaluate_loss(m1, s, cfg)
    assert after < 0.8 * before, (before, after)


def test_training_data_only_from_the_training_range():
    from scenes.seeds import SeedRangeError
    with pytest.raises(SeedRangeError):
        make_samples(["homes"], [5], purpose="training")
    with pytest.raises(SeedRangeError):
        make_samples(["homes"], [5001], purpose="training")


def test_missing_and_corrupt_weights_give_a_clear_error(tmp_path):
    with pytest.raises(WorldModelError, match="weights not found"):
        L.LearnedWorldModel(L.LearnedConfig(weights=str(tmp_path / "nope.pt")))
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"\x00not a torch archive" * 10)
    with pytest.raises(WorldModelError, match="unreadable") as e:
        L.LearnedWorldModel(L.LearnedConfig(weights=str(bad)))
    assert "\n" not in str(e.value)
    other = tmp_path / "other.pt"
    torch.save({"meta": {"format": 99}, "state_dict": {}}, str(other))
    with pytest.raises(WorldModelError, match="another format"):
        L.LearnedWorldModel(L.LearnedConfig(weights=str(other)))
    with pytest.raises(ValueError, match="weights not found"):
        make_world_model("learned", {"weights": str(tmp_path / "nope.pt")})
    with pytest.raises(ValueError, match="weights not found"):
        check_available("learned", weights=str(tmp_path / "nope.pt"))
    check_available("learned")  # the shipped weights


def test_scripts_reject_missing_weights_in_one_line(tmp_path):
    import subprocess
    import sys
    r = subprocess.run([sys.executable, str(ROOT / "scripts" / "eval_world_model.py"), "--weights",
                        str(tmp_path / "nope.pt")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "weights not found" in r.stderr


# ---------------------------------------------------------------------------- the backend

def test_imagine_contract(dut, requests):
    assert len(requests) == 3
    for r in requests:
        scene = dut.imagine(r)
        g = scene.gaussians
        assert isinstance(scene, ImaginedScene) and scene.is_metric and scene.own_labels and not scene.is_oracle
        assert len(g) > 0 and np.all(g.source == SOURCE_IMG) and np.all(g.traj_id == r.traj_id)
        assert np.all(np.isfinite(g.means)) and g.confidences.min() >= 0 and g.confidences.max() <= 1
        assert len(scene.info["kind"]) == len(g)
        assert scene.info["hidden_cells_reached"] > 0


def test_inference_is_deterministic(dut, requests):
    a = dut.imagine(requests[0]).gaussians
    other = L.LearnedWorldModel()
    b = other.imagine(requests[0]).gaussians
    for f in ("means", "labels", "confidences", "radii"):
        assert np.array_equal(getattr(a, f), getattr(b, f))


def test_trajectories_reveal_different_parts(dut, requests):
    cells = []
    for r in requests:
        s = dut.imagine(r)
        k = s.info["kind"] != L.KIND_OBSERVED
        cells.append({tuple(v) for v in np.round(s.gaussians.means[k][:, [0, 2]] / 0.1).astype(int)})
    assert cells[0] != cells[1]


def _cells_E(obs, X_WC, means_hat):
    X_EWhat = np.linalg.inv(obs.X_WE) @ X_WC
    p = means_hat @ X_EWhat[:3, :3].T + X_EWhat[:3, 3]
    j = np.floor((p[:, 0] - obs.x_min) / obs.resolution).astype(int)
    i = np.floor((p[:, 1] - obs.y_min) / obs.resolution).astype(int)
    return i, j, p


def test_no_imagined_primitive_in_observed_free_space(dut, requests):
    for r in requests:
        s = dut.imagine(r)
        obs = r.observed_map
        i, j, _ = _cells_E(obs, r.X_WC, s.gaussians.means)
        ok = (i >= 0) & (i < obs.shape[0]) & (j >= 0) & (j < obs.shape[1])
        assert ok.all()
        kind = s.info["kind"]
        imagined = kind != L.KIND_OBSERVED
        assert not obs.known[i[imagined], j[imagined]].any(), "an imagined primitive in an observed cell"
        assert not obs.free[i, j].any(), "a primitive in observed free space"
        assert obs.occupied[i[~imagined], j[~imagined]].all()


def test_needs_the_observed_map(dut, requests):
    r = dataclasses.replace(requests[0], observed_map=None)
    with pytest.raises(WorldModelError, match="observed_map"):
        dut.imagine(r)


def test_pipeline_end_to_end_metric_and_own_labels(dut, start):
    frame, occ, g_obs, trajs = start
    res = imagine_futures(frame, trajs, dut, g_obs, seed=0, text_prompt="find the cat", occupancy=occ)
    assert res.num_accepted == len(trajs), [f.reason for f in res.futures]
    for f in res.futures:
        assert f.is_metric and f.scale_applied == 1.0 and f.alignment_confidence >= 0
        assert f.backend_info["scale_check"] in ("ok", "deviates") or f.backend_info["scale_check"].startswith("unchecked")
        assert f.num_own_labels_kept > 0
    assert len(res.g_img) > 0
    # Without the occupancy map the backend gets no observed map: every future rejected, clearly.
    res2 = imagine_futures(frame, trajs, dut, g_obs, seed=0, text_prompt="find the cat")
    assert res2.num_accepted == 0 and all("observed_map" in f.reason for f in res2.futures)


def test_leakage_identical_observation_identical_futures(dut):
    """Two scenes identical in everything the robot observes at the start, different behind the
    sofa (the cat moved 0.3 m and a backpack added there): identical futures."""
    sc_a = load_scenario(CAT_YAML)
    sc_b = dataclasses.replace(sc_a, objects=[dataclasses.replace(o, center=[o.center[0] + 0.3, o.center[1]])
                                              if o.category == "cat" else o for o in sc_a.objects]
                               + [dataclasses.replace(sc_a.objects[1], category="backpack", center=[4.0, 4.2])])
    fa, occ_a, g_a, tr_a = observe(sc_a)
    fb, occ_b, g_b, tr_b = observe(sc_b)
    assert np.array_equal(fa.depth, fb.depth) and np.array_equal(fa.labels, fb.labels)  # the precondition
    ra = imagine_futures(fa, tr_a, dut, g_a, seed=3, text_prompt="find the cat", occupancy=occ_a)
    rb = imagine_futures(fb, tr_b, dut, g_b, seed=3, text_prompt="find the cat", occupancy=occ_b)
    assert ra.num_accepted > 0
    for f in ("means", "labels", "confidences"):
        assert np.array_equal(getattr(ra.g_img, f), getattr(rb.g_img, f))


def test_registry_builds_it_without_a_scenario():
    wm = make_world_model("learned")
    assert wm.name == "learned" and not wm.is_oracle and wm.is_metric


# ---------------------------------------------------------------------------- protocol growth

def test_observed_map_crop_frame():
    occ = OccupancyMap(origin=(0.0, 0.0), resolution=0.05, cells=np.full((200, 200), UNKNOWN, np.uint8))
    cells = occ.cells
    cells[100:120, 100:140] = FREE  # x 5.0-7.0, y 5.0-6.0
    cells[110, 130] = OCCUPIED  # x 6.5, y 5.5
    X_WC = np.eye(4)
    X_WC[:3, :3] = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]])  # Drake camera looking along +x
    X_WC[:3, 3] = [5.0, 5.5, 0.45]
    g = make_gaussians(np.array([[6.52, 5.52, 0.3], [6.52, 5.52, 0.5]]), labels=[categories.id_of("sofa")] * 2)
    obs = build_observed_map(occ, g, X_WC, ObservedMapSpec())
    assert np.allclose(egocentric_frame(X_WC)[:3, 3], [5.0, 5.5, 0.0])
    j, i = int((1.52 - obs.x_min) / 0.1), int((0.02 - obs.y_min) / 0.1)
    assert obs.occupied[i, j] and obs.known[i, j]
    assert obs.category[i, j] == categories.id_of("sofa") and math.isclose(obs.height[i, j], 0.5, abs_tol=1e-6)
    assert obs.free[i, j - 3] and not obs.known[i, j + 10]


def test_remote_explicitly_ignores_the_observed_map(requests):
    pytest.importorskip("httpx")
    from systems.imagination.world_models import flashworld_format as fw
    from systems.imagination.world_models.remote import RemoteWorldModel
    assert RemoteWorldModel.observed_map_spec is None
    r = requests[0]
    a = fw.encode_request_bytes(r)
    b = fw.encode_request_bytes(dataclasses.replace(r, observed_map=None))
    assert a == b


class _Fixed:
    name = "fixed (test)"
    is_oracle = False

    def __init__(self, scene):
        self.scene = scene

    def imagine(self, request):
        return self.scene


def test_metric_scene_is_checked_not_rescaled(start):
    """A metric backend's scale is measured and reported, never applied; the same scene from a
    non-metric backend is rescaled."""
    frame, occ, g_obs, trajs = start
    from systems.perception.observation import backproject_depth
    p_C, valid, _, _ = backproject_depth(frame.depth, frame.K, stride=4)
    pts = p_C[valid] * 0.5  # a half-scale copy of the observation, in Ŵ
    g = make_gaussians(pts, radii=0.02, source=SOURCE_IMG, traj_id=0)
    metric = ImaginedScene(gaussians=g, backend="t", is_oracle=False, wall_time_s=0.0, is_metric=True)
    plain = dataclasses.replace(metric, is_metric=False)
    rm = imagine_futures(frame, trajs[:1], _Fixed(metric), g_obs)
    rp = imagine_futures(frame, trajs[:1], _Fixed(plain), g_obs)
    fm, fp = rm.futures[0], rp.futures[0]
    assert fm.accepted and fp.accepted
    assert fm.scale_applied == 1.0 and fm.scale_deviates and math.isclose(fm.scale, 2.0, rel_tol=0.05)
    assert math.isclose(fp.scale_applied, 2.0, rel_tol=0.05) and not fp.scale_deviates


def test_own_labels_kept_where_no_view_votes(start):
    frame, occ, g_obs, trajs = start
    # Far behind everything the camera sees (15 m ahead): no depth-consistent vote.
    pts = np.array([[0.0, 0.0, 15.0], [0.1, 0.0, 15.0]])
    g = make_gaussians(pts, labels=[categories.id_of("cat")] * 2, source=SOURCE_IMG, traj_id=0)
    scene = ImaginedScene(gaussians=g, backend="t", is_oracle=False, wall_time_s=0.0, is_metric=True, own_labels=True)
    res = imagine_futures(frame, trajs[:1], _Fixed(scene), g_obs)
    f = res.futures[0]
    assert f.accepted and f.num_own_labels_kept == 2 and f.labels == {"cat": 2}
