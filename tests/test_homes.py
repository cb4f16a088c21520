"""The homes family (issue 15 item 1): hint-free multi-room ObjectNav scenes.

Checked on seeds 0-19 with the generator's own ground truth and, independently, with
scripts/check_scenes.py (its footprint_path lattice check and every structural check). The
hidden-from-start measure is check_scenes' own (analytic surface samples, 1 % bound), not the
generator's.
"""

from __future__ import annotations

import functools
import hashlib
import re

import numpy as np
import pytest

from evaluation.suites import DEFAULT_SEEDS, SUITES, build_manifest
from scenes import categories
from scenes.generator import FAMILIES, GENERATOR_VERSION, generate, homes
from scenes.generator.checks import ground_truth, rooms_reachable
from scenes.generator.recipes import TARGET_GROUPS, say
from scenes.scenario import dump_scenario
from models.go2.params import load_go2_params
from systems.decision.instruction import parse_instruction
from tests.test_footprint import check_scenes  # scripts/check_scenes.py as a module

SEEDS = range(20)
# sha256(dump_scenario(generate(family, seed)))[:16], computed at commit f088a16 (before the homes
# family existed): appending a family must not change any existing family's scenes.
EXISTING = {("apartment", 0): "fd06de90cc45268b", ("apartment", 1): "f0326d2186424397",
            ("apartment", 7): "96e405677c2d6c99", ("occlusion", 0): "4f2c46951791ba92",
            ("occlusion", 3): "19aa3a112cf80970", ("unknown_risk", 0): "05d7651de1f37270"}


@functools.lru_cache(maxsize=None)
def scene(seed):
    return generate("homes", seed)


@functools.lru_cache(maxsize=None)
def independent(seed):
    """check_scenes.check_scene on a homes scene (the script knows the homes room count, area and
    the two distance ranges: hidden targets 10-25 m, targets in view 3-25 m)."""
    return check_scenes().check_scene("homes", seed, scene(seed))


def room_of(sc, xy):
    return next(r for r in sc.rooms if r.min[0] <= xy[0] <= r.max[0] and r.min[1] <= xy[1] <= r.max[1])


def test_registered_after_the_existing_families_and_as_a_suite():
    assert FAMILIES[:3] == ("apartment", "occlusion", "unknown_risk") and FAMILIES[3] == "homes"
    assert GENERATOR_VERSION == 2  # a new family alters no existing scene
    assert SUITES["homes"] == "homes" and DEFAULT_SEEDS["homes"] == tuple(range(100))
    m = build_manifest("homes", [0, 1])
    assert [e.episode_id for e in m.episodes] == ["homes_0000", "homes_0001"]
    assert all(e.max_steps == 500 and e.scenario.startswith("homes:") for e in m.episodes)
    assert build_manifest("homes", [5000], purpose="calibration").episodes[0].episode_id == "homes_5000"


@pytest.mark.parametrize("family, seed", sorted(EXISTING))
def test_existing_families_scenes_unchanged(family, seed):
    assert hashlib.sha256(dump_scenario(generate(family, seed)).encode()).hexdigest()[:16] == EXISTING[family, seed]


def test_same_seed_same_scenario():
    a = dump_scenario(scene(0))
    assert dump_scenario(generate("homes", 0)) == a
    assert generate("homes", 0).generator == scene(0).generator
    assert a.split("\n", 2)[2] != dump_scenario(scene(1)).split("\n", 2)[2]


@pytest.mark.parametrize("seed", SEEDS)
def test_rooms_area_start_and_budget(seed):
    sc = scene(seed)
    assert homes.ROOMS[0] <= len(sc.rooms) <= homes.ROOMS[1] and (homes.ROOMS == (3, 6))
    (x0, y0), (x1, y1) = sc.floor_rect()
    area = (x1 - x0) * (y1 - y0)
    assert 50.0 <= area <= 120.0
    assert sum((r.max[0] - r.min[0]) * (r.max[1] - r.min[1]) for r in sc.rooms) == pytest.approx(area)
    assert 0.0 <= sc.start.yaw_deg < 360.0
    assert sc.max_steps == 500
    gt = ground_truth(sc)
    hidden = independent(seed)[1]["target_visible"] <= 0.01
    lo, hi = homes.GEODESIC_RANGE if hidden else homes.GEODESIC_RANGE_IN_VIEW
    assert (lo, hi) == ((10.0, 25.0) if hidden else (3.0, 25.0))
    assert lo <= gt.geodesic_to_success(sc.start.xy) <= hi


@pytest.mark.parametrize("seed", SEEDS)
def test_footprint_path_exists_by_the_generator_and_the_independent_check(seed):
    sc = scene(seed)
    gt = ground_truth(sc)  # the generator's grid at the footprint's circumscribed radius
    assert gt.solvable() and rooms_reachable(gt, sc.rooms)
    radius = load_go2_params().footprint.circumscribed_radius
    res = check_scenes().footprint_path(sc, radius)
    assert res["ok"], res["why"]
    assert res["start_clearance"] >= radius
    fails, info = independent(seed)
    # Every structural check of check_scenes.py passes (doors >= 1.0 m, every room reachable,
    # objects inside rooms, no overlaps, doorways clear, backs to walls, geodesic range, ...).
    assert [f for f in fails if not f.startswith("target_hidden")] == []
    assert info["doors"] >= len(sc.rooms) - 1


@pytest.mark.parametrize("seed", SEEDS)
def test_instruction_names_the_target_only(seed):
    sc = scene(seed)
    t = say(sc.target)
    assert re.fullmatch(rf"find (a|an) {re.escape(t)}", sc.instruction), sc.instruction
    assert sc.instruction == f"find {'an' if t[0] in 'aeiou' else 'a'} {t}"
    task = parse_instruction(None, sc.instruction)
    assert task.target_id == categories.by_name(sc.target).id and task.landmark_hints == []


@pytest.mark.parametrize("seed", SEEDS)
def test_target_is_single_and_in_a_room_of_its_type(seed):
    sc = scene(seed)
    assert sc.target in categories.goal_names()
    (t,) = sc.target_objects()
    assert room_of(sc, t.center).type in {r for r, _ in TARGET_GROUPS[sc.target]}


def test_target_hidden_from_the_start_in_most_but_not_all_episodes():
    vis = np.array([independent(s)[1]["target_visible"] for s in SEEDS])
    hidden = vis <= 0.01  # check_scenes' bound
    assert 0.5 <= hidden.mean() <= 0.95, vis
    # The visible ones are clearly in view (the generator asks for >= 5 % of the samples).
    assert (vis[~hidden] >= 0.02).all(), vis


def test_article():
    assert homes.homes_instruction("trash_can") == "find a trash can"
    assert homes.article("apple") == "an" and homes.article("tv") == "a"
