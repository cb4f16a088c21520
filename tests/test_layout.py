"""Tests of the `layout` world-model backend (a geometric layout prior, not a generative model)."""

import math

import numpy as np
import pytest
import scipy.ndimage

from scenes import categories
from scenes.mesh import SceneRaycaster, scenario_mesh
from scenes.scenario import parse_scenario
from models.go2.params import load_go2_params
from systems.gaussians import SOURCE_IMG, gaussians_problems
from systems.decision.language_prior import LanguagePrior
from systems.imagination.world_models.base import (ImaginationRequest, WorldModel, WorldModelError,
                                                   X_WhatC_from_world)
from systems.imagination.world_models.layout import (KIND_FLOOR, KIND_HYPOTHESIS, KIND_REPROJECTED,
                                                     LayoutConfig, LayoutWorldModel, carved, fit_floor,
                                                     observe)

# A 6 x 5 m room, a sofa 2.4 m in front of the camera, a cat behind it; every wall within range.
ROOM_YAML = """
format: 1
name: sofa_room
target: cat
instruction: "find the cat hiding behind the sofa"
start: {xy: [1.0, 2.5], yaw_deg: 0}
floor: {min: [0.0, 0.0], max: [6.0, 5.0]}
walls:
  - {start: [0, 0], end: [6, 0]}
  - {start: [6, 0], end: [6, 5]}
  - {start: [6, 5], end: [0, 5]}
  - {start: [0, 5], end: [0, 0]}
objects:
  - {category: sofa, center: [3.6, 2.5], size: [2.0, 0.9, 0.8], yaw_deg: 90}
  - {category: cat, center: [4.5, 2.5], size: [0.45, 0.20, 0.30]}
"""
# Sofa footprint in W: x in [3.15, 4.05], y in [1.5, 3.5]; behind it (from the camera): x > 4.05.

# A wall with a door gap in front of the camera, a farther wall seen through the gap.
DOOR_YAML = """
format: 1
name: door_room
target: cat
start: {xy: [0.8, 2.0], yaw_deg: 0}
floor: {min: [0.0, 0.0], max: [7.0, 4.0]}
walls:
  - {start: [0, 0], end: [7, 0]}
  - {start: [7, 0], end: [7, 4]}
  - {start: [7, 4], end: [0, 4]}
  - {start: [0, 4], end: [0, 0]}
  - {start: [3, 0], end: [3, 1.5]}
  - {start: [3, 2.6], end: [3, 4]}
objects:
  - {category: chair, center: [2.0, 1.0], size: [0.5, 0.5, 0.9]}
  - {category: cat, center: [5.0, 3.0], size: [0.45, 0.20, 0.30]}
"""

W, H = 640, 480


@pytest.fixture(scope="module")
def params():
    return load_go2_params()


def camera_pose(xy, yaw_deg, params, height=None):
    """X_WC of the Go2 head camera for a base at xy, yaw."""
    yaw = math.radians(yaw_deg)
    X_WB = np.eye(4)
    X_WB[:3, :3] = [[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]]
    X_WB[:2, 3] = xy
    X = X_WB @ params.camera.X_BC()
    if height is not None:
        X[2, 3] = height
    return X


def look_at(p, target):
    z = target - p
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    X = np.eye(4)
    X[:3, :3] = np.stack([x, y, z], axis=1)
    X[:3, 3] = p
    return X


def orbit(X_WC, center_xy, sweep_deg, n=24, lift=0.0, look_z=None):
    """World camera poses orbiting center_xy from the current camera, looking at the centre."""
    p0 = X_WC[:3, 3]
    c = np.asarray(center_xy, float)
    r = np.linalg.norm(p0[:2] - c)
    th0 = math.atan2(p0[1] - c[1], p0[0] - c[0])
    out = []
    for k in range(n):
        eta = k / (n - 1)
        th = th0 + math.radians(sweep_deg) * eta
        p = np.array([c[0] + r * math.cos(th), c[1] + r * math.sin(th),
                      p0[2] + lift * math.sin(math.pi * eta)])
        tgt = np.array([c[0], c[1], p[2] if look_z is None else look_z])
        out.append(look_at(p, tgt))
    return np.stack(out)


def render_request(yaml_text, params, *, xy=None, yaw=None, kind="L", sweep=70.0, lift=0.0,
                   center=None, seed=0, labels=True):
    sc = parse_scenario(yaml_text)
    rc = SceneRaycaster(scenario_mesh(sc))
    X_WC = camera_pose(sc.start.xy if xy is None else xy, sc.start.yaw_deg if yaw is None else yaw,
                       params)
    K = params.camera.intrinsics(W, H)
    depth, lab, rgb, _ = rc.render(K, X_WC, W, H, params.camera.depth_min, params.camera.depth_max)
    center = sc.objects[0].center if center is None else center
    traj_W = orbit(X_WC, center, sweep, lift=lift, look_z=0.3 if lift else None)
    req = ImaginationRequest(rgb=rgb, depth=depth, labels=lab if labels else None, K=K, X_WC=X_WC,
                             kind=kind, X_WhatC=X_WhatC_from_world(X_WC, traj_W), traj_id=1,
                             seed=seed, text_prompt=sc.instruction)
    return req, sc, rc


@pytest.fixture(scope="module")
def room(params):
    return render_request(ROOM_YAML, params)


@pytest.fixture(scope="module")
def dut():
    return LayoutWorldModel(LayoutConfig(), prior=LanguagePrior.load())


@pytest.fixture(scope="module")
def room_scene(room, dut):
    return dut.imagine(room[0])


def to_world(X_WC, p):
    return p @ X_WC[:3, :3].T + X_WC[:3, 3]


def test_protocol_and_output_contract(dut, room, room_scene):
    req = room[0]
    assert isinstance(dut, WorldModel)
    assert dut.name == "layout" and dut.is_oracle is False
    g = room_scene.gaussians
    assert room_scene.backend == "layout" and room_scene.is_oracle is False
    assert "not a generative model" in room_scene.info["what"]
    assert room_scene.samples == LayoutConfig().samples
    assert gaussians_problems(g) == []
    assert len(g) > 1000
    assert np.all(g.source == SOURCE_IMG) and np.all(g.traj_id == req.traj_id)
    assert np.all(np.isfinite(g.means))
    kind = room_scene.info["kind"]
    assert kind.shape == (len(g),)
    # Imagined primitives are less confident than re-projected observed ones.
    assert g.confidences[kind != KIND_REPROJECTED].max() < g.confidences[kind == KIND_REPROJECTED].min()
    assert np.all(g.confidences[kind == KIND_HYPOTHESIS] <= 0.2 + 1e-6)
    np.testing.assert_allclose(g.opacities, g.confidences)


def test_floor_fit_is_metric(room, params):
    req = room[0]
    cfg = LayoutConfig()
    obs = observe(req, cfg)
    up_g = req.X_WC[2, :3]
    floor = fit_floor(obs, up_g, cfg)
    assert floor.source == "fit"
    # The camera is 0.45 m above the floor (scale 1: the layout is metric).
    assert floor.offset == pytest.approx(-params.camera.z, abs=0.02)
    assert np.degrees(np.arccos(np.clip(floor.up @ up_g, -1, 1))) < 2.0


def test_reprojected_points_are_observed_surfaces(room, room_scene):
    req = room[0]
    g = room_scene.gaussians
    rep = room_scene.info["kind"] == KIND_REPROJECTED
    assert rep.sum() > 500
    # They lie on the observed depth (the first pose is the current view).
    p = g.means[rep]
    u = np.floor(req.K[0, 0] * p[:, 0] / p[:, 2] + req.K[0, 2]).astype(int)
    v = np.floor(req.K[1, 1] * p[:, 1] / p[:, 2] + req.K[1, 2]).astype(int)
    np.testing.assert_allclose(p[:, 2], req.depth[v, u], atol=1e-3)
    np.testing.assert_array_equal(g.labels[rep], req.labels[v, u])


def test_free_floor_behind_the_sofa(room, room_scene):
    req, sc, _ = room
    g = room_scene.gaussians
    kind = room_scene.info["kind"]
    pW = to_world(req.X_WC, g.means)
    floor = (g.labels == categories.FLOOR) & (kind == KIND_FLOOR)
    behind = floor & (pW[:, 0] > 4.1) & (pW[:, 0] < 5.9) & (pW[:, 1] > 1.5) & (pW[:, 1] < 3.5)
    assert behind.sum() >= 20, behind.sum()
    # On the real floor (z = 0), inside the room.
    assert np.all(np.abs(pW[floor, 2]) < 0.05)
    # The imagined occluder back is labelled sofa and lies behind the sofa front (x > 3.15).
    occ = room_scene.info["occluder"]
    assert occ is not None and occ["label"] == categories.id_of("sofa")
    back = (kind == 3)
    assert back.sum() > 50
    assert np.all(pW[back, 0] > 3.1)


def observed_free_voxels(req, voxel=0.1, step=0.03, tol=0.1, stride=4, extent=7.0):
    """Ray carving on a coarse voxel grid in Ŵ: voxels crossed by a camera ray before its
    observed hit (minus tol), eroded by one voxel in all 26 directions (a voxel counts as free
    only if its whole neighbourhood was crossed: surface thickness and silhouette tolerance)."""
    K = req.K
    d = req.depth[::stride, ::stride].astype(float)
    vv, uu = np.mgrid[0:req.depth.shape[0]:stride, 0:req.depth.shape[1]:stride]
    rays = np.stack([(uu + 0.5 - K[0, 2]) / K[0, 0], (vv + 0.5 - K[1, 2]) / K[1, 1],
                     np.ones_like(d)], -1)
    ok = np.isfinite(d) & (d > 0)
    n = int(np.ceil(extent / voxel))
    grid = np.zeros((2 * n, 2 * n, 2 * n), bool)
    ts = np.arange(step, 6.0, step)
    for t in ts:
        m = ok & (t < d - tol)
        if not m.any():
            break
        pts = rays[m] * t
        ijk = np.floor(pts / voxel).astype(int) + n
        grid[ijk[:, 0], ijk[:, 1], ijk[:, 2]] = True
    return scipy.ndimage.binary_erosion(grid, structure=np.ones((3, 3, 3), bool)), voxel, n


def assert_no_primitive_in_observed_free_space(req, scene, include_floor=False):
    free, voxel, n = observed_free_voxels(req)
    g = scene.gaussians
    m = np.ones(len(g), bool) if include_floor else g.labels != categories.FLOOR
    ijk = np.floor(g.means[m] / voxel).astype(int) + n
    inside = np.all((ijk >= 0) & (ijk < 2 * n), axis=1)
    bad = np.zeros(len(ijk), bool)
    bad[inside] = free[ijk[inside, 0], ijk[inside, 1], ijk[inside, 2]]
    kinds = scene.info["kind"][m][bad]
    assert not bad.any(), f"{bad.sum()} primitives in observed free space, kinds {np.bincount(kinds)}"


def test_nothing_in_observed_free_space_room(room, room_scene):
    assert_no_primitive_in_observed_free_space(room[0], room_scene)


@pytest.mark.parametrize("sweep,lift", [(-70.0, 0.0), (0.0, 1.2)])
def test_nothing_in_observed_free_space_other_trajectories(params, dut, sweep, lift):
    req, _, _ = render_request(ROOM_YAML, params, sweep=sweep, lift=lift, kind="U" if lift else "R")
    scene = dut.imagine(req)
    assert_no_primitive_in_observed_free_space(req, scene)


def test_door_gap_is_not_walled_over(params, dut):
    """The fitted wall's extensions must not close the door the camera sees through."""
    req, sc, _ = render_request(DOOR_YAML, params, center=(3.0, 2.0), sweep=50.0)
    scene = dut.imagine(req)
    assert scene.info["walls"] >= 1
    assert_no_primitive_in_observed_free_space(req, scene, include_floor=True)
    pW = to_world(req.X_WC, scene.gaussians.means)
    wall = (scene.gaussians.labels == categories.WALL) & (scene.info["kind"] != KIND_REPROJECTED)
    in_gap = wall & (np.abs(pW[:, 0] - 3.0) < 0.15) & (pW[:, 1] > 1.7) & (pW[:, 1] < 2.4) & (pW[:, 2] < 1.5)
    assert in_gap.sum() == 0


def test_carving_helper(room):
    req = room[0]
    cfg = LayoutConfig()
    obs = observe(req, cfg)
    # Halfway to every observed hit is free; just behind it is not.
    P = obs.P[obs.valid]
    assert carved(0.5 * P, obs, cfg).mean() > 0.95
    assert not carved(1.1 * P, obs, cfg).any()


def test_deterministic_in_seed_and_stochastic_across_seeds(room, dut):
    req = room[0]
    a = dut.imagine(req)
    b = dut.imagine(req)
    np.testing.assert_array_equal(a.gaussians.means, b.gaussians.means)
    req2 = ImaginationRequest(**{**req.__dict__, "seed": 7})
    c = dut.imagine(req2)
    assert a.info["thickness"] != c.info["thickness"]


def test_ensemble_disagreement_lowers_confidence(room):
    req = room[0]
    one = LayoutWorldModel(LayoutConfig(samples=1, object_hypotheses=False)).imagine(req)
    many = LayoutWorldModel(LayoutConfig(samples=4, object_hypotheses=False)).imagine(req)
    assert many.samples == 4
    occ1 = one.gaussians.confidences[one.info["kind"] == 3]
    occ4 = many.gaussians.confidences[many.info["kind"] == 3]
    # Different thicknesses disagree on where the back is: the mean confidence drops.
    assert occ4.mean() < occ1.mean()
    assert 0 < many.info["agreement_mean"] < 1


def test_object_hypothesis_behind_the_occluder(room):
    req, sc, _ = room
    cfg = LayoutConfig(samples=4, hypothesis_rate=10.0)  # p = min(1, 10 rel): always try
    scene = LayoutWorldModel(cfg, prior=LanguagePrior.uniform(0.5)).imagine(req)
    info = scene.info["hypothesis"]
    assert info["target"] == "cat" and any(info["placed"])
    g = scene.gaussians
    h = scene.info["kind"] == KIND_HYPOTHESIS
    assert h.any()
    assert np.all(g.labels[h] == categories.id_of("cat"))
    assert np.all(g.confidences[h] <= 0.2 + 1e-6)
    pW = to_world(req.X_WC, g.means[h])
    assert np.all(pW[:, 0] > 3.15 + 0.3)  # behind the sofa front (x = 3.15) + the thinnest back
    assert np.all(pW[:, 2] > -0.05) and np.all(pW[:, 2] < 0.5)  # on the floor
    off = LayoutWorldModel(LayoutConfig(object_hypotheses=False)).imagine(req)
    assert not np.any(off.info["kind"] == KIND_HYPOTHESIS)


def test_without_labels_and_prompt(params, dut):
    req, _, _ = render_request(ROOM_YAML, params, labels=False)
    req.text_prompt = ""
    scene = dut.imagine(req)
    assert gaussians_problems(scene.gaussians) == []
    assert scene.info["hypothesis"] is None
    assert np.any(scene.info["kind"] == KIND_FLOOR)


def test_nan_depth_pixels_are_filtered(room, dut):
    req = room[0]
    depth = req.depth.copy()
    depth[::3, ::5] = np.nan
    depth[:40] = np.inf
    scene = dut.imagine(ImaginationRequest(**{**req.__dict__, "depth": depth}))
    assert gaussians_problems(scene.gaussians) == []


@pytest.mark.parametrize("change,match", [
    (dict(depth=np.zeros((H, W), np.float32)), "no valid pixel"),
    (dict(depth=np.full((H, W), np.nan, np.float32)), "no valid pixel"),
    (dict(depth=np.zeros((0, 0), np.float32)), "non-empty"),
    (dict(X_WhatC=np.zeros((0, 4, 4))), "trajectory"),
    (dict(X_WhatC=np.zeros((24, 4, 4))), "rigid"),
    (dict(X_WhatC=np.full((24, 4, 4), np.nan)), "finite"),
    (dict(X_WC=np.full((4, 4), np.nan)), "X_WC"),
    (dict(X_WC=np.zeros((4, 4))), "X_WC"),
    (dict(K=np.zeros((3, 3))), "K"),
])
def test_bad_input_raises_world_model_error(room, dut, change, match):
    req = room[0]
    bad = ImaginationRequest(**{**req.__dict__, **change})
    with pytest.raises(WorldModelError, match=match):
        dut.imagine(bad)


def test_too_few_valid_pixels(room, dut):
    req = room[0]
    depth = np.zeros_like(req.depth)
    depth[240, 320] = 2.0
    with pytest.raises(WorldModelError, match="valid depth points"):
        dut.imagine(ImaginationRequest(**{**req.__dict__, "depth": depth}))


def test_no_floor_in_view_uses_prior(room, dut):
    """Staring at a wall: no floor fit, the gravity/camera-height prior is used, no NaN."""
    req = room[0]
    depth = np.full_like(req.depth, 1.5)
    scene = dut.imagine(ImaginationRequest(**{**req.__dict__, "depth": depth, "labels": None}))
    assert scene.info["floor"]["source"].startswith("gravity prior")
    assert gaussians_problems(scene.gaussians) == []


def test_sampler_trajectories_cat_behind_sofa(dut):
    """The project's occluder sampler's L / R / U paths on the built-in scene."""
    from systems.imagination.world_models.layout import demo_requests

    reqs = demo_requests()
    assert sorted(r.kind for r in reqs) == ["L", "R", "U"]
    behind = 0
    for r in reqs:
        scene = dut.imagine(r)
        assert gaussians_problems(scene.gaussians) == []
        assert scene.info["occluder"]["label"] == categories.id_of("sofa")
        assert_no_primitive_in_observed_free_space(r, scene)
        g = scene.gaussians
        pW = to_world(r.X_WC, g.means)
        # Sofa footprint x in [3, 5], y in [2.55, 3.45] (backrest at +y); the cat is behind it.
        floor = (scene.info["kind"] == KIND_FLOOR)
        behind += int(np.sum(floor & (pW[:, 0] > 3.0) & (pW[:, 0] < 5.0) & (pW[:, 1] > 3.5)
                             & (pW[:, 1] < 5.9)))
    assert behind >= 20


PIT_YAML = """
format: 1
name: pit_room
target: cat
start: {xy: [1.0, 2.5], yaw_deg: 0}
floor: {min: [0.0, 0.0], max: [6.0, 5.0]}
walls:
  - {start: [0, 0], end: [6, 0]}
  - {start: [6, 0], end: [6, 5]}
  - {start: [6, 5], end: [0, 5]}
  - {start: [0, 5], end: [0, 0]}
objects:
  - {category: sofa, center: [4.4, 2.5], size: [2.0, 0.9, 0.8], yaw_deg: 90}
  - {category: cat, center: [5.3, 2.5], size: [0.45, 0.20, 0.30]}
hazards:
  - {kind: pit, center: [2.6, 2.5], size: [1.0, 1.6]}
"""


def test_no_floor_imagined_over_a_seen_pit(params, dut):
    req, sc, _ = render_request(PIT_YAML, params, sweep=40.0)
    scene = dut.imagine(req)
    assert_no_primitive_in_observed_free_space(req, scene, include_floor=True)
    pW = to_world(req.X_WC, scene.gaussians.means)
    floor = scene.gaussians.labels == categories.FLOOR
    over_pit = floor & (np.abs(pW[:, 0] - 2.6) < 0.4) & (np.abs(pW[:, 1] - 2.5) < 0.7) & (pW[:, 2] > -0.1)
    assert over_pit.sum() == 0
    assert np.any(scene.info["kind"] == KIND_FLOOR)


def test_far_trajectory_and_odd_labels(room, dut):
    req = room[0]
    far = req.X_WhatC.copy()
    far[5, :3, 3] = [0.0, 0.0, 1e4]
    with pytest.raises(WorldModelError, match="from the camera"):
        dut.imagine(ImaginationRequest(**{**req.__dict__, "X_WhatC": far}))
    odd = req.labels.copy()
    odd[req.labels == categories.id_of("sofa")] = 2_000_000_000  # an id outside the table
    scene = dut.imagine(ImaginationRequest(**{**req.__dict__, "labels": odd}))
    assert gaussians_problems(scene.gaussians) == []
    assert scene.info["occluder"]["label"] == 2_000_000_000
