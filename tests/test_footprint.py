"""The Go2 footprint (issue 13): one definition in models/go2, used by the planner's inflation and
turn-in-place check, the ground-truth grid, the generator's solvability check and the STOP
geometry; an independent grid check of generated scenes at the footprint.

Pure geometry (no simulation): the 0.70 x 0.31 m box is turned through 360 degrees next to a wall
at the clearance the planner and its safety filter allow, and must never overlap it.
"""

import dataclasses
import functools
import importlib.util
import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from models.go2.params import GO2_DIR, Footprint, load_go2_params
from scenes.generator import FAMILIES, GENERATOR_VERSION, generate
from scenes.generator.checks import FOOTPRINT_UNREACHABLE
from scenes.generator.constants import ROBOT_RADIUS
from scenes.grid import build_nav_grid, ground_truth_radius
from scenes.ground_truth import GroundTruth
from scenes.scenario import parse_scenario
from systems.control.grid_search import clearance_margins, footprint_ok, make_map_view, plan_path, reachable_clearance
from systems.control.planner_config import LocalPlannerConfig
from systems.control.tracking import motion_is_safe
from systems.decision.value_map import traversable_mask
from systems.decision.waypoint_selector import SelectorParams, target_goal_radius_for
from systems.types import FREE, OCCUPIED, UNKNOWN, OccupancyMap

REPO = Path(__file__).resolve().parent.parent
PARAMS = load_go2_params()
FP = PARAMS.footprint
CONFIG = LocalPlannerConfig()
RES = 0.05


@functools.lru_cache(maxsize=1)
def check_scenes():
    spec = importlib.util.spec_from_file_location("check_scenes", REPO / "scripts" / "check_scenes.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


# ---- geometry helpers (independent of the code under test) -----------------------------------

def _axes(R: np.ndarray) -> np.ndarray:
    """(..., 2, 2) unit edge normals of rectangles (..., 4, 2) (two per rectangle)."""
    e = np.stack([R[..., 1, :] - R[..., 0, :], R[..., 2, :] - R[..., 1, :]], -2)
    n = np.stack([-e[..., 1], e[..., 0]], -1)
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def separation(P: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """Separating-axis gap (m) between rectangles P (A, 4, 2) and Q (B, 4, 2), shape (A, B):
    > 0 disjoint, <= 0 touching or overlapping (for rectangles the four edge normals suffice)."""
    P, Q = np.asarray(P, float).reshape(-1, 4, 2), np.asarray(Q, float).reshape(-1, 4, 2)
    axes = np.concatenate([np.broadcast_to(_axes(P)[:, None], (len(P), len(Q), 2, 2)),
                           np.broadcast_to(_axes(Q)[None], (len(P), len(Q), 2, 2))], axis=2)  # (A, B, 4, 2)
    pp = np.einsum("avd,abkd->abkv", P, axes)
    qp = np.einsum("bvd,abkd->abkv", Q, axes)
    gap = np.maximum(qp.min(-1) - pp.max(-1), pp.min(-1) - qp.max(-1))  # (A, B, 4)
    return gap.max(-1)


def squares(occ: OccupancyMap, near_xy, reach=1.0) -> list[np.ndarray]:
    """Corner polygons of the OCCUPIED cells within reach of a point."""
    rr, cc = np.nonzero(occ.cells == OCCUPIED)
    x0, y0 = occ.origin[0] + cc * occ.resolution, occ.origin[1] + rr * occ.resolution
    keep = np.hypot(x0 - near_xy[0], y0 - near_xy[1]) < reach + occ.resolution
    r = occ.resolution
    return [np.array([[x, y], [x + r, y], [x + r, y + r], [x, y + r]]) for x, y in zip(x0[keep], y0[keep])]


def min_gap_turning(xy, obstacles, footprint: Footprint = FP, steps=720) -> float:
    """Smallest separation between the box turned through 360 degrees about xy and the obstacles."""
    boxes = np.array([footprint.corners(xy[0], xy[1], yaw)
                      for yaw in np.linspace(0.0, 2 * math.pi, steps, endpoint=False)])
    return float(separation(boxes, np.array(obstacles)).min())


def make_map(cells) -> OccupancyMap:
    cells = np.asarray(cells, np.uint8)
    return OccupancyMap(origin=(0.0, 0.0), resolution=RES, cells=cells, explored=cells != UNKNOWN, timestamp=0.0)


def wall_map(kind: str) -> OccupancyMap:
    cells = np.full((80, 80), FREE, np.uint8)
    cells[:, 50:52] = OCCUPIED  # a wall at x in [2.5, 2.6)
    if kind == "corner":
        cells[50:52, :] = OCCUPIED  # and one at y in [2.5, 2.6)
    return make_map(cells)


# ---- the one definition ---------------------------------------------------------------------------

def test_footprint_derived_values_match_hand_computed():
    assert (FP.length, FP.width) == (0.70, 0.31)
    assert FP.circumscribed_radius == pytest.approx(math.sqrt(0.35 ** 2 + 0.155 ** 2))  # 0.38279
    assert FP.circumscribed_radius == pytest.approx(0.3830, abs=5e-4)
    assert FP.inscribed_radius == pytest.approx(0.155)
    assert PARAMS.planning_radius == FP.circumscribed_radius
    corners = FP.corners(1.0, 2.0, math.pi / 2)
    np.testing.assert_allclose(np.hypot(corners[:, 0] - 1.0, corners[:, 1] - 2.0), FP.circumscribed_radius)
    np.testing.assert_allclose(np.ptp(corners, axis=0), [0.31, 0.70], atol=1e-12)
    # The simulated collision box is the footprint (go2.sdf holds it, go2_sdf_text writes go2.yaml's).
    size = ET.parse(GO2_DIR / "go2.sdf").getroot().find(
        "./model/link[@name='base']/collision[@name='body_collision']/geometry/box/size").text.split()
    assert [float(v) for v in size[:2]] == [FP.length, FP.width]
    from systems.robot.go2_plant import go2_sdf_text

    wide = dataclasses.replace(PARAMS, footprint=Footprint(length=0.8, width=0.4))
    assert "<size>0.80000000000000004 0.40000000000000002 0.37</size>" in go2_sdf_text(wide)


def test_every_user_derives_its_radius_from_the_footprint():
    r = FP.circumscribed_radius
    assert ground_truth_radius() == pytest.approx(r)  # the metric's grid: the box may turn on it
    assert ROBOT_RADIUS >= ground_truth_radius()  # the generator's checks
    assert build_nav_grid(generate("occlusion", 0)).robot_radius == pytest.approx(r)
    inflation = PARAMS.planning_radius + clearance_margins(RES, CONFIG)[0]
    assert inflation >= r + 0.04  # the planner's inflation: r + 0.05 m
    # The selector's target goal lies beyond what the planner can reach (the value map's
    # clearance), and with the planner's goal tolerance within the STOP distance.
    clearance = reachable_clearance(PARAMS.planning_radius, RES, CONFIG)
    sel = SelectorParams()
    goal_radius = target_goal_radius_for(sel, RES)
    assert goal_radius == pytest.approx(clearance + sel.target_goal_margin)
    assert clearance + 0.1 <= goal_radius and goal_radius + CONFIG.goal_tolerance <= sel.stop_distance
    assert target_goal_radius_for(dataclasses.replace(sel, target_goal_radius=0.7), RES) == 0.7


# ---- turning in place at the planner's clearance --------------------------------------------------

@pytest.mark.parametrize("kind", ["wall", "corner"])
def test_turning_in_place_at_the_clearance_the_planner_allows_never_touches_the_wall(kind):
    occ = wall_map(kind)
    view, _ = make_map_view(occ)
    R = PARAMS.planning_radius
    # 1) The safety filter's limit (the most the planner stack lets the base approach): walk towards
    #    the wall (or the corner) in 1 mm steps while the footprint disc stays clear.
    d = np.array([1.0, 0.0]) if kind == "wall" else np.array([1.0, 1.0]) / math.sqrt(2)
    start = np.array([1.5, 1.5])
    s = np.arange(0.0, 1.5, 0.001)
    pts = start + s[:, None] * d
    ok = footprint_ok(view, pts, R, 0.0)
    closest = pts[int(np.argmin(ok)) - 1]  # the last allowed position
    walls = squares(occ, closest)
    gap = min_gap_turning(closest, walls)
    assert gap >= -1e-9  # the box never overlaps the wall, whatever the yaw ...
    assert gap < 0.003  # ... and the test is tight: the filter lets the base this close
    assert motion_is_safe(view, np.array([*closest, 0.3]), np.array([0.0, 0.0, 1.0]), 0.5, R)  # turning is allowed
    assert not motion_is_safe(view, np.array([*closest, math.atan2(d[1], d[0])]), np.array([0.2, 0.0, 0.0]), 0.5, R)
    # With the old 0.35 m disc the box would hit the wall while turning.
    ok35 = footprint_ok(view, pts, 0.35, 0.0)
    assert min_gap_turning(pts[int(np.argmin(ok35)) - 1], walls) < -0.02
    # 2) The planner's goals: a goal 0.2 m from the wall is moved out of the inflation; the box
    #    turns freely at the goal it plans to and at every vertex of its path.
    goal = (np.array([2.3, 1.5]) if kind == "wall" else np.array([2.3, 2.3]))
    plan = plan_path(view, start, goal, CONFIG, PARAMS)
    assert plan.status == "ok" and plan.detail == "goal_snapped"
    assert np.linalg.norm(plan.goal_xy - goal) > 0.1
    for p in [plan.goal_xy, *plan.path]:
        assert min_gap_turning(p, squares(occ, p), steps=180) > 0.0
    # 3) The value map's candidates (reachable_clearance): the box turns freely on every one.
    trav = traversable_mask(occ, reachable_clearance(R, RES, CONFIG))
    rr, cc = np.nonzero(trav)
    xy = np.stack([(cc + 0.5) * RES, (rr + 0.5) * RES], 1)
    nearest = xy[np.argsort(np.max(np.abs(xy - 2.55), axis=1) if kind == "corner" else np.abs(xy[:, 0] - 2.55))[:20]]
    for p in nearest:
        assert min_gap_turning(p, squares(occ, p), steps=180) > 0.0


def test_planner_refuses_a_goal_closer_to_the_wall_than_that():
    occ = wall_map("wall")
    view, _ = make_map_view(occ)
    R = PARAMS.planning_radius
    # The turning disc (narrow passages off; tests/test_passage.py covers the passage radius).
    disc = dataclasses.replace(CONFIG, passage_heading_tolerance_deg=None)
    strict = dataclasses.replace(disc, goal_snap_radius=0.0)
    for clearance in (0.1, 0.30, 0.35, R - 0.005):
        goal = [2.5 - clearance, 1.5]
        assert plan_path(view, [1.0, 1.5], goal, strict, PARAMS).status == "unreachable"
        plan = plan_path(view, [1.0, 1.5], goal, disc, PARAMS)
        assert plan.detail == "goal_snapped" and 2.5 - plan.goal_xy[0] >= R
    far = [2.5 - (R + clearance_margins(RES, CONFIG)[0] + RES), 1.5]
    assert plan_path(view, [1.0, 1.5], far, strict, PARAMS).status == "ok"


# ---- ground truth and the generator at the footprint ----------------------------------------------

GAP_ROOM = """\
format: 1
name: gap_room
target: cat
start: {{xy: [1.0, 2.0], yaw_deg: 0}}
walls:
  - {{start: [0, 0], end: [6, 0]}}
  - {{start: [6, 0], end: [6, 4]}}
  - {{start: [6, 4], end: [0, 4]}}
  - {{start: [0, 4], end: [0, 0]}}
  - {{start: [3, 0], end: [3, {y1}]}}
  - {{start: [3, {y2}], end: [3, 4]}}
objects:
  - {{category: cat, center: [5.2, 2.0], size: [0.45, 0.2, 0.3]}}
"""


def gap_room(gap: float):
    y1 = round(2.0 - gap / 2 - 0.05, 4)  # wall ends carry half the thickness (0.05 m) beyond them
    return parse_scenario(GAP_ROOM.format(gap=gap, y1=y1, y2=round(4.0 - y1, 4)))


# 2 x 0.383 = 0.766 m: the ground-truth grid (exact clearance at 0.05 m cell centres) opens a gap
# from 0.77-0.82 m depending on how it falls on the cells; the independent 2 cm lattice at < 0.79 m.
@pytest.mark.parametrize("gap, passable", [(0.70, False), (0.75, False), (0.85, True), (1.0, True)])
def test_a_gap_narrower_than_the_turning_disc_is_unsolvable_for_the_ground_truth_and_the_independent_check(
        gap, passable):
    sc = gap_room(gap)
    r = FP.circumscribed_radius
    assert GroundTruth.build(sc, build_nav_grid(sc)).solvable() == passable
    assert check_scenes().footprint_path(sc, r)["ok"] == passable
    assert check_scenes().footprint_path(sc, 0.30)["ok"]  # every gap passes a 0.30 m disc


def test_ground_truth_navigable_cells_let_the_box_turn():
    sc = gap_room(0.85)
    grid = build_nav_grid(sc)
    chk = check_scenes()
    obstacles = [ob for ob in chk.footprint_obstacles(sc)]
    polys = []
    for ob in obstacles:
        _, cx, cy, hx, hy, yaw = ob
        polys.append(Footprint(length=2 * hx, width=2 * hy).corners(cx, cy, yaw))
    rows, cols = np.nonzero(grid.navigable)
    xy = grid.spec.cell_to_world(rows, cols)
    # The navigable cells nearest the walls, where the margin is smallest.
    d = np.min([np.abs(xy[:, 0] - 3.0), np.abs(xy[:, 0] - 0.0), np.abs(xy[:, 1] - 0.0), np.abs(xy[:, 1] - 4.0)], 0)
    for p in xy[np.argsort(d)[:40]]:
        assert min_gap_turning(p, polys, steps=180) > 0.0


@pytest.mark.parametrize("family, seed", [(f, s) for f in FAMILIES for s in (0, 1, 2)]
                         + [("occlusion", 4), ("occlusion", 7), ("unknown_risk", 16)])
def test_generated_scenes_have_a_path_at_the_footprint_by_the_independent_check(family, seed):
    sc = generate(family, seed)
    info = sc.generator
    assert info.version == GENERATOR_VERSION and (info.family, info.seed) == (family, seed)
    assert info.robot_radius == pytest.approx(FP.circumscribed_radius)
    assert info.attempts >= 1 + sum(n for _, n in info.rejected)
    res = check_scenes().footprint_path(sc, FP.circumscribed_radius)
    assert res["ok"], res["why"]
    assert res["start_clearance"] >= FP.circumscribed_radius
    # Deterministic, rejections included.
    assert generate(family, seed).generator == info


def test_generator_counts_footprint_rejections():
    # occlusion seed 1: one candidate is rejected (its success region is not reachable at the
    # footprint) and the seed retried with the same random stream.
    info = generate("occlusion", 1).generator
    assert info.rejected_for(FOOTPRINT_UNREACHABLE) >= 1
    assert info.attempts >= 2
