"""Imagination pipeline (paper App. C): scale alignment, semantic transfer, fusion, failure handling."""

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from scenes import categories
from scenes.scenario import load_scenario
from systems.gaussians import SOURCE_IMG, SOURCE_OBS, Gaussians, make_gaussians
from systems.imagination.alignment import align_scale, estimate_scale, to_world
from systems.imagination.config import ImaginationConfig
from systems.imagination.fusion import fuse
from systems.imagination.pipeline import imagine_futures
from systems.imagination.rendering import splat_depth
from systems.imagination.transfer import LabelledView, transfer_labels
from systems.imagination.imagination_viz import imagination_summary, render_start_frame
from systems.imagination.occluder_sampler import CameraTrajectory, SamplerParams, sample_trajectories
from systems.types import RgbdFrame
from systems.voxels import shifted_voxel_keys as voxel_keys
from systems.imagination.world_models.base import ImaginedScene, NoImagination
from systems.imagination.world_models.oracle import OracleConfig, OracleWorldModel

ROOT = Path(__file__).resolve().parent.parent
CAT = categories.id_of("cat")
SOFA = categories.id_of("sofa")


@pytest.fixture(scope="module")
def start():
    sc = load_scenario(ROOT / "scenes" / "builtin" / "cat_behind_sofa.yaml")
    frame, X_WB, caster = render_start_frame(sc, width=320, height=240)
    sr = sample_trajectories(frame, X_WB, None, SamplerParams())
    assert len(sr.valid_trajectories) == 3, sr.reason
    return sc, frame, X_WB, caster, sr


def _oracle(caster, scale, **kw):
    return OracleWorldModel(caster, OracleConfig(fixed_scale=scale, pose_stride=3, **kw))


class FakeBackend:
    """Returns whatever ``make(request)`` builds (or raises it)."""

    is_oracle = False

    def __init__(self, make, name="fake (test)"):
        self.make = make
        self.name = name

    def imagine(self, request):
        out = self.make(request)
        if isinstance(out, Exception):
            raise out
        if isinstance(out, Gaussians):
            return ImaginedScene(gaussians=out, backend=self.name, is_oracle=False, wall_time_s=0.0)
        return out


# ----------------------------------------------------------------------------------------------
# Scale alignment
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("scale", [0.37, 2.6])
def test_alignment_recovers_known_scale_on_oracle_futures(start, scale):
    sc, frame, _, caster, sr = start
    res = imagine_futures(frame, sr.trajectories, _oracle(caster, scale), Gaussians(), seed=1)
    assert res.num_accepted == 3, res.reason
    for f in res.futures:
        assert f.backend_info["true_scale"] == scale
        assert f.scale == pytest.approx(scale, rel=0.02)
        assert f.overlap > 0.5
    # Aligned futures are metric: the floor is back at z = 0.
    g = res.aligned[0]
    floor = g.labels == categories.FLOOR
    assert np.median(np.abs(g.means[floor, 2])) < 0.03


def test_future_with_no_overlap_is_rejected(start):
    _, frame, _, _, sr = start

    def behind(req):  # every primitive behind the camera (z < 0 in Ŵ)
        return make_gaussians(np.random.default_rng(0).uniform([-1, -1, -5], [1, 1, -1], (500, 3)),
                              source=SOURCE_IMG)

    def outside(req):  # far outside the field of view
        return make_gaussians(np.random.default_rng(0).uniform([50, -1, 1], [60, 1, 5], (500, 3)),
                              source=SOURCE_IMG)

    for make in (behind, outside):
        res = imagine_futures(frame, sr.trajectories, FakeBackend(make), Gaussians(), seed=0)
        assert res.num_accepted == 0
        for f in res.futures:
            assert not f.accepted and "overlap" in f.reason
            assert f.overlap == 0.0
        assert len(res.g_img) == 0


def test_estimate_scale_removes_outliers_and_checks_the_range():
    rng = np.random.default_rng(0)
    D = rng.uniform(1, 4, (60, 80))
    Dh = D / 1.7
    bad = rng.uniform(size=D.shape) < 0.2
    Dh[bad] *= rng.choice([0.1, 10.0], bad.sum())  # 20 % gross outliers
    est = estimate_scale(D, Dh, ImaginationConfig())
    assert est.ok and est.scale == pytest.approx(1.7, rel=1e-9)
    assert est.inlier_fraction == pytest.approx(1 - bad.mean(), abs=1e-9)
    assert estimate_scale(D, Dh, ImaginationConfig(outlier_rule="mad")).scale == pytest.approx(1.7, rel=1e-9)
    est = estimate_scale(D, D * 1e4, ImaginationConfig())
    assert not est.ok and "sane range" in est.reason
    small = np.zeros_like(D)
    small[:2, :2] = 1.0
    est = estimate_scale(D, small, ImaginationConfig())
    assert not est.ok and "min_overlap" in est.reason


def test_splat_depth_keeps_the_nearest_disc():
    K = np.array([[50.0, 0, 20], [0, 50, 15], [0, 0, 1]])
    means = np.array([[0.0, 0.0, 2.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0]])  # same pixel, one behind the camera
    d = splat_depth(means, np.array([0.1, 0.01, 1.0]), K, 40, 30, disc_min_px=0.75, disc_max_px=3.0)
    assert d[15, 20] == pytest.approx(1.0)  # nearest wins
    assert d[15, 22] == pytest.approx(2.0)  # only the far disc (2.5 px) reaches 2 px away
    assert d[15, 24] == 0.0
    assert np.count_nonzero(d) == np.count_nonzero(splat_depth(means[:1], [0.1], K, 40, 30))


# ----------------------------------------------------------------------------------------------
# Semantic transfer
# ----------------------------------------------------------------------------------------------


def test_semantic_transfer_votes_only_when_depth_consistent():
    K = np.array([[2.0, 0, 2], [0, 2, 2], [0, 0, 1]])  # 4x4 image, pixel (i, j) centre at ((j+.5-2)/2 z, ...)
    depth = np.full((4, 4), 2.0, np.float32)
    depth[0, 0] = 0.0  # invalid
    labels = np.full((4, 4), SOFA, np.int32)
    labels[1, 1] = CAT
    labels[3, 3] = 0  # unknown: no vote

    def at(i, j, z):  # point in the camera (= world) frame projecting to pixel (i, j) at depth z
        return [(j + 0.5 - 2) / 2 * z, (i + 0.5 - 2) / 2 * z, z]

    means = np.array([at(1, 1, 2.05),  # consistent (5 cm): CAT
                      at(1, 1, 2.5),  # 0.5 m behind the surface: keeps its label
                      at(2, 2, 1.95),  # consistent: SOFA
                      at(0, 0, 2.0),  # invalid observed depth: keeps
                      at(3, 3, 2.0),  # unknown label: keeps
                      [10.0, 0.0, 2.0],  # outside the image: keeps
                      [0.0, 0.0, -2.0]])  # behind the camera: keeps
    backend = np.array([0, 3, 0, 3, 3, 3, 3], np.int32)
    view = LabelledView(K=K, X_WC=np.eye(4), depth=depth, labels=labels)
    out, voted = transfer_labels(means, backend, [view], tau_d=0.10)
    assert out.tolist() == [CAT, 3, SOFA, 3, 3, 3, 3]
    assert voted.tolist() == [True, False, True, False, False, False, False]
    out, _ = transfer_labels(means, backend, [view], tau_d=0.10, vote_unknown=True)
    assert out[4] == 0
    # Multi-view vote: a second view (moved 1 m back) sees primitive 0 as TABLE with higher
    # agreement (ΔD = 0) than the first view's CAT vote (ΔD = 5 cm): weighted argmax.
    X2 = np.eye(4)
    X2[2, 3] = -1.0
    d2 = np.full((4, 4), 3.05, np.float32)
    view2 = LabelledView(K=K, X_WC=X2, depth=d2, labels=np.full((4, 4), categories.id_of("table"), np.int32))
    out, _ = transfer_labels(means[:1], backend[:1], [view, view2], tau_d=0.10)
    assert out[0] == categories.id_of("table")
    view2.weight = 0.1
    out, _ = transfer_labels(means[:1], backend[:1], [view, view2], tau_d=0.10)
    assert out[0] == CAT


def test_backend_labels_kept_without_votes_and_unknown_when_backend_has_none(start):
    _, frame, _, caster, sr = start
    # A label-free backend (like FlashWorld): the oracle's geometry with every label 0, no views.
    oracle = _oracle(caster, 1.3, return_views=False)

    def unlabeled(req):
        s = oracle.imagine(req)
        s.gaussians.labels[:] = 0
        return s

    res = imagine_futures(frame, sr.trajectories[:1], FakeBackend(unlabeled), Gaussians(), seed=0)
    f = res.futures[0]
    assert f.accepted and f.num_transferred > 0
    g = res.aligned[0]
    assert set(np.unique(g.labels)) <= {0} | set(np.unique(frame.labels).tolist())
    assert f.labels.get("unknown", 0) > 0  # hidden primitives keep the backend's 0 = unknown
    assert f.labels.get("sofa", 0) > 0  # visible ones got the observed label


# ----------------------------------------------------------------------------------------------
# Fusion
# ----------------------------------------------------------------------------------------------


def _g(rows, source, traj=-1):
    """rows: (x, y, z, label, conf, opacity, r, g, b)."""
    a = np.array(rows, float).reshape(-1, 9)
    return make_gaussians(a[:, :3], labels=a[:, 3].astype(int), confidences=a[:, 4], opacities=a[:, 5],
                          colors=a[:, 6:9], source=source, traj_id=traj)


def test_fusion_math_on_a_few_primitives():
    cfg = ImaginationConfig(voxel=0.1, label_agreement_confidence=False)
    # Two imagined primitives in voxel A from two trajectories, one imagined alone in voxel B.
    f0 = _g([(0.01, 0.01, 0.01, CAT, 0.6, 1, 1, 0, 0),
             (0.52, 0.0, 0.0, SOFA, 0.5, 1, 0, 1, 0)], SOURCE_IMG, traj=0)
    f1 = _g([(0.03, 0.03, 0.03, SOFA, 0.2, 1, 0, 0, 1)], SOURCE_IMG, traj=1)
    # One observed primitive in voxel C (shared with an imagined one from trajectory 1).
    obs = _g([(1.0, 1.0, 0.0, categories.FLOOR, 0.9, 1, 0.5, 0.5, 0.5)], SOURCE_OBS)
    f1b = _g([(1.02, 1.01, 0.02, CAT, 1.0, 1, 1, 1, 1)], SOURCE_IMG, traj=1)
    g_img, g_fuse, stats = fuse(obs, [f0, concat(f1, f1b)], cfg)
    assert len(g_img) == 3 and stats["num_img_absorbed"] == 1
    a = np.nonzero(np.isclose(g_img.means[:, 0], (0.6 * 0.01 + 0.2 * 0.03) / 0.8))[0]
    assert len(a) == 1
    a = a[0]
    assert g_img.means[a] == pytest.approx(np.array([0.6 * 0.01 + 0.2 * 0.03] * 3) / 0.8)
    assert g_img.colors[a] == pytest.approx([0.75, 0, 0.25])
    assert g_img.labels[a] == CAT and g_img.traj_id[a] == 0  # weighted vote 0.6 vs 0.2
    assert g_img.confidences[a] == pytest.approx((0.6 * 0.6 + 0.2 * 0.2) / 0.8)
    assert g_img.source[a] == SOURCE_IMG
    # keep mode: the observed primitive verbatim first, the absorbed imagined voxel not emitted.
    assert len(g_fuse) == 1 + 2
    assert g_fuse.means[0] == pytest.approx(obs.means[0]) and g_fuse.labels[0] == categories.FLOOR
    assert g_fuse.source.tolist() == [SOURCE_OBS, SOURCE_IMG, SOURCE_IMG]
    # merge mode: the observed voxel is re-merged with obs weight 10: observed source wins,
    # label vote 9.0 (floor) vs 1.0 (cat), weighted mean of the positions.
    _, g_m, _ = fuse(obs, [f0, concat(f1, f1b)], ImaginationConfig(voxel=0.1, observed_voxels="merge"))
    row = np.nonzero(g_m.source == SOURCE_OBS)[0]
    assert len(row) == 1
    row = row[0]
    assert g_m.labels[row] == categories.FLOOR and g_m.traj_id[row] == -1
    assert g_m.means[row] == pytest.approx((9.0 * obs.means[0] + 1.0 * f1b.means[0]) / 10.0)
    assert g_m.confidences[row] == pytest.approx(0.9)
    # Label agreement lowers the confidence of a voxel whose trajectories disagree.
    g2, _, _ = fuse(Gaussians(), [f0, f1], ImaginationConfig(voxel=0.1))
    b = np.argmin(np.linalg.norm(g2.means - 0.0, axis=1))
    assert g2.confidences[b] == pytest.approx((0.6 * 0.6 + 0.2 * 0.2) / 0.8 * 0.75)


def concat(*gs):
    from systems.gaussians import concat_gaussians
    return concat_gaussians(list(gs))


def _occupied_cells(g: Gaussians, voxel: float):
    obs = g.source == SOURCE_OBS
    return set(voxel_keys(g.means[obs], voxel).tolist())


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), mode=st.sampled_from(["keep", "merge"]), voxel=st.sampled_from([0.05, 0.1]))
def test_imagination_never_frees_an_occupied_cell(seed, mode, voxel):
    rng = np.random.default_rng(seed)
    n_obs, n_img = int(rng.integers(1, 300)), int(rng.integers(1, 400))
    obs = make_gaussians(rng.uniform(0, 1, (n_obs, 3)), labels=rng.integers(0, 10, n_obs),
                         confidences=rng.uniform(0, 1, n_obs), source=SOURCE_OBS)
    futures = [make_gaussians(rng.uniform(-0.2, 1.2, (n_img, 3)), labels=rng.integers(0, 10, n_img),
                              confidences=rng.uniform(0, 1, n_img), opacities=rng.uniform(0, 1, n_img),
                              source=SOURCE_IMG, traj_id=k) for k in range(3)]
    cfg = ImaginationConfig(voxel=voxel, observed_voxels=mode)
    g_img, g_fuse, _ = fuse(obs, futures, cfg)
    # Every observed voxel stays occupied by an observed primitive (and 2D cells: the xy
    # projection of the same voxel grid), and imagined voxels never turn an observed one into img.
    before = _occupied_cells(obs, voxel)
    after = _occupied_cells(g_fuse, voxel)
    assert before <= after
    assert after == before
    xy = lambda keys: {k >> 21 for k in keys}  # noqa: E731 - (i, j) part of the key
    assert xy(before) <= xy(after)
    assert np.all(g_img.source == SOURCE_IMG)
    if mode == "keep":  # observed primitives verbatim
        assert len(g_fuse) >= n_obs
        for name in ("means", "labels", "confidences", "colors", "radii"):
            assert np.array_equal(getattr(g_fuse, name)[:n_obs], getattr(obs, name))
        assert np.all(g_fuse.source[:n_obs] == SOURCE_OBS)


# ----------------------------------------------------------------------------------------------
# Bad input and backend failures
# ----------------------------------------------------------------------------------------------


def test_bad_frames_reject_every_future_with_a_reason(start):
    _, frame, _, caster, sr = start
    wm = _oracle(caster, 1.0)
    g_obs = make_gaussians(np.zeros((2, 3)))

    def variant(**kw):
        f = RgbdFrame(rgb=frame.rgb, depth=frame.depth, labels=frame.labels, K=frame.K, X_WC=frame.X_WC, timestamp=0.0)
        for k, v in kw.items():
            setattr(f, k, v)
        return f

    bad = {"empty depth": variant(depth=np.zeros((0, 0), np.float32), rgb=np.zeros((0, 0, 3), np.uint8),
                                  labels=np.zeros((0, 0), np.int32)),
           "all-invalid depth": variant(depth=np.zeros_like(frame.depth)),
           "NaN depth": variant(depth=np.full_like(frame.depth, np.nan)),
           "NaN pose": variant(X_WC=np.full((4, 4), np.nan)),
           "singular K": variant(K=np.zeros((3, 3)))}
    for what, f in bad.items():
        res = imagine_futures(f, sr.trajectories, wm, g_obs, seed=0)
        assert len(res.futures) == 3, what
        assert all(not r.accepted and r.reason.startswith("bad frame") for r in res.futures), what
        assert res.g_fuse is g_obs and len(res.g_img) == 0
    res = imagine_futures(None, sr.trajectories, wm, g_obs)
    assert res.num_accepted == 0 and "RgbdFrame" in res.reason


def test_bad_trajectories_and_backends_reject_only_that_future(start):
    _, frame, _, caster, sr = start
    good = sr.trajectories[0]
    empty = CameraTrajectory(kind="L", poses=np.zeros((0, 4, 4)), valid=True)
    nan = CameraTrajectory(kind="R", poses=np.full((24, 4, 4), np.nan), valid=True)
    invalid = CameraTrajectory(kind="U", poses=good.poses, valid=False, reason="blocked")
    res = imagine_futures(frame, [good, empty, nan, invalid], _oracle(caster, 1.0), Gaussians(), seed=0)
    acc = [f.accepted for f in res.futures]
    assert acc == [True, False, False, False]
    assert "N_pose >= 1" in res.futures[1].reason
    assert "not finite" in res.futures[2].reason
    assert "not valid" in res.futures[3].reason

    def nan_means(req):
        g = make_gaussians(np.ones((10, 3)), validate=False)
        g.means[3] = np.nan
        return g

    def wrong_shape(req):
        g = make_gaussians(np.ones((10, 3)), source=SOURCE_IMG)
        g.labels = np.zeros(7, np.int32)
        return g

    cases = {"raises": (lambda req: RuntimeError("GPU on fire"), "backend raised RuntimeError: GPU on fire"),
             "nan": (nan_means, "non-finite"),
             "empty": (lambda req: Gaussians(), "no Gaussians"),
             "wrong shapes": (wrong_shape, "invalid Gaussians"),
             "not a scene": (lambda req: 42, "not an ImaginedScene")}
    for what, (make, expect) in cases.items():
        res = imagine_futures(frame, sr.trajectories, FakeBackend(make), Gaussians(), seed=0)
        assert res.num_accepted == 0, what
        assert all(expect in f.reason for f in res.futures), (what, res.futures[0].reason)
    res = imagine_futures(frame, sr.trajectories, NoImagination(), Gaussians(), seed=0)
    assert res.num_accepted == 0 and "no Gaussians" in res.futures[0].reason and not res.is_oracle
    res = imagine_futures(frame, [], NoImagination(), Gaussians())
    assert res.futures == [] and res.reason == "no trajectories"


def test_weak_alignment_and_low_backend_confidence_keep_low_confidence(start):
    """c = c_backend · c_align: the backend's one confidence per primitive (issue 13: the opacity is
    not multiplied in again; a FlashWorld PLY's confidence already is its opacity)."""
    _, frame, _, caster, sr = start
    oracle = _oracle(caster, 1.0)

    def half(req):  # keep only the primitives on the right half of the current image
        s = oracle.imagine(req)
        g = s.gaussians
        keep = g.means[:, 0] > 0.3 * g.means[:, 2]
        from systems.gaussians import select_gaussians
        s.gaussians = select_gaussians(g, keep)
        s.gaussians.confidences[:] = 0.5
        return s

    def faint(req):  # the whole future at opacity 0.5, confidence untouched
        s = oracle.imagine(req)
        s.gaussians.opacities[:] = 0.5
        return s

    full = imagine_futures(frame, sr.trajectories[:1], oracle, Gaussians(), seed=0)
    part = imagine_futures(frame, sr.trajectories[:1], FakeBackend(half), Gaussians(), seed=0)
    assert full.futures[0].accepted and part.futures[0].accepted
    assert part.futures[0].overlap < 0.5 * full.futures[0].overlap
    assert np.max(part.aligned[0].confidences) < 0.5 * np.median(full.aligned[0].confidences)
    # one confidence per primitive: c = c_backend · c_align, whatever the opacity
    c_align = part.futures[0].alignment_confidence
    np.testing.assert_allclose(part.aligned[0].confidences, np.float32(0.5) * np.float32(c_align), rtol=1e-6)
    dim = imagine_futures(frame, sr.trajectories[:1], FakeBackend(faint), Gaussians(), seed=0)
    np.testing.assert_allclose(dim.aligned[0].confidences, full.aligned[0].confidences, rtol=1e-6)


def test_summary_schema(start):
    _, frame, _, caster, sr = start
    res = imagine_futures(frame, sr.trajectories, _oracle(caster, 0.5), Gaussians(), seed=0)
    doc = imagination_summary(sr, res)
    assert set(doc) == {"occluder", "trajectories", "futures"}
    assert set(doc["occluder"]) == {"category", "center_xy", "radius", "d_c", "theta_min", "theta_max"}
    assert doc["occluder"]["category"] == "sofa"
    t = doc["trajectories"][0]
    assert set(t) == {"kind", "valid", "reason", "poses"} and set(t["poses"][0]) == {"p_W", "yaw", "pitch"}
    assert [t["kind"] for t in doc["trajectories"]] == ["L", "R", "U"]
    f = doc["futures"][0]
    assert set(f) == {"kind", "scale", "overlap", "accepted", "reason", "num_gaussians", "labels"}
    assert all(isinstance(k, str) for k in f["labels"])
    import json
    json.dumps(doc)


def test_meshcat_drawing(start):
    from pydrake.geometry import Meshcat

    from systems.imagination.imagination_viz import draw_imagination_meshcat
    _, frame, _, caster, sr = start
    res = imagine_futures(frame, sr.trajectories, _oracle(caster, 0.5), Gaussians(), seed=0)
    meshcat = Meshcat()
    draw_imagination_meshcat(meshcat, frame, sr, res, "imagination")
    assert meshcat.HasPath("/drake/imagination/futures/0_L")
    assert meshcat.HasPath("/drake/imagination/trajectories/2_U/poses")
    assert meshcat.HasPath("/drake/imagination/current_view")


def test_align_and_to_world_roundtrip():
    rng = np.random.default_rng(3)
    K = np.array([[100.0, 0, 40], [0, 100, 30], [0, 0, 1]])
    # A fronto-parallel wall at 3 m seen by an 80x60 camera, imagined at scale 1/2.5.
    u, v = np.meshgrid(np.arange(80) + 0.5, np.arange(60) + 0.5)
    p = np.stack([(u - 40) / 100 * 3, (v - 30) / 100 * 3, np.full_like(u, 3.0)], -1).reshape(-1, 3)
    p += rng.normal(0, 0.002, p.shape)
    depth = np.full((60, 80), 3.0, np.float32)
    g = make_gaussians(p / 2.5, radii=0.015 / 2.5, source=SOURCE_IMG)
    est = align_scale(g, depth, K, ImaginationConfig(align_width=80))
    assert est.ok and est.scale == pytest.approx(2.5, rel=0.005)
    X_WC = np.eye(4)
    X_WC[:3, :3] = [[0, 0, 1], [-1, 0, 0], [0, -1, 0]]
    X_WC[:3, 3] = [1, 2, 0.45]
    gw = to_world(g, est.scale, X_WC)
    assert gw.means[:, 0] == pytest.approx(np.full(len(g), 4.0), abs=0.03)  # 3 m ahead of x = 1
    assert gw.radii == pytest.approx(np.full(len(g), 0.015), rel=0.01)
    assert math.isfinite(est.confidence) and 0 < est.confidence <= 1


def test_pipeline_never_changes_the_observed_map(start):
    _, frame, _, caster, sr = start
    from systems.imagination.rendering import depth_to_gaussians
    g_obs = depth_to_gaussians(frame.depth, frame.K, frame.X_WC, rgb=frame.rgb, labels=frame.labels,
                               stride=2, voxel=0.05)
    snapshot = {k: getattr(g_obs, k).copy() for k in ("means", "labels", "confidences", "source")}
    for mode in ("keep", "merge"):
        res = imagine_futures(frame, sr.trajectories, _oracle(caster, 0.8), g_obs,
                              ImaginationConfig(observed_voxels=mode), seed=0)
        assert res.num_accepted == 3
        assert res.fusion_stats["num_img_absorbed"] > 0  # imagined surfaces coincide with observed ones
        assert _occupied_cells(res.g_fuse, 0.05) == _occupied_cells(g_obs, 0.05)
        for k, v in snapshot.items():  # the input is never mutated
            assert np.array_equal(getattr(g_obs, k), v)
        if mode == "keep":
            assert np.array_equal(res.g_fuse.means[:len(g_obs)], g_obs.means)
        assert np.all(res.g_fuse.source[len(g_obs) if mode == "keep" else 0:] >= 0)
        img = res.g_fuse.source == SOURCE_IMG
        assert np.all(res.g_fuse.traj_id[img] >= 0) and np.all(res.g_fuse.traj_id[~img] == -1)


def test_configs_load_from_yaml():
    from pydrake.common.yaml import yaml_load_typed
    cfg = yaml_load_typed(schema=ImaginationConfig, data="voxel: 0.1\nobserved_voxels: merge\ntau_d: 0.2")
    assert cfg.voxel == 0.1 and cfg.observed_voxels == "merge" and cfg.tau_d == 0.2 and cfg.min_overlap == 0.05
    with pytest.raises(Exception):
        yaml_load_typed(schema=ImaginationConfig, data="voxle: 0.1")
    with pytest.raises(ValueError):
        imagine_futures(None, [], NoImagination(), None, ImaginationConfig(outlier_rule="magic"))


def test_a_faithful_future_passes_the_confidence_thresholds(start):
    """issue 13 item 5: imagined floor that a correct future shows is confident enough to count as
    navigable support (value map) and is not 'uncertain' for R (FAVM); the layout prior's floor next
    to the observed floor passes too, its far, speculative floor does not."""
    from systems.decision.favm import FavmParams
    from systems.decision.value_map import ValueMapParams
    from systems.imagination.world_models.layout import LayoutWorldModel

    _, frame, _, caster, sr = start
    thresholds = max(FavmParams().low_confidence, ValueMapParams().imagined_min_confidence)
    oracle = imagine_futures(frame, sr.trajectories, _oracle(caster, 1.0), Gaussians(), seed=0)
    layout = imagine_futures(frame, sr.trajectories, LayoutWorldModel(), Gaussians(), seed=0, text_prompt="find the cat")
    for res, share in ((oracle, 0.95), (layout, 0.25)):
        g = res.g_img
        floor = np.abs(g.means[:, 2]) < 0.05
        assert floor.sum() > 100
        assert np.mean(g.confidences[floor] >= thresholds) >= share, (res.backend, np.median(g.confidences[floor]))
