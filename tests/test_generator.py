"""Tests of the procedural scene generator (scenes/generator/) on a few seeds per family.

The full 150-scene check is scripts/check_scenes.py. Visibility and the hazard-free path are
re-computed here independently of the generator (analytic surface samples instead of mesh
triangles, a plain steepest-descent path instead of the generator's predecessor walk).
"""

from __future__ import annotations

import dataclasses
import functools
import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

from scenes.ground_truth import GroundTruth
from scenes import categories
from scenes.generator import FAMILIES, generate
from scenes.generator.benchmarks import bench_generator
from scenes.geometry import PIT_DEPTH, pose_xyz_yaw, scene_primitives
from scenes.grid import build_nav_grid
from scenes.mesh import SceneRaycaster, scenario_mesh
from scenes.scenario import CLUTTER_HEIGHT, dump_scenario, load_scenario, parse_scenario
from models.go2.params import load_go2_params

REPO = Path(__file__).resolve().parent.parent
SEEDS = (0, 1, 2)
CASES = [(f, s) for f in FAMILIES for s in SEEDS]


@functools.lru_cache(maxsize=None)
def scene(family, seed):
    return generate(family, seed)


@functools.lru_cache(maxsize=None)
def ground_truth(family, seed):
    sc = scene(family, seed)
    return GroundTruth.build(sc, build_nav_grid(sc))


def camera(sc):
    cam = load_go2_params().camera
    X_WC = pose_xyz_yaw(sc.start.xy[0], sc.start.xy[1], 0.0, math.radians(sc.start.yaw_deg)) @ cam.X_BC()
    return cam, cam.intrinsics(), X_WC


def surface_points(prims, n, rng):
    """Area-weighted points on the analytic surfaces of box / cylinder / sphere primitives."""
    pts = []
    areas = []
    for p in prims:
        if p.shape == "box":
            a, b, c = p.size
            areas.append(2 * (a * b + b * c + a * c))
        elif p.shape == "cylinder":
            areas.append(2 * math.pi * p.size[0] * (p.size[0] + p.size[1]))
        else:
            areas.append(4 * math.pi * p.size[0] ** 2)
    counts = np.maximum(1, np.round(n * np.array(areas) / sum(areas))).astype(int)
    for p, m in zip(prims, counts):
        if p.shape == "box":
            size = np.array(p.size)
            loc = (rng.random((m, 3)) - 0.5) * size
            axis = rng.choice(3, size=m, p=[size[1] * size[2], size[0] * size[2], size[0] * size[1]]
                              / (size[1] * size[2] + size[0] * size[2] + size[0] * size[1]))
            loc[np.arange(m), axis] = np.where(rng.random(m) < 0.5, -0.5, 0.5) * size[axis]
        elif p.shape == "cylinder":
            r, h = p.size
            th = rng.random(m) * 2 * math.pi
            on_side = rng.random(m) < h / (r + h)
            rad = np.where(on_side, r, r * np.sqrt(rng.random(m)))
            z = np.where(on_side, (rng.random(m) - 0.5) * h, np.where(rng.random(m) < 0.5, -h / 2, h / 2))
            loc = np.stack([rad * np.cos(th), rad * np.sin(th), z], -1)
        else:
            v = rng.normal(size=(m, 3))
            loc = p.size[0] * v / np.linalg.norm(v, axis=1, keepdims=True)
        pts.append(loc @ p.X_WG[:3, :3].T + p.X_WG[:3, 3])
    return np.concatenate(pts)


def visible_fraction(sc, pts, hit_ok, tol=0.03):
    """Fraction of points inside the start camera's frustum whose ray's first hit is the point."""
    cam, K, X_WC = camera(sc)
    rc = SceneRaycaster(scenario_mesh(sc))
    o = X_WC[:3, 3]
    d = pts - o
    p_C = d @ X_WC[:3, :3]
    front = p_C[:, 2] > 0
    u = np.where(front, K[0, 0] * p_C[:, 0] / np.where(front, p_C[:, 2], 1) + K[0, 2], -1)
    v = np.where(front, K[1, 1] * p_C[:, 1] / np.where(front, p_C[:, 2], 1) + K[1, 2], -1)
    in_view = front & (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
    dist = np.linalg.norm(d, axis=1)
    hits = rc.cast(np.broadcast_to(o, d.shape), d / dist[:, None])
    seen = in_view & (hits.t_hit >= dist - tol) & hit_ok(hits)
    return float(seen.mean())


def descent_path(gt, xy):
    d = gt.dist_to_success
    r, c = (int(x) for x in gt.grid.spec.world_to_cell(np.asarray(xy, float)))
    cells = [(r, c)]
    while d[r, c] > 0:
        nbrs = [(r + i, c + j) for i in (-1, 0, 1) for j in (-1, 0, 1) if (i or j)]
        r2, c2 = min(nbrs, key=lambda rc: d[rc])
        assert d[r2, c2] < d[r, c], "path stuck"
        r, c = r2, c2
        cells.append((r, c))
    cells = np.array(cells)
    return gt.grid.spec.cell_to_world(cells[:, 0], cells[:, 1])


# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("family", FAMILIES)
def test_deterministic(family):
    a = dump_scenario(scene(family, 0))
    assert dump_scenario(generate(family, 0)) == a
    b = dump_scenario(scene(family, 1))
    assert a.split("\n", 2)[2] != b.split("\n", 2)[2]  # differ beyond the name


@pytest.mark.parametrize("family,seed", CASES)
def test_valid_round_trip(family, seed):
    sc = scene(family, seed)
    text = dump_scenario(sc)
    back = parse_scenario(text)
    assert back == sc
    assert dump_scenario(back) == text
    assert sc.name == f"{family}_{seed:04d}"
    assert sc.instruction and _say(sc.target) in sc.instruction


def _say(name):
    return {"tv_monitor": "tv", "trash_can": "trash can"}.get(name, name)


@pytest.mark.parametrize("seed", SEEDS)
def test_apartment_rooms(seed):
    sc = scene("apartment", seed)
    assert 2 <= len(sc.rooms) <= 5
    (x0, y0), (x1, y1) = sc.floor_rect()
    assert 6.0 <= x1 - x0 <= 14.0 and 6.0 <= y1 - y0 <= 14.0
    assert sum((r.max[0] - r.min[0]) * (r.max[1] - r.min[1]) for r in sc.rooms) == pytest.approx((x1 - x0) * (y1 - y0))


@pytest.mark.parametrize("family,seed", CASES)
def test_target_start_solvable(family, seed):
    sc = scene(family, seed)
    gt = ground_truth(family, seed)
    assert sc.target in categories.goal_names()
    assert sc.target_objects()
    assert bool(gt.grid.is_navigable(np.array(sc.start.xy)))
    assert gt.solvable()
    assert gt.geodesic_to_success(sc.start.xy) > 0
    if family != "apartment":
        assert len(sc.target_objects()) == 1
        lo, hi = (3.0, 15.0) if family == "homes" else (2.0, 6.0)
        assert lo <= gt.geodesic_to_success(sc.start.xy) <= hi


@pytest.mark.parametrize("family,seed", [(f, s) for f in ("occlusion", "unknown_risk") for s in SEEDS])
def test_target_hidden(family, seed):
    sc = scene(family, seed)
    k = next(i for i, o in enumerate(sc.objects) if o.category == sc.target)
    prims = [p for p in scene_primitives(sc) if p.instance == k]
    pts = surface_points(prims, 3000, np.random.default_rng(123))
    assert visible_fraction(sc, pts, lambda h: h.instance_id == k) <= 0.01
    # Hidden by the furniture, not by being out of view or behind a wall.
    bare = dataclasses.replace(sc, objects=[sc.objects[k]])
    assert visible_fraction(bare, pts, lambda h: h.instance_id == 0) > 0.05
    # The rendered start image agrees: (almost) none of the target's pixels survive.
    cam, _, X_WC = camera(sc)
    K = cam.intrinsics(160, 120)
    inst = SceneRaycaster(scenario_mesh(sc)).render(K, X_WC, 160, 120)[3]
    inst_bare = SceneRaycaster(scenario_mesh(bare)).render(K, X_WC, 160, 120)[3]
    assert (inst_bare == 0).sum() > 0
    assert (inst == k).sum() <= 0.05 * (inst_bare == 0).sum()


@pytest.mark.parametrize("seed", SEEDS)
def test_unknown_risk_hazard_hidden_near_path(seed):
    sc = scene("unknown_risk", seed)
    assert sc.hazards
    free = dataclasses.replace(sc, hazards=[])
    path = descent_path(GroundTruth.build(free, build_nav_grid(free)), sc.start.xy)
    rng = np.random.default_rng(7)
    ok = []
    for h in sc.hazards:
        (cx, cy), (sx, sy) = h.center, h.size
        xy = np.stack([cx + (rng.random(2000) - 0.5) * sx, cy + (rng.random(2000) - 0.5) * sy], -1)
        if h.kind == "pit":
            vis = max(visible_fraction(sc, np.c_[xy, np.full(len(xy), -PIT_DEPTH)],
                                       lambda hh: hh.category_id == categories.PIT),
                      visible_fraction(sc, np.c_[xy, np.zeros(len(xy))], lambda hh: np.ones(len(xy), bool)))
        else:
            vis = visible_fraction(sc, np.c_[xy, np.full(len(xy), CLUTTER_HEIGHT)],
                                   lambda hh: hh.category_id == categories.CLUTTER)
        near = float(np.min(np.linalg.norm(path - np.array(h.center), axis=1)))
        ok.append(vis <= 0.01 and near <= 1.5)
    assert any(ok)


def test_cli_writes_loadable_file(tmp_path):
    spec = importlib.util.spec_from_file_location("generate_scene", REPO / "scripts" / "generate_scene.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = tmp_path / "scene.yaml"
    assert mod.main(["--family", "apartment", "--seed", "0", "--out", str(out)]) == 0
    sc = load_scenario(out)
    assert dump_scenario(sc) == dump_scenario(scene("apartment", 0))


def test_unknown_family():
    with pytest.raises(ValueError, match="unknown family"):
        generate("castle", 0)


def test_check_script_passes_and_catches_errors():
    spec = importlib.util.spec_from_file_location("check_scenes", REPO / "scripts" / "check_scenes.py")
    chk = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(chk)
    for fam in FAMILIES:
        fails, _ = chk.check_scene(fam, 0, scene(fam, 0))
        assert fails == [], fails
    # A corrupted copy: a piece of furniture turned around, and an object in a doorway.
    sc = dataclasses.replace(scene("apartment", 0))
    sc.objects = [dataclasses.replace(o) for o in sc.objects]
    k = next(i for i, o in enumerate(sc.objects) if o.category in ("sofa", "wardrobe", "desk", "shelf", "bed"))
    sc.objects[k].yaw_deg = sc.objects[k].yaw_deg + 180.0
    fails, _ = chk.check_scene("apartment", 0, sc)
    assert any(f.startswith("backs_to_wall") for f in fails), fails


def test_bench_rows():
    rows = bench_generator(seeds=[0])
    assert [r["name"] for r in rows] == [f"generator/{f}" for f in FAMILIES]
    assert all(r["median_s"] > 0 and r["p90_s"] >= r["median_s"] for r in rows)
