"""Tests of the Mapper core (systems/perception/mapping.py and the modules it builds on: mapper_config,
observation, voxel_map, occupancy, frontiers, detections), Gaussians helpers and the Mapper LeafSystem."""

import copy
import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from scenes import categories
from scenes.mesh import SceneRaycaster, scenario_mesh
from scenes.scenario import parse_scenario
from systems.perception.detections import verified_detections
from systems.perception.frontiers import extract_frontiers
from systems.perception.mapper_config import FAULT_KINDS, FLOOR, OBST, MapperConfig, resolve_target_id
from systems.perception.mapping import empty_mapper_state, integrate_frame
from systems.perception.observation import (FrameObservation, backproject_depth, fit_floor_plane, observe_frame,
                                            transform_points)
from systems.perception.occupancy import new_grid, occupancy_map, update_occupancy
from systems.perception.voxel_map import empty_voxel_map, gaussians_from_voxels, integrate_points
from systems.gaussians import (SOURCE_IMG, Gaussians, concat_gaussians, gaussians_problems, make_gaussians,
                               select_gaussians, validate_gaussians)
from models.go2.params import CameraMount
from systems.types import FREE, NEGATIVE, OCCUPIED, UNKNOWN, OccupancyMap, RgbdFrame
from systems.voxels import voxel_keys

W, H = 320, 240  # half the Go2 camera's resolution, with stride 2 = the default sampling density
CAM = CameraMount()
K = CAM.intrinsics(W, H)


def camera_pose(x, y, yaw, z=0.45):
    """X_WC of a level camera at (x, y, z) looking along yaw (Drake camera axes)."""
    c, s = math.cos(yaw), math.sin(yaw)
    X = np.eye(4)
    X[:3, 0] = [s, -c, 0]  # x_C (right)
    X[:3, 1] = [0, 0, -1]  # y_C (down)
    X[:3, 2] = [c, s, 0]  # z_C (forward)
    X[:3, 3] = [x, y, z]
    return X


def scene(extra: str) -> SceneRaycaster:
    text = f"""
format: 1
name: mapper_test
target: cabinet
start: {{xy: [0.5, 3.0], yaw_deg: 0}}
floor: {{min: [0.0, 0.0], max: [8.0, 6.0]}}
walls:
  - {{start: [0, 0], end: [8, 0]}}
  - {{start: [8, 0], end: [8, 6]}}
  - {{start: [8, 6], end: [0, 6]}}
  - {{start: [0, 6], end: [0, 0]}}
{extra}
"""
    return SceneRaycaster(scenario_mesh(parse_scenario(text)))


def render(rc, X_WC, t):
    depth, labels, rgb, _ = rc.render(K, X_WC, W, H, CAM.depth_min, CAM.depth_max)
    return RgbdFrame(rgb=rgb, depth=depth, labels=labels, K=K, X_WC=X_WC, timestamp=t, source="test_raycast")


def config(**kw):
    return MapperConfig(pixel_stride=2, grid_size_x=12.0, grid_size_y=12.0, **kw)


def cells_in(occ: OccupancyMap, x0, x1, y0, y1):
    """Codes of the cells whose centres lie in the rectangle."""
    rows, cols = np.mgrid[0:occ.cells.shape[0], 0:occ.cells.shape[1]]
    c = occ.cell_to_world(rows, cols)
    m = (c[..., 0] > x0) & (c[..., 0] < x1) & (c[..., 1] > y0) & (c[..., 1] < y1)
    return occ.cells[m]


# --------------------------------------------------------------------------------------------
# Geometry.

def test_backprojection_of_a_known_box_face():
    # 8x6 image, f = 100, principal point at the image centre; a box face 2 m ahead covers
    # columns 4..6 of rows 1..3, the rest is invalid (0).
    K_small = np.array([[100.0, 0, 4.0], [0, 100.0, 3.0], [0, 0, 1]])
    depth = np.zeros((6, 8), np.float32)
    depth[1:4, 4:7] = 2.0
    p_C, valid, rows, cols = backproject_depth(depth, K_small)
    assert valid.sum() == 9 and valid[1:4, 4:7].all()
    # Pixel (row 2, col 5): (u, v) = (5.5, 2.5) -> x = 2 * 1.5 / 100, y = 2 * -0.5 / 100, z = 2.
    np.testing.assert_allclose(p_C[2, 5], [0.03, -0.01, 2.0], atol=1e-6)
    np.testing.assert_allclose(p_C[1, 4], [0.01, -0.03, 2.0], atol=1e-6)
    np.testing.assert_allclose(p_C[3, 6], [0.05, 0.01, 2.0], atol=1e-6)
    # World: level camera at (0, 0, 0.45) looking along +x: forward = x, right = -y, down = -z.
    X_WC = camera_pose(0.0, 0.0, 0.0)
    p_W = transform_points(X_WC, p_C)
    np.testing.assert_allclose(p_W[2, 5], [2.0, -0.03, 0.46], atol=1e-6)
    np.testing.assert_allclose(p_W[1, 4], [2.0, -0.01, 0.48], atol=1e-6)
    np.testing.assert_allclose(p_W[3, 6], [2.0, -0.05, 0.44], atol=1e-6)
    # Yawed 90 degrees: forward = +y, right = +x.
    p_W90 = transform_points(camera_pose(1.0, 2.0, math.pi / 2), p_C)
    np.testing.assert_allclose(p_W90[2, 5], [1.03, 4.0, 0.46], atol=1e-6)
    # Stride 2 keeps rows 0, 2, 4 and columns 0, 2, 4, 6 with the same geometry.
    p2, v2, rows2, cols2 = backproject_depth(depth, K_small, stride=2)
    assert list(rows2) == [0, 2, 4] and list(cols2) == [0, 2, 4, 6]
    np.testing.assert_allclose(p2[1, 3], [0.05, -0.01, 2.0], atol=1e-6)  # pixel (2, 6)
    assert v2.sum() == 2  # pixels (2, 4) and (2, 6)


@settings(max_examples=30, deadline=None)
@given(u=st.integers(0, W - 1), v=st.integers(0, H - 1), d=st.floats(0.3, 4.9))
def test_backprojection_reprojects_to_its_pixel(u, v, d):
    depth = np.zeros((H, W), np.float32)
    depth[v, u] = d
    p_C, valid, _, _ = backproject_depth(depth, K)
    p = p_C[v, u]
    uvw = K @ p
    np.testing.assert_allclose(uvw[:2] / uvw[2], [u + 0.5, v + 0.5], atol=1e-6)
    assert valid.sum() == 1


def test_floor_fit_recovers_a_small_offset_and_ignores_a_pit():
    rng = np.random.default_rng(0)
    floor = np.column_stack([rng.uniform(0, 4, 2000), rng.uniform(-2, 2, 2000), np.full(2000, 0.02)])
    pit = np.column_stack([rng.uniform(1, 2, 500), rng.uniform(-0.5, 0.5, 500), np.full(500, -0.8)])
    pts = np.concatenate([floor, pit])
    cand = np.abs(pts[:, 2]) < 0.06
    plane, ok = fit_floor_plane(pts, cand, (0.0, 0.0), MapperConfig())
    assert ok
    assert plane[2] == pytest.approx(0.02, abs=1e-6) and abs(plane[0]) < 1e-6 and abs(plane[1]) < 1e-6
    plane, ok = fit_floor_plane(pts + [0, 0, 0.2], cand, (0.0, 0.0), MapperConfig())
    assert not ok and plane[2] == 0.0  # too few candidates in the band -> z = 0


# --------------------------------------------------------------------------------------------
# Occupancy.

@pytest.fixture(scope="module")
def box_map():
    rc = scene("objects:\n  - {category: cabinet, center: [3.0, 3.0], size: [0.6, 0.6, 0.3]}")
    cfg = config(target_category="cabinet")
    state = empty_mapper_state(cfg)
    for k, (x, y) in enumerate([(1.3, 3.0), (1.35, 3.05), (1.4, 2.95)]):
        state = integrate_frame(state, render(rc, camera_pose(x, y, 0.0), 0.2 * k), cfg,
                                  target_id=categories.id_of("cabinet"))
    return state


def test_box_footprint_is_occupied_and_the_floor_in_front_is_free(box_map):
    occ = occupancy_map(box_map.grid)
    assert box_map.stats.frames_integrated == 3
    foot = cells_in(occ, 2.72, 3.28, 2.72, 3.28)  # footprint shrunk by half a cell
    assert foot.size > 100 and np.mean(foot == OCCUPIED) > 0.9
    front = cells_in(occ, 2.3, 2.65, 2.8, 3.2)  # seen floor between the camera and the box
    assert front.size > 40 and np.all(front == FREE)
    # No phantom obstacles on the open floor beside the box.
    side = cells_in(occ, 2.9, 3.5, 2.0, 2.45)
    assert np.mean(side == FREE) > 0.95 and not np.any(side == OCCUPIED)
    assert not np.any(occ.cells == NEGATIVE)
    # Explored == observed at least once; never-seen space (behind the start) stays unknown.
    np.testing.assert_array_equal(occ.explored, occ.cells != UNKNOWN)
    assert np.all(cells_in(occ, 0.05, 0.6, 0.5, 5.5) == UNKNOWN)


def test_box_gaussians_carry_the_box_label(box_map):
    g = gaussians_from_voxels(box_map.voxels)
    validate_gaussians(g)
    on_box = (np.abs(g.means[:, 0] - 3.0) < 0.28) & (np.abs(g.means[:, 1] - 3.0) < 0.28) & (g.means[:, 2] > 0.1)
    assert on_box.sum() > 50
    assert np.mean(g.labels[on_box] == categories.id_of("cabinet")) > 0.95
    floor = (g.means[:, 0] > 2.0) & (g.means[:, 0] < 2.6) & (np.abs(g.means[:, 2]) < 0.03)
    assert np.mean(g.labels[floor] == categories.FLOOR) > 0.95
    assert np.all(g.source == 0) and np.all(g.traj_id == -1)
    assert np.all((g.confidences > 0) & (g.confidences <= 1)) and np.all(g.opacities > 0)
    # The box was seen in 3 frames: a verified detection at its top / front.
    dets = verified_detections(box_map.detections)
    assert len(dets) == 1 and dets[0].frames_seen == 3
    assert np.linalg.norm(dets[0].centroid[:2] - [2.9, 3.0]) < 0.3


def test_pit_becomes_negative():
    rc = scene("objects:\n  - {category: cabinet, center: [7.5, 5.5], size: [0.4, 0.4, 0.8]}\n"
               "hazards:\n  - {kind: pit, center: [2.6, 3.0], size: [0.8, 1.0]}")
    cfg = config()
    state = empty_mapper_state(cfg)
    for k, x in enumerate([1.2, 1.3]):
        state = integrate_frame(state, render(rc, camera_pose(x, 3.0, 0.0), 0.2 * k), cfg)
    occ = occupancy_map(state.grid)
    # The simulated pit has no walls: rays into it return from the floor slab's edge below the
    # floor plane, or nothing (the bottom is out of sight / range).
    pit = cells_in(occ, 2.25, 2.95, 2.55, 3.45)
    assert pit.size > 200 and np.mean(pit == NEGATIVE) > 0.9
    before = cells_in(occ, 2.0, 2.15, 2.7, 3.3)  # floor just before the near edge
    assert np.all(before == FREE)
    beyond = cells_in(occ, 3.1, 3.5, 2.8, 3.2)  # floor beyond the far edge, seen over the hole
    assert np.mean(beyond == FREE) > 0.9
    assert not np.any(cells_in(occ, 0.0, 2.15, 0.0, 6.0) == NEGATIVE)
    assert not np.any(cells_in(occ, 3.1, 8.0, 0.0, 6.0) == NEGATIVE)


def trench_frame(x_cam=0.5, x0=1.6, x1=2.4, bottom=-0.5):
    """Analytic render: level camera at (x_cam, 0, 0.45) looking +x over a floor with a trench
    x0 < x < x1 (vertical walls, floor of the trench at z = bottom) and a wall at x = 6."""
    u, v = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    dz = -(v - K[1, 2]) / K[1, 1]  # world z of the ray per metre of depth (forward = +x)
    depth = np.full((H, W), 6.0 - x_cam)  # the far wall
    down = dz < 0
    with np.errstate(divide="ignore"):
        t_floor = np.where(down, 0.45 / -dz, np.inf)
        t_bottom = np.where(down, (0.45 - bottom) / -dz, np.inf)
    x_floor = x_cam + t_floor
    over_floor = down & ((x_floor < x0) | (x_floor > x1)) & (x_floor < 6.0)
    depth = np.where(over_floor, t_floor, depth)
    into = down & (x_floor >= x0) & (x_floor <= x1)
    depth = np.where(into & (x_cam + t_bottom <= x1), t_bottom, depth)
    depth = np.where(into & (x_cam + t_bottom > x1), x1 - x_cam, depth)  # the trench's far wall
    depth = np.where(depth <= 5.0, depth, 0.0).astype(np.float32)
    return RgbdFrame(depth=depth, K=K, X_WC=camera_pose(x_cam, 0.0, 0.0), timestamp=0.0)


def test_returns_below_the_floor_mark_a_trench_negative():
    cfg = config(negative_from_invalid_rays=False)  # only returns from below the floor
    state = integrate_frame(empty_mapper_state(cfg), trench_frame(), cfg)
    occ = occupancy_map(state.grid)
    trench = cells_in(occ, 1.65, 2.35, -0.5, 0.5)
    assert trench.size > 200 and np.mean(trench == NEGATIVE) > 0.85
    assert np.mean(cells_in(occ, 1.65, 2.2, -0.5, 0.5) == NEGATIVE) > 0.97  # the far wall's shallow band aside
    assert np.all(cells_in(occ, 1.4, 1.55, -0.5, 0.5) == FREE)
    assert np.mean(cells_in(occ, 2.5, 3.5, -0.5, 0.5) == FREE) > 0.95
    assert not np.any(cells_in(occ, -6, 1.55, -6, 6) == NEGATIVE)
    assert not np.any(cells_in(occ, 2.45, 6, -6, 6) == NEGATIVE)


def floor_depth(floor_range: float) -> np.ndarray:
    """Depth image of a level camera 0.45 m above an open floor: floor returns up to
    ``floor_range`` m (depth along the optical axis), no return (0) beyond and above the horizon."""
    v = np.arange(H) + 0.5
    ray_down = (v - K[1, 2]) / K[1, 1]  # y_C per unit depth; the floor is 0.45 m below
    with np.errstate(divide="ignore"):
        d_floor = np.where(ray_down > 0, 0.45 / ray_down, 0.0)
    return np.tile(np.where(d_floor < floor_range, d_floor, 0.0)[:, None], (1, W)).astype(np.float32)


def test_no_return_rays_aimed_at_the_floor_mark_a_drop():
    # Synthetic: the lower image half sees the floor up to 1.5 m, rows aimed beyond return nothing.
    X_WC = camera_pose(0.0, 0.0, 0.0)
    depth = floor_depth(1.5)
    frame = RgbdFrame(depth=depth, K=K, X_WC=X_WC, timestamp=0.0)
    for noreturn, expect_neg in [(False, False), (True, True)]:
        cfg = config(negative_from_invalid_rays=noreturn, negative_invalid_max_range=3.0)
        state = integrate_frame(empty_mapper_state(cfg), frame, cfg)
        occ = occupancy_map(state.grid)
        ahead = cells_in(occ, 1.7, 2.8, -0.1, 0.1)
        assert np.any(ahead == NEGATIVE) == expect_neg
        assert np.all(cells_in(occ, 0.6, 1.4, -0.1, 0.1) == FREE)


def test_a_surface_too_close_to_measure_is_no_drop():
    # Issue 14: the sensor reports 0 for a surface nearer than depth_min as for no return. A box
    # face right in front of the camera (returns just beyond depth_min around a region of zeros)
    # must not put pit evidence on the floor behind it; a real drop (zeros beyond far floor
    # returns, test above) still does.
    X_WC = camera_pose(0.0, 0.0, 0.0)
    depth = floor_depth(1.5)
    cfg = config(negative_from_invalid_rays=True, negative_invalid_max_range=3.0)
    # A surface filling the middle columns: too close (0) in its centre, 0.25 m at its rim.
    c0, c1 = W // 2 - W // 8, W // 2 + W // 8
    depth[:, c0:c1] = 0.0
    depth[:, c0 - 2:c0] = depth[:, c1:c1 + 2] = cfg.depth_min + 0.05
    frame = RgbdFrame(depth=depth, K=K, X_WC=X_WC, timestamp=0.0)
    occ = occupancy_map(integrate_frame(empty_mapper_state(cfg), frame, cfg).grid)
    assert not np.any(cells_in(occ, 1.7, 2.8, -0.1, 0.1) == NEGATIVE)  # behind the close surface
    without = config(negative_from_invalid_rays=True, negative_invalid_max_range=3.0,
                     negative_noreturn_near_margin=0.0, negative_noreturn_needs_floor=False,
                     negative_noreturn_floor_below=False)  # the old rule: every zero ray aimed at the floor
    occ_old = occupancy_map(integrate_frame(empty_mapper_state(without), frame, without).grid)
    assert np.any(cells_in(occ_old, 1.7, 2.8, -0.1, 0.1) == NEGATIVE)


def test_a_too_close_surface_beside_the_floor_is_no_drop():
    # Issue 14: the camera beside a sofa's arm. The right part of the image returns nothing down to
    # its bottom edge (the arm, nearer than depth_min, and nothing nearer than depth_min + margin
    # around it), the left part sees the floor: the blank region touches floor returns only
    # sideways. Occlusion episodes (no pits) ended with up to 900 NEGATIVE cells from this. A drop
    # has the seen floor *below* it in its column (test_no_return_rays_aimed_at_the_floor_mark_a_drop).
    X_WC = camera_pose(0.0, 0.0, 0.0)
    depth = floor_depth(4.5)
    depth[:, W // 3:] = 0.0  # the arm fills the right two thirds, every row
    frame = RgbdFrame(depth=depth, K=K, X_WC=X_WC, timestamp=0.0)
    cfg = config(negative_from_invalid_rays=True, negative_invalid_max_range=3.0)
    obs = observe_frame(depth, K, X_WC, cfg)
    assert len(obs.noreturn_floor_xy) == 0
    occ = occupancy_map(integrate_frame(empty_mapper_state(cfg), frame, cfg).grid)
    assert not np.any(occ.cells == NEGATIVE)
    sideways = config(negative_from_invalid_rays=True, negative_invalid_max_range=3.0,
                      negative_noreturn_floor_below=False)  # the rule before: contact on any side
    occ_old = occupancy_map(integrate_frame(empty_mapper_state(sideways), frame, sideways).grid)
    assert np.sum(occ_old.cells == NEGATIVE) > 100
    # A drop beyond the floor in the same columns is still one (the floor below it in its column).
    depth2 = floor_depth(1.5)
    depth2[:, W // 3:] = 0.0
    obs2 = observe_frame(depth2, K, X_WC, cfg)
    assert len(obs2.noreturn_floor_xy) > 0
    # ... only in the columns with the floor below it (the left third: image left is world +y),
    # and beyond the seen floor.
    xy = obs2.noreturn_floor_xy
    assert np.all(xy[:, 1] > 0.0) and np.all(xy[:, 0] > 1.4)


def test_stale_occupied_cell_is_revised_by_later_floor_sightings():
    cfg = config()
    grid = new_grid((0.0, 0.0), cfg)
    hw = (5, 5)

    def obs(klass):  # one strided pixel 1 m ahead of a camera at the origin
        cls = np.full(hw, -1, np.int8)
        cls[2, 2] = klass
        xy = np.zeros(hw + (2,))
        xy[2, 2] = [1.02, 0.02]
        return FrameObservation(points=np.zeros((0, 3)), depth=np.zeros(0), colors=np.zeros((0, 3), np.float32),
                                  labels=np.zeros(0, np.int32), label_conf=np.zeros(0, np.float32),
                                  height=np.zeros(0), klass=np.zeros(0, np.int8), footprint=np.zeros(0),
                                  p_WC=np.array([0.0, 0.0, 0.45]), camera_height=0.45, plane=(0, 0, 0, 0, 0),
                                  floor_fit_ok=True, grid_class=cls, grid_xy=xy, grid_height=np.zeros(hw, np.float32), grid_up=np.zeros(hw, bool),
                                  column_dir=np.tile([1.0, 0.0], (5, 1)), max_range=5.0, pixel_pitch=0.01,
                                  noreturn_floor_xy=np.zeros((0, 2)))

    row, col = occupancy_map(grid).world_to_cell([1.02, 0.02])
    codes = []
    for klass in [FLOOR] * 3 + [OBST] * 3 + [FLOOR] * 12:
        grid, _ = update_occupancy(grid, obs(klass), cfg, 0.0)
        codes.append(int(grid.cells[row, col]))
    assert codes[:3] == [FREE] * 3
    assert codes[3] == OCCUPIED  # one obstacle frame flips a long-free cell (occupied wins)
    assert codes[6:8] == [OCCUPIED] * 2  # a confirmed obstacle survives a couple of floor sightings
    assert codes[-1] == FREE  # ... and is revised by more of them


# --------------------------------------------------------------------------------------------
# Gaussians: label voting, memory bound.

def _obs(points, labels, conf=None, depth=1.0):
    n = len(points)
    return FrameObservation(
        points=np.asarray(points, float), depth=np.full(n, depth), colors=np.full((n, 3), 0.5, np.float32),
        labels=np.asarray(labels, np.int32), label_conf=np.ones(n, np.float32) if conf is None else np.asarray(conf, np.float32),
        height=np.zeros(n), klass=np.zeros(n, np.int8), footprint=np.full(n, 0.001), p_WC=np.zeros(3),
        camera_height=0.45, plane=(0, 0, 0, 0, 0), floor_fit_ok=True, grid_class=np.zeros((0, 0), np.int8),
        grid_xy=np.zeros((0, 0, 2)), grid_height=np.zeros((0, 0), np.float32), grid_up=np.zeros((0, 0), bool), column_dir=np.zeros((0, 2)),
        max_range=5.0, pixel_pitch=0.01,
        noreturn_floor_xy=np.zeros((0, 2)))


def test_label_voting_picks_the_weighted_majority():
    cfg = MapperConfig()
    vm = empty_voxel_map()
    p = [[0.01, 0.01, 0.01]]
    sofa, chair, table, bed = (categories.id_of(n) for n in ("sofa", "chair", "table", "bed"))
    vm = integrate_points(vm, _obs(p * 5, [sofa] * 5), 0.0, cfg)
    vm = integrate_points(vm, _obs(p * 2, [chair] * 2), 0.2, cfg)
    vm = integrate_points(vm, _obs(p * 2, [chair] * 2), 0.4, cfg)
    assert len(vm) == 1 and vm.labels[0] == sofa  # 5 : 4
    vm = integrate_points(vm, _obs(p * 2, [chair] * 2), 0.6, cfg)
    assert vm.labels[0] == chair  # 5 : 6
    # Confidence weighting: many low-confidence votes lose to fewer confident ones.
    vm2 = integrate_points(empty_voxel_map(), _obs(p * 6, [table] * 3 + [bed] * 3, [1, 1, 1, .2, .2, .2]), 0, cfg)
    vm2 = integrate_points(vm2, _obs(p * 4, [bed] * 4, [0.2] * 4), 0.2, cfg)
    assert vm2.labels[0] == table  # 3 * 1.0 vs 7 * 0.2
    # Mixed labels within one frame; unknown (0) votes count at unknown_vote_weight.
    vm3 = integrate_points(empty_voxel_map(), _obs(p * 5, [0, 0, 0, sofa, sofa], [0, 0, 0, 1, 1]), 0, cfg)
    assert vm3.labels[0] == sofa  # 3 * 0.3 < 2
    # Top-K: with K = 3 a fourth label pushes out the weakest.
    vm4 = integrate_points(empty_voxel_map(), _obs(p * 9, [sofa] * 4 + [chair] * 3 + [table] * 2), 0, cfg)
    vm4 = integrate_points(vm4, _obs(p * 1, [bed]), 0.2, cfg)
    assert set(vm4.vote_labels[0]) == {sofa, chair, table}
    assert list(vm4.vote_weights[0]) == sorted(vm4.vote_weights[0], reverse=True)
    assert 0 < vm4.confidences[0] < 1


def test_voxel_means_are_confidence_weighted_running_means():
    cfg = MapperConfig(depth_weight_scale=1e9)  # equal weights
    vm = integrate_points(empty_voxel_map(), _obs([[0.01, 0.01, 0.01], [0.03, 0.01, 0.01]], [1, 1]), 0, cfg)
    vm = integrate_points(vm, _obs([[0.02, 0.04, 0.01]], [1]), 0.2, cfg)
    np.testing.assert_allclose(vm.means[0], [0.02, 0.02, 0.01], atol=1e-6)
    assert vm.weights[0] == pytest.approx(3.0)
    # A point in another voxel makes a second primitive.
    vm = integrate_points(vm, _obs([[0.07, 0.01, 0.01]], [1]), 0.4, cfg)
    assert len(vm) == 2
    np.testing.assert_array_equal(vm.lookup(voxel_keys(np.array([[0.01, 0.01, 0.01], [0.06, 0, 0], [1, 1, 1]]), 0.05)),
                                  [0, 1, -1])


def test_memory_bound_holds_after_many_frames():
    rng = np.random.default_rng(3)
    cfg = MapperConfig(pixel_stride=1, max_primitives=3000, grid_size_x=20.0, grid_size_y=20.0)
    K_small = np.array([[60.0, 0, 32], [0, 60.0, 24], [0, 0, 1]])
    state = empty_mapper_state(cfg)
    for k in range(15):
        depth = rng.uniform(0.5, 4.5, (48, 64)).astype(np.float32)
        frame = RgbdFrame(depth=depth, K=K_small, X_WC=camera_pose(0.5 * k, 0.0, 0.3 * k), timestamp=0.2 * k)
        state = integrate_frame(state, frame, cfg)
        vm = state.voxels
        assert len(vm) <= cfg.max_primitives
        assert state.stats.n_primitives == len(vm)
        # Index integrity: the index is a permutation of the rows and finds every voxel again.
        rows = np.concatenate([vm.order, vm.recent_order])
        np.testing.assert_array_equal(np.sort(rows), np.arange(len(vm)))
        found = vm.lookup(voxel_keys(vm.means.astype(np.float64), vm.voxel_size))
        assert np.mean(found == np.arange(len(vm))) > 0.999
    assert state.stats.evicted_total > 0 and state.stats.frames_integrated == 15


# --------------------------------------------------------------------------------------------
# Frontiers.

def test_frontier_grouping_on_a_hand_made_grid():
    U, F, O = UNKNOWN, FREE, OCCUPIED
    cells = np.array([
        [U, U, U, U, U, U, U, U],
        [U, F, F, F, O, U, U, U],
        [U, F, F, F, O, U, F, U],
        [U, F, F, F, O, U, U, U],
        [O, O, O, O, O, U, U, U],
        [F, F, F, F, F, F, F, F],
        [F, F, F, F, F, F, F, F],
    ], np.uint8)
    occ = OccupancyMap(origin=(10.0, 20.0), resolution=0.5, cells=cells, explored=cells != U)
    fr = extract_frontiers(occ, min_cells=2)
    # Group A: the room's top row + left column (5 cells, 8-connected); group B: the bottom
    # band's row next to the unknown (cols 5..7 of row 5, 3 cells); the lone FREE cell (2, 6) is
    # a 1-cell group, dropped by min_cells. Grid edges are not unknown.
    assert [f.size for f in fr] == [5, 3]
    a, b = fr
    assert {tuple(c) for c in a.cells} == {(1, 1), (1, 2), (1, 3), (2, 1), (3, 1)}
    np.testing.assert_allclose(a.centroid_xy, [10.0 + 0.5 * (1.6 + 0.5), 20.0 + 0.5 * (1.6 + 0.5)])
    assert {tuple(c) for c in b.cells} == {(5, 5), (5, 6), (5, 7)}
    np.testing.assert_allclose(b.centroid_xy, [10.0 + 0.5 * 6.5, 20.0 + 0.5 * 5.5])
    assert tuple(b.anchor_xy) == tuple(occ.cell_to_world(5, 6))
    assert len(extract_frontiers(occ, min_cells=1)) == 3
    # Restricting to a bbox gives the same groups inside it.
    assert [f.size for f in extract_frontiers(occ, 2, bbox=(0, 3, 0, 4))] == [5]


# --------------------------------------------------------------------------------------------
# Detections.

def _wall_frame(t, x_cam=0.0, patch=(slice(10, 20), slice(20, 30)), label=7):
    """A camera 2 m in front of a wall (depth 2 everywhere) with a labelled patch."""
    depth = np.full((48, 64), 2.0, np.float32)
    depth[37:] = 0.0  # rows that would see the wall below the floor return nothing
    labels = np.full((48, 64), categories.WALL, np.int32)
    labels[patch] = label
    K_small = np.array([[60.0, 0, 32], [0, 60.0, 24], [0, 0, 1]])
    return RgbdFrame(depth=depth, labels=labels, K=K_small, X_WC=camera_pose(x_cam, 0.0, 0.0), timestamp=t)


def test_detections_need_two_frames():
    cfg = MapperConfig(pixel_stride=1, target_category="cat")
    tid = resolve_target_id(cfg.target_category)
    state = integrate_frame(empty_mapper_state(cfg), _wall_frame(0.0), cfg, target_id=tid)
    assert len(state.detections) == 1 and not state.detections[0].verified
    assert verified_detections(state.detections) == []
    # The same frame again (same timestamp) is not new: still one frame.
    state = integrate_frame(state, _wall_frame(0.0), cfg, target_id=tid)
    assert state.detections[0].frames_seen == 1 and not state.detections[0].verified
    # A second frame from a slightly different pose: verified, one track.
    state = integrate_frame(state, _wall_frame(0.2, x_cam=0.05), cfg, target_id=tid)
    (det,) = state.detections
    assert det.verified and det.frames_seen == 2 and det.category_id == categories.id_of("cat")
    assert len(det.points) > 10 and np.all(np.abs(det.points[:, 0] - 2.0) < 0.1)
    np.testing.assert_allclose(det.centroid, det.points.mean(0))
    # A blob elsewhere in one frame only is a separate, unverified track.
    state = integrate_frame(state, _wall_frame(0.4, patch=(slice(30, 40), slice(50, 60))), cfg, target_id=tid)
    assert len(state.detections) == 2 and [d.verified for d in state.detections] == [True, False]
    # No target configured: no detections.
    state = integrate_frame(empty_mapper_state(cfg), _wall_frame(0.0), cfg, target_id=0)
    assert state.detections == ()


# --------------------------------------------------------------------------------------------
# Bad input.

def test_bad_frames_are_counted_not_raised():
    cfg = MapperConfig(pixel_stride=1)
    good = _wall_frame(0.0)
    state = integrate_frame(empty_mapper_state(cfg), good, cfg)
    n0 = len(state.voxels)
    t = [0.0]

    def feed(**changes):
        nonlocal state
        t[0] += 0.2
        state = integrate_frame(state, dataclasses.replace(good, timestamp=t[0], **changes), cfg)
        return state.stats.faults

    nan_depth = good.depth.copy()
    nan_depth[:] = np.nan
    assert feed(depth=nan_depth)["nonfinite_depth"] == 1
    some_nan = good.depth.copy()
    some_nan[0, :5] = np.nan
    some_nan[1, :5] = -np.inf
    some_nan[2, :5] = np.inf  # +inf = no return, not a fault
    frames_before = state.stats.frames_integrated
    assert feed(depth=some_nan)["nonfinite_depth"] == 2
    assert state.stats.frames_integrated == frames_before + 1  # a few bad pixels: dropped, frame used
    assert feed(depth=np.zeros((0, 0), np.float32))["empty_depth"] == 1
    assert feed(depth=np.zeros((48, 64), np.float32))["all_invalid_depth"] == 1
    assert feed(depth=np.full((48, 64), 9.0, np.float32))["all_invalid_depth"] == 2  # all beyond depth_max
    bad_pose = good.X_WC.copy()
    bad_pose[0, 3] = np.nan
    assert feed(X_WC=bad_pose)["nonfinite_pose"] == 1
    assert feed(X_WC=np.eye(4) * 2)["bad_pose"] == 1
    assert feed(K=np.zeros((3, 3)))["bad_intrinsics"] == 1
    assert feed(labels=np.zeros((3, 3), np.int32))["label_shape_mismatch"] == 1
    assert feed(rgb=np.zeros((2, 2, 3), np.uint8))["rgb_shape_mismatch"] == 1
    jumped = good.X_WC.copy()
    jumped[0, 3] += 5.0
    ints = state.stats.frames_integrated
    assert feed(X_WC=jumped)["pose_jump"] == 1
    assert state.stats.frames_integrated == ints + 1  # a jump is accepted, only counted
    # Older than the last frame: skipped and counted; NaN timestamp: counted.
    state = integrate_frame(state, dataclasses.replace(good, timestamp=0.1), cfg)
    assert state.stats.faults["stale_timestamp"] == 1
    state = integrate_frame(state, dataclasses.replace(good, timestamp=float("nan")), cfg)
    assert state.stats.faults["bad_timestamp"] == 1
    # A segmenter that raises degrades to unknown labels.

    class Broken:
        def segment(self, frame):
            raise RuntimeError("boom")

        def describe(self):
            return {}

    t[0] += 0.2
    state = integrate_frame(state, dataclasses.replace(good, timestamp=t[0]), cfg, segmenter=Broken())
    assert state.stats.faults["segmenter_error"] == 1
    assert set(state.stats.faults) == set(FAULT_KINDS)
    assert state.stats.faults["integration_error"] == 0
    assert state.stats.frames_skipped == 8
    assert len(state.voxels) >= n0
    validate_gaussians(gaussians_from_voxels(state.voxels))


def test_states_are_immutable_values():
    cfg = MapperConfig(pixel_stride=1)
    s0 = integrate_frame(empty_mapper_state(cfg), _wall_frame(0.0), cfg)
    means0 = s0.voxels.means.copy()
    s1 = integrate_frame(s0, _wall_frame(0.2, x_cam=0.3), cfg)
    np.testing.assert_array_equal(s0.voxels.means, means0)  # the old state is untouched
    assert s1.stats.frames_integrated == 2 and s0.stats.frames_integrated == 1
    with pytest.raises(ValueError):
        s1.voxels.means[0, 0] = 1.0  # read-only
    c = copy.deepcopy(s1)
    assert c.voxels is s1.voxels and c.stats is not s1.stats  # cheap: immutable parts shared
    assert integrate_frame(s1, _wall_frame(0.2), cfg) is s1  # not a new timestamp: no change


# --------------------------------------------------------------------------------------------
# Gaussians helpers.

def test_gaussians_helpers_and_validation():
    a = make_gaussians(np.zeros((3, 3)), labels=[1, 2, 3])
    b = make_gaussians(np.ones((2, 3)), source=SOURCE_IMG, traj_id=[0, 1], confidences=0.3)
    g = concat_gaussians([a, b])
    assert len(g) == 5 and g.means.dtype == np.float64 and g.labels.dtype == np.int32
    assert list(g.source) == [0, 0, 0, 1, 1] and list(g.traj_id) == [-1, -1, -1, 0, 1]
    s = select_gaussians(g, g.source == SOURCE_IMG)
    assert len(s) == 2 and np.allclose(s.confidences, 0.3)
    assert len(select_gaussians(g, [0, 4])) == 2
    assert len(concat_gaussians([])) == 0 and gaussians_problems(Gaussians()) == []
    bad = dataclasses.replace(g, means=g.means.copy())
    bad.means[1, 2] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        validate_gaussians(bad)
    with pytest.raises(ValueError, match="length"):
        validate_gaussians(dataclasses.replace(g, labels=g.labels[:4]))
    with pytest.raises(ValueError):
        make_gaussians(np.zeros((2, 3)), labels=[1, 2, 3])
    assert gaussians_problems(dataclasses.replace(g, opacities=np.full(5, 2.0, np.float32)))
    with pytest.raises(ValueError):
        select_gaussians(g, np.ones(3, bool))


# --------------------------------------------------------------------------------------------
# The LeafSystem in a Diagram.

def test_mapper_system_in_a_diagram():
    from pydrake.common.value import AbstractValue
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder, LeafSystem
    from pydrake.systems.primitives import ConstantValueSource

    from systems.perception.mapper_system import AddMapper

    class FrameSource(LeafSystem):
        """A new wall frame every 0.2 s (timestamp = the sample time), camera creeping forward."""

        def __init__(self):
            super().__init__()
            self.DeclareAbstractOutputPort("rgbd", lambda: AbstractValue.Make(RgbdFrame()), self._calc,
                                           prerequisites_of_calc={self.time_ticket()})

        def _calc(self, context, output):
            k = int(math.floor(context.get_time() / 0.2 + 1e-9))
            output.set_value(_wall_frame(0.2 * k, x_cam=0.02 * k))

    cfg = MapperConfig(pixel_stride=2, target_category="cat", grid_size_x=10.0, grid_size_y=10.0)
    builder = DiagramBuilder()
    src = builder.AddSystem(FrameSource())
    dut = AddMapper(builder, cfg, rgbd_port=src.get_output_port(0))
    const = builder.AddSystem(ConstantValueSource(AbstractValue.Make(_wall_frame(0.0))))
    dut2 = AddMapper(builder, cfg, rgbd_port=const.get_output_port(0), name="mapper_constant")
    diagram = builder.Build()
    sim = Simulator(diagram)
    root = sim.get_mutable_context()
    snapshot = root.Clone()
    sim.AdvanceTo(1.0)
    ctx = dut.GetMyContextFromRoot(root)
    stats = dut.GetOutputPort("map_stats").Eval(ctx)
    assert stats.frames_integrated == 5  # updates at t = 0, 0.2, ..., 0.8 (the one at 1.0 opens the next step)
    assert sum(stats.faults.values()) == 0
    g = dut.GetOutputPort("gaussians_obs").Eval(ctx)
    assert isinstance(g, Gaussians) and len(g) > 100
    validate_gaussians(g)
    occ = dut.GetOutputPort("occupancy").Eval(ctx)
    assert isinstance(occ, OccupancyMap) and occ.cells.shape == (200, 200) and np.any(occ.cells == OCCUPIED)
    assert isinstance(dut.GetOutputPort("frontiers").Eval(ctx), list)
    dets = dut.GetOutputPort("detections").Eval(ctx)
    assert len(dets) == 1 and dets[0].verified
    # A constant frame is integrated once: its timestamp never changes.
    assert dut2.GetOutputPort("map_stats").Eval(dut2.GetMyContextFromRoot(root)).frames_integrated == 1
    # The cloned context is independent of the simulated one.
    assert dut.get_map_state(dut.GetMyContextFromRoot(snapshot)).stats.frames_integrated == 0
    assert dut.describe()["segmenter"] == {"segmenter": "ground_truth"}
    assert [dut.get_output_port(i).get_name() for i in range(dut.num_output_ports())] == [
        "gaussians_obs", "occupancy", "frontiers", "detections", "map_stats"]
    assert dut.get_input_port(0).get_name() == "rgbd"


def test_a_blinded_view_with_no_floor_in_it_is_no_drop():
    # Issue 14 v7: a frame whose only returns are a surface (no floor pixel at all) and whose other
    # pixels return nothing is a blinded camera, not a pit: without the floor-contact rule its
    # no-return rays aimed at the floor put pits on the floor behind the surface (through walls).
    X_WC = camera_pose(0.0, 0.0, 0.0)
    depth = np.zeros((H, W), np.float32)
    depth[: H // 3, :] = 1.0  # a wall patch in the upper third, 1 m ahead; the rest returns nothing
    frame = RgbdFrame(depth=depth, K=K, X_WC=X_WC, timestamp=0.0)
    with_rule = config(negative_from_invalid_rays=True, negative_invalid_max_range=3.0)
    occ = occupancy_map(integrate_frame(empty_mapper_state(with_rule), frame, with_rule).grid)
    assert not np.any(occ.cells == NEGATIVE)
    without = config(negative_from_invalid_rays=True, negative_invalid_max_range=3.0,
                     negative_noreturn_needs_floor=False, negative_noreturn_floor_below=False)
    occ_old = occupancy_map(integrate_frame(empty_mapper_state(without), frame, without).grid)
    assert np.any(occ_old.cells == NEGATIVE)
