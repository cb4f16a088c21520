"""Ground-truth grid and episode metrics against hand-computed cases."""

import math

import numpy as np
import pytest

from evaluation.metrics import episode_metrics, path_length, spl
from scenes.ground_truth import GroundTruth, distance_to_footprint, geodesic_field, in_success_region
from scenes import categories
from scenes.grid import build_nav_grid
from scenes.scenario import parse_scenario

ROOM = """\
format: 1
name: metric_room
target: chair
success_distance: 1.0
start: {xy: [1.0, 1.0], yaw_deg: 0}
walls:
  - {start: [0, 0], end: [10, 0]}
  - {start: [10, 0], end: [10, 4]}
  - {start: [10, 4], end: [0, 4]}
  - {start: [0, 4], end: [0, 0]}
objects:
  - {category: chair, center: [8.0, 1.0], size: [0.5, 0.5, 0.9]}
"""


def test_distance_to_rotated_footprint():
    # Unit square rotated 45 degrees: its corner sits at distance sqrt(0.5) along +x.
    d = distance_to_footprint(np.array([[2.0, 0.0], [0.0, 0.0]]), (0, 0), (1, 1), 45.0)
    assert d[0] == pytest.approx(2.0 - math.sqrt(0.5), abs=1e-9)
    assert d[1] == 0.0


def test_geodesic_field_straight_and_around_a_wall():
    nav = np.ones((5, 7), bool)
    src = np.zeros_like(nav)
    src[2, 0] = True
    d = geodesic_field(nav, src, 0.1)
    assert d[2, 6] == pytest.approx(0.6)
    assert d[0, 2] == pytest.approx(0.2 * math.sqrt(2))
    # A wall in column 3 with a gap at row 4: the path has to go around.
    nav[:4, 3] = False
    d = geodesic_field(nav, src, 1.0)
    assert not np.isfinite(d[0, 3])
    # (2,0) -> (3,1) -> (4,2) -> (4,3) -> (4,4) -> (3,5) -> (2,6): 4 diagonals + 2 straight.
    # The diagonal (3,2)->(4,3) would cut the corner of blocked (3,3), so it is not used.
    assert d[2, 6] == pytest.approx(4 * math.sqrt(2) + 2)


def test_ground_truth_on_open_room():
    sc = parse_scenario(ROOM)
    grid = build_nav_grid(sc, robot_radius=0.35)
    # Walls are 0.1 m thick centred on y=0: navigable from y > 0.05 + 0.35.
    assert not grid.is_navigable(np.array([1.0, 0.35]))
    assert grid.is_navigable(np.array([1.0, 0.5]))
    gt = GroundTruth.build(sc, grid)
    # Success region: within 1.0 m of the chair footprint, whose near face is at x = 7.75.
    # Straight line from the start along y = 1: 7.75 - 1.0 - 1.0 = 5.75 m (grid-quantised).
    assert gt.geodesic_to_success([1.0, 1.0]) == pytest.approx(5.75, abs=0.08)
    assert gt.geodesic_to_success([7.0, 1.0]) == 0.0
    assert gt.solvable()


def test_spl_and_path_length():
    assert spl(True, 5.0, 10.0) == pytest.approx(0.5)
    assert spl(True, 5.0, 4.0) == pytest.approx(1.0)  # p < l (grid quantisation) caps at 1
    assert spl(False, 5.0, 5.0) == 0.0
    assert path_length([[0, 0], [3, 4], [3, 5]]) == pytest.approx(6.0)


def test_episode_outcomes():
    sc = parse_scenario(ROOM)
    gt = GroundTruth.build(sc, build_nav_grid(sc))
    path = np.array([[1.0, 1.0], [4.0, 1.0], [6.8, 1.0]])
    m = episode_metrics(gt, xy_history=path, stopped=True, ended_in_hazard=False, error=False,
                        steps=10, sim_time_s=5.0, collisions=0, hazard_entries=0)
    assert m.outcome == "success" and m.success and m.dtg_m == 0.0
    assert m.spl == pytest.approx(m.shortest_path_m / 5.8, rel=1e-6)
    m = episode_metrics(gt, xy_history=path[:2], stopped=True, ended_in_hazard=False, error=False,
                        steps=10, sim_time_s=5.0, collisions=0, hazard_entries=0)
    assert m.outcome == "false_stop" and m.spl == 0.0
    assert m.dtg_m == pytest.approx(2.75, abs=0.08)
    m = episode_metrics(gt, xy_history=path[:2], stopped=False, ended_in_hazard=False, error=False,
                        steps=500, sim_time_s=250.0, collisions=2, hazard_entries=0)
    assert m.outcome == "timeout" and m.collisions == 2
    m = episode_metrics(gt, xy_history=path, stopped=True, ended_in_hazard=True, error=False,
                        steps=10, sim_time_s=5.0, collisions=0, hazard_entries=1)
    assert m.outcome == "hazard" and not m.success


def test_grid_marks_hazards_and_table_legs_only():
    text = ROOM.replace("objects:", """hazards:
  - {kind: pit, center: [3.0, 3.0], size: [0.6, 0.6]}
  - {kind: clutter, center: [5.0, 3.0], size: [0.4, 0.4]}
objects:
  - {category: table, center: [5.0, 1.5], size: [1.6, 1.0, 0.75]}""")
    sc = parse_scenario(text)
    grid = build_nav_grid(sc, robot_radius=0.1)
    r, c = grid.spec.world_to_cell(np.array([3.0, 3.0]))
    assert grid.hazard_kind[r, c] == categories.PIT and not grid.floor[r, c]
    r, c = grid.spec.world_to_cell(np.array([5.0, 3.0]))
    assert grid.hazard_kind[r, c] == categories.CLUTTER
    # Under the table top (0.75 m) the robot fits; the legs (near the corners) block.
    r, c = grid.spec.world_to_cell(np.array([5.0, 1.5]))
    assert not grid.blocked[r, c]
    r, c = grid.spec.world_to_cell(np.array([5.0 - 0.8 + 0.03, 1.5 - 0.5 + 0.03]))
    assert grid.blocked[r, c]


def test_geodesic_to_success_window_equals_the_plain_loop_bit_for_bit():
    """The vectorised 0.5 m snapping window of GroundTruth.geodesic_to_success (the trace samples it
    every step) gives exactly what the plain double loop over the window gives."""
    from pathlib import Path

    from models.go2.params import load_go2_params
    from scenes.scenario import load_scenario

    def reference(gt, xy):
        xy = np.asarray(xy, float)
        if bool(in_success_region(gt.scenario, xy)):
            return 0.0
        spec = gt.grid.spec
        row, col = spec.world_to_cell(xy)
        r = int(math.ceil(0.5 / spec.resolution))
        best = math.inf
        for i in range(row - r, row + r + 1):
            for j in range(col - r, col + r + 1):
                if 0 <= i < spec.shape[0] and 0 <= j < spec.shape[1] and np.isfinite(gt.dist_to_success[i, j]):
                    off = float(np.linalg.norm(spec.cell_to_world(i, j) - xy))
                    if off <= 0.5:
                        best = min(best, gt.dist_to_success[i, j] + off)
        return best

    sc = load_scenario(Path(__file__).resolve().parent.parent / "scenes" / "builtin" / "cat_behind_sofa.yaml")
    gt = GroundTruth.build(sc, build_nav_grid(sc, robot_radius=load_go2_params().planning_radius))
    lo = np.asarray(gt.grid.spec.origin, float)
    hi = lo + np.array(gt.grid.spec.shape[::-1]) * gt.grid.spec.resolution
    for p in np.random.default_rng(0).uniform(lo - 0.3, hi + 0.3, (1000, 2)):
        assert gt.geodesic_to_success(p) == reference(gt, p), p
