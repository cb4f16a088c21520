"""Occluder-aware trajectory sampler (paper Appendix B): hand-computed geometry, ranking,
filtering, bad input, rendered frames and the LeafSystem in a Diagram."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.common.value import AbstractValue
from pydrake.common.yaml import yaml_load_typed
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantValueSource

from scenes import categories
from scenes.mesh import SceneRaycaster, scenario_mesh
from scenes.scenario import parse_scenario
from models.go2.params import CameraMount
from systems.imagination.occluder_sampler import (SamplerParams, SamplerResult, back_project, blocked_positions,
                                                  convex_boundary, etas, lateral_arc, lateral_poses,
                                                  lateral_targets, look_at_poses, orbit_geometry, rank_candidates,
                                                  sample_from_points, sample_trajectories, u_heights, u_poses,
                                                  visible_vertices, wrap_angle)
from systems.imagination.occluder_sampler_system import AddOccluderSampler, OccluderSampler
from systems.types import FREE, OCCUPIED, OccupancyMap, RgbdFrame

TOL = 1e-6
DTH = math.radians(20.0)
R_ROBOT, DELTA = 0.35, 0.20


# ---------------------------------------------------------------- helpers

def pose_xy_yaw(x, y, yaw, z=0.0) -> np.ndarray:
    X = np.eye(4)
    X[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
    X[:3, 3] = [x, y, z]
    return X


def camera_of(X_WB) -> np.ndarray:
    return X_WB @ CameraMount().X_BC()  # camera 0.30 m ahead of the base, 0.45 m high


def box_points(x0, x1, y0, y1, z1=0.8, step=0.05, floor=True) -> np.ndarray:
    """Points on the four sides of an axis-aligned box (corners included exactly), plus floor."""
    xs = np.linspace(x0, x1, int(round((x1 - x0) / step)) + 1)
    ys = np.linspace(y0, y1, int(round((y1 - y0) / step)) + 1)
    zs = np.linspace(0.1, z1, 8)
    pts = []
    for z in zs:
        pts += [[x, y0, z] for x in xs] + [[x, y1, z] for x in xs]
        pts += [[x0, y, z] for y in ys] + [[x1, y, z] for y in ys]
    if floor:  # ground points around the box: must be removed
        g = np.mgrid[x0 - 1:x1 + 1:0.1, y0 - 1:y1 + 1:0.1].reshape(2, -1).T
        pts += [[a, b, 0.0] for a, b in g]
    return np.array(pts, float)


def free_map(x0=-3.0, y0=-2.0, w=10.0, h=10.0, res=0.05) -> OccupancyMap:
    n, m = int(round(h / res)), int(round(w / res))
    return OccupancyMap(origin=(x0, y0), resolution=res, cells=np.full((n, m), FREE, np.uint8),
                        explored=np.ones((n, m), bool), timestamp=0.0)


def occupy_disk(occ: OccupancyMap, xy, radius=0.05):
    c = occ.cell_to_world(*np.mgrid[0:occ.cells.shape[0], 0:occ.cells.shape[1]])
    occ.cells[np.linalg.norm(c - np.asarray(xy), axis=-1) <= radius] = OCCUPIED


# The reference box (a): 1.0 m wide (x) x 0.6 m deep (y), centre (1, 3); robot at (1, 0.7)
# facing +y, so the camera is at (1, 1, 0.45), 2 m in front of the box centre.
BOX_A = np.array([[0.5, 2.7], [1.5, 2.7], [1.5, 3.3], [0.5, 3.3]])
X_WB_A = pose_xy_yaw(1.0, 0.7, math.pi / 2)
X_WC_A = camera_of(X_WB_A)


def hand_box_a():
    """Appendix B by hand for box (a)."""
    h = {}
    h["c"] = np.array([1.0, 3.0])
    h["r"] = math.sqrt(0.5 ** 2 + 0.3 ** 2)
    h["d_c"] = max(h["r"] + R_ROBOT + DELTA, 1.0)  # = 1.13309519
    h["theta_0"] = -math.pi / 2  # camera (1, 1) is straight below c
    # Visible: the front edge y = 2.7; corner (0.5, 2.7) is the robot's left.
    h["theta_min"] = math.atan2(-0.3, -0.5)  # -(π - atan 0.6) = -2.60117315
    h["theta_max"] = math.atan2(-0.3, 0.5)  # -atan 0.6 = -0.54041950
    h["theta_L"] = h["theta_min"] - DTH
    h["theta_R"] = h["theta_max"] + DTH
    h["w_L"] = h["theta_L"] - h["theta_0"]  # -1.37944268 (no wrap needed)
    h["d_L"] = h["d_c"] * abs(h["w_L"])  # 1.56303986, inside [1, 3]
    h["bar_L"] = h["theta_0"] - h["d_L"] / h["d_c"]
    h["bar_R"] = h["theta_0"] + (h["theta_R"] - h["theta_0"])
    return h


# ---------------------------------------------------------------- geometry by hand

def test_orbit_geometry_box_head_on_by_hand():
    h = hand_box_a()
    g = orbit_geometry(BOX_A, X_WC_A[:2, 3], robot_radius=R_ROBOT, safety_margin=DELTA, d_c_min=1.0)
    assert np.allclose(g.center, h["c"], atol=TOL)
    assert g.radius == pytest.approx(h["r"], abs=TOL) and g.radius == pytest.approx(0.58309519, abs=1e-8)
    assert g.d_c == pytest.approx(1.13309519, abs=1e-8)
    assert g.theta_0 == pytest.approx(h["theta_0"], abs=TOL)
    assert g.theta_min == pytest.approx(-2.60117315, abs=1e-8) == h["theta_min"]
    assert g.theta_max == pytest.approx(-0.54041950, abs=1e-8)
    assert g.visible.tolist() == [True, True, False, False]  # only the front edge faces the camera

    t = lateral_targets(g.theta_min, g.theta_max, DTH)
    assert t["L"] == pytest.approx(h["theta_L"], abs=TOL) and t["R"] == pytest.approx(h["theta_R"], abs=TOL)
    lit = lateral_targets(g.theta_min, g.theta_max, DTH, "paper_literal")
    assert lit["L"] == pytest.approx(g.theta_max + DTH, abs=TOL) and lit["R"] == pytest.approx(g.theta_min - DTH, abs=TOL)

    d_L, bar_L = lateral_arc(t["L"], g.theta_0, g.d_c, 1.0, 3.0)
    assert d_L == pytest.approx(1.56303986, abs=1e-8) and d_L == pytest.approx(h["d_L"], abs=TOL)
    assert bar_L == pytest.approx(h["bar_L"], abs=TOL) and bar_L == pytest.approx(h["theta_L"], abs=TOL)
    d_R, bar_R = lateral_arc(t["R"], g.theta_0, g.d_c, 1.0, 3.0)
    assert d_R == pytest.approx(d_L, abs=TOL) and bar_R == pytest.approx(h["bar_R"], abs=TOL)

    # Poses: first on the orbit at θ_0, last at θ̄_L; level, looking at c_t.
    X = lateral_poses(g, bar_L, 0.45, 24)
    assert X.shape == (24, 4, 4)
    assert np.allclose(X[0, :3, 3], [1.0, 3.0 - h["d_c"], 0.45], atol=TOL)
    last = [1.0 + h["d_c"] * math.cos(h["bar_L"]), 3.0 + h["d_c"] * math.sin(h["bar_L"]), 0.45]
    assert np.allclose(X[-1, :3, 3], last, atol=TOL)
    assert np.allclose(X[-1, :3, 3], [-0.11241358, 2.78449888, 0.45], atol=1e-7)  # robot's left (-x)
    assert np.allclose(X[0, :3, :3], [[1, 0, 0], [0, 0, 1], [0, -1, 0]], atol=TOL)  # x right, y down, z +y
    psi = math.atan2(3.0 - last[1], 1.0 - last[0])  # ψ_k = atan2(c − p)
    assert np.allclose(X[-1, :3, 2], [math.cos(psi), math.sin(psi), 0.0], atol=TOL)
    for Xk in X:
        R = Xk[:3, :3]
        assert np.allclose(R.T @ R, np.eye(3), atol=1e-9) and np.linalg.det(R) == pytest.approx(1.0)
        assert abs(R[2, 0]) < 1e-12 and R[2, 1] < 0  # x_C horizontal, y_C points down
        assert np.linalg.norm(Xk[:2, 3] - h["c"]) == pytest.approx(h["d_c"], abs=TOL)
    # Arc samples: φ_k = (1 − η_k) θ_0 + η_k θ̄_v.
    k = 7
    phi = (1 - k / 23) * h["theta_0"] + k / 23 * h["bar_L"]
    assert np.allclose(X[k, :2, 3], h["c"] + h["d_c"] * np.array([math.cos(phi), math.sin(phi)]), atol=TOL)


def test_u_trajectory_heights_and_view_by_hand():
    g = orbit_geometry(BOX_A, X_WC_A[:2, 3], robot_radius=R_ROBOT, safety_margin=DELTA, d_c_min=1.0)
    z = u_heights(0.45, 1.2, 25)
    assert z[0] == pytest.approx(0.45, abs=TOL) and z[12] == pytest.approx(1.65, abs=TOL)
    assert z[-1] == pytest.approx(0.45, abs=TOL)
    assert z[6] == pytest.approx(0.45 + 1.2 * math.sin(math.pi * 0.25), abs=TOL)
    X = u_poses(g, 0.45, 1.2, 25)
    theta_u = 0.5 * (g.theta_min + g.theta_max)
    assert theta_u == pytest.approx(-math.pi / 2, abs=TOL)  # symmetric span
    anchor = np.array([1.0, 3.0 - g.d_c])
    assert np.allclose(X[:, :2, 3], anchor, atol=TOL)  # a fixed horizontal anchor
    assert np.allclose(X[:, 2, 3], z, atol=TOL)
    # Level at η = 0, pitched down over the occluder at η = 0.5, looking at (c_t, z_cam).
    assert np.allclose(X[0, :3, 2], [0, 1, 0], atol=TOL)
    pitch = math.atan2(1.2, g.d_c)
    assert np.allclose(X[12, :3, 2], [0, math.cos(pitch), -math.sin(pitch)], atol=TOL)
    assert etas(24)[-1] == 1.0 and etas(24)[1] == pytest.approx(1 / 23)


def test_orbit_geometry_oblique_view_sees_two_faces():
    cam = np.array([-0.5, 1.0])
    g = orbit_geometry(BOX_A, cam, robot_radius=R_ROBOT, safety_margin=DELTA, d_c_min=1.0)
    theta_0 = math.atan2(1.0 - 3.0, -0.5 - 1.0)
    assert g.theta_0 == pytest.approx(theta_0, abs=TOL)
    assert g.visible.tolist() == [True, True, False, True]  # front edge and the left side x = 0.5
    # (0.5, 3.3) at atan2(0.3, -0.5) = 2.60117 unwraps to 2.60117 - 2π around θ_0 = -2.21430.
    assert g.theta_min == pytest.approx(math.atan2(0.3, -0.5) - 2 * math.pi, abs=TOL)
    assert g.theta_max == pytest.approx(math.atan2(-0.3, 0.5), abs=TOL)
    d_L, bar_L = lateral_arc(g.theta_min - DTH, g.theta_0, g.d_c, 1.0, 3.0)
    w = g.theta_min - DTH - theta_0
    assert d_L == pytest.approx(g.d_c * abs(w), abs=TOL) and bar_L == pytest.approx(theta_0 + w, abs=TOL)
    X = u_poses(g, 0.45, 1.2, 24)
    tu = 0.5 * (g.theta_min + g.theta_max)
    assert np.allclose(X[0, :2, 3], g.center + g.d_c * np.array([math.cos(tu), math.sin(tu)]), atol=TOL)


def test_arc_length_clamps_by_hand():
    # Narrow deep box seen end-on: |wrap(θ_L − θ_0)| d_c < d_v^min -> d_v = 1.0.
    narrow = np.array([[0.85, 2.0], [1.15, 2.0], [1.15, 4.0], [0.85, 4.0]])
    g = orbit_geometry(narrow, [1.0, 1.0], robot_radius=R_ROBOT, safety_margin=DELTA, d_c_min=1.0)
    d_c = math.hypot(0.15, 1.0) + 0.55
    assert g.d_c == pytest.approx(d_c, abs=TOL)
    theta_min = -math.pi / 2 - math.atan(0.15)
    assert g.theta_min == pytest.approx(theta_min, abs=TOL)
    assert d_c * DTH + d_c * math.atan(0.15) < 1.0
    d_v, bar = lateral_arc(theta_min - DTH, g.theta_0, g.d_c, 1.0, 3.0)
    assert d_v == pytest.approx(1.0, abs=TOL) and bar == pytest.approx(-math.pi / 2 - 1.0 / d_c, abs=TOL)
    # Wide box close by: d_c |wrap(θ_L − θ_0)| > d_v^max -> d_v = 3.0.
    wide = np.array([[-0.5, 1.6], [2.5, 1.6], [2.5, 2.0], [-0.5, 2.0]])
    g = orbit_geometry(wide, [1.0, 1.0], robot_radius=R_ROBOT, safety_margin=DELTA, d_c_min=1.0)
    d_c = math.hypot(1.5, 0.2) + 0.55
    d_v, bar = lateral_arc(g.theta_min - DTH, g.theta_0, g.d_c, 1.0, 3.0)
    assert g.theta_min == pytest.approx(math.atan2(-0.2, -1.5), abs=TOL)
    assert d_v == pytest.approx(3.0, abs=TOL) and bar == pytest.approx(-math.pi / 2 - 3.0 / d_c, abs=TOL)
    # d_c^min: a tiny occluder orbits at 1.0 m.
    tiny = np.array([[0.9, 2.9], [1.1, 2.9], [1.1, 3.1], [0.9, 3.1]])
    g = orbit_geometry(tiny, [1.0, 1.0], robot_radius=R_ROBOT, safety_margin=DELTA, d_c_min=1.0)
    assert g.d_c == 1.0
    # sgn(0) = 0: a target at θ_0 stays at θ_0 (degenerate, as written).
    assert lateral_arc(0.3, 0.3, 1.5, 1.0, 3.0) == (1.0, 0.3)


def test_wrap_and_boundary_helpers():
    assert wrap_angle(math.pi) == pytest.approx(-math.pi)
    assert wrap_angle(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    # Hull of a dense rectangle with points on its edges: its 4 corners, CCW.
    B = convex_boundary(box_points(0.5, 1.5, 2.7, 3.3, floor=False)[:, :2], 0.005)
    assert len(B) == 4 and {tuple(np.round(b, 9)) for b in B} == {tuple(b) for b in BOX_A}
    x, y = B[:, 0], B[:, 1]
    assert np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y) > 0
    # Large point sets go through the prefilter: same hull.
    rng = np.random.default_rng(0)
    pts = np.concatenate([rng.uniform([0.5, 2.7], [1.5, 3.3], (5000, 2)), BOX_A])
    B2 = convex_boundary(pts, 0.005)
    assert {tuple(np.round(b, 9)) for b in B2} == {tuple(b) for b in BOX_A}
    # A segment is visible from both sides, not from its own line.
    seg = np.array([[0.0, 1.0], [1.0, 1.0]])
    assert visible_vertices(seg, [0.5, 0.0]).all() and not visible_vertices(seg, [2.0, 1.0]).any()
    with pytest.raises(ValueError, match="inside"):
        orbit_geometry(BOX_A, [1.0, 3.0], robot_radius=R_ROBOT, safety_margin=DELTA, d_c_min=1.0)
    with pytest.raises(ValueError, match="degenerate"):
        orbit_geometry(np.array([[1.0, 1.0]]), [0, 0], robot_radius=R_ROBOT, safety_margin=DELTA, d_c_min=1.0)


def test_look_at_pose_is_drake_camera_convention():
    X = look_at_poses(np.array([[0.0, 0.0, 1.0]]), [2.0, 0.0, 0.0])[0]
    z = np.array([2.0, 0.0, -1.0]) / math.sqrt(5)
    assert np.allclose(X[:3, 2], z) and np.allclose(X[:3, 0], [0, -1, 0])
    assert np.allclose(X[:3, 1], np.cross(z, [0, -1, 0]))
    assert np.allclose(RotationMatrix(X[:3, :3]).matrix(), X[:3, :3])  # a valid rotation


@settings(max_examples=40, deadline=None)
@given(cx=st.floats(-3, 3), cy=st.floats(2.0, 5.0), w=st.floats(0.2, 2.0), d=st.floats(0.2, 1.5),
       yaw=st.floats(-math.pi, math.pi), camx=st.floats(-2, 2))
def test_geometry_properties(cx, cy, w, d, yaw, camx):
    c, s = math.cos(yaw), math.sin(yaw)
    corners = np.array([[-w / 2, -d / 2], [w / 2, -d / 2], [w / 2, d / 2], [-w / 2, d / 2]]) @ [[c, s], [-s, c]]
    corners += [cx, cy]
    cam = np.array([camx, 0.0])
    B = convex_boundary(corners)
    g = orbit_geometry(B, cam, robot_radius=R_ROBOT, safety_margin=DELTA, d_c_min=1.0)
    assert g.theta_min <= g.theta_0 + 1e-9 <= g.theta_max + 2e-9
    assert g.theta_0 - math.pi < g.theta_min and g.theta_max < g.theta_0 + math.pi  # contiguous
    t = lateral_targets(g.theta_min, g.theta_max, DTH)
    for kind, sign in (("L", -1), ("R", 1)):
        d_v, bar = lateral_arc(t[kind], g.theta_0, g.d_c, 1.0, 3.0)
        assert 1.0 - 1e-9 <= d_v <= 3.0 + 1e-9
        assert g.d_c * abs(bar - g.theta_0) == pytest.approx(d_v)
        X = lateral_poses(g, bar, 0.45, 24)
        assert np.allclose(np.linalg.norm(X[:, :2, 3] - g.center, axis=1), g.d_c)
        to_c = g.center - X[:, :2, 3]
        assert np.all(np.einsum("ij,ij->i", X[:, :2, 2], to_c) > 0)  # looks at c_t
        # Robot-side naming: L ends left of the camera's view ray to c_t, R right of it (unless
        # the target is more than π away, when sgn(wrap(θ_v − θ_0)) takes the short way round).
        ray = g.center - cam
        end = X[-1, :2, 3] - cam
        if abs(t[kind] - g.theta_0) < math.pi:
            assert sign * (ray[0] * end[1] - ray[1] * end[0]) < 1e-9


# ---------------------------------------------------------------- point cloud stages

def test_back_project_is_D_Kinv_p():
    K = np.array([[400.0, 0, 160], [0, 400.0, 120], [0, 0, 1]])
    depth = np.zeros((240, 320), np.float32)
    depth[100, 200] = 2.0
    depth[10, 10] = np.nan
    X_WC = camera_of(pose_xy_yaw(1.0, 2.0, 0.3))
    p, pix, n_nan, n_below = back_project(depth, K, X_WC, pixel_offset=0.5)
    assert n_nan == 1 and n_below == 0 and pix.tolist() == [100 * 320 + 200]
    x_C = 2.0 * np.linalg.inv(K) @ [200.5, 100.5, 1.0]
    assert np.allclose(p[0], X_WC[:3, :3] @ x_C + X_WC[:3, 3], atol=1e-9)
    # The ground band drops the point when it is below z_min.
    p2, _, _, n_below = back_project(depth, K, X_WC, z_min=p[0, 2] + 0.01)
    assert len(p2) == 0 and n_below == 1
    with pytest.raises(ValueError, match="singular"):
        back_project(depth, np.zeros((3, 3)), X_WC)
    with pytest.raises(ValueError, match="2D"):
        back_project(np.zeros((4, 4, 1)), K, X_WC)


def test_pipeline_on_box_points_matches_hand_values():
    h = hand_box_a()
    res = sample_from_points(box_points(0.5, 1.5, 2.7, 3.3), X_WC_A, X_WB_A, None, SamplerParams())
    o = res.occluder
    assert o is not None and res.reason.startswith("ok")
    assert res.stats["n_ground"] > 0  # floor points were removed
    assert np.allclose(o.center, h["c"], atol=TOL) and o.radius == pytest.approx(h["r"], abs=TOL)
    assert o.d_c == pytest.approx(h["d_c"], abs=TOL)
    assert (o.theta_min, o.theta_max, o.theta_0) == pytest.approx(
        (h["theta_min"], h["theta_max"], h["theta_0"]), abs=TOL)
    assert o.top_z == pytest.approx(0.8) and o.category == 0
    kinds = {t.kind: t for t in res.trajectories}
    assert list(kinds) == ["L", "R", "U"] and all(t.valid for t in res.trajectories)
    L, R, U = kinds["L"], kinds["R"], kinds["U"]
    assert L.theta_target == pytest.approx(h["theta_L"], abs=TOL)
    assert L.theta_terminal == pytest.approx(h["bar_L"], abs=TOL)
    assert L.arc_length == pytest.approx(h["d_L"], abs=TOL)
    assert R.theta_terminal == pytest.approx(h["bar_R"], abs=TOL)
    assert L.poses[-1, 0, 3] < 1.0 < R.poses[-1, 0, 3]  # L ends on the robot's left (-x)
    assert np.allclose(L.poses[0], R.poses[0], atol=TOL)
    assert np.allclose(U.poses[11, 2, 3], 0.45 + 1.2 * math.sin(math.pi * 11 / 23), atol=TOL)
    assert L.poses.shape == R.poses.shape == U.poses.shape == (24, 4, 4)
    assert L.occluder_id == o.id
    assert "clearance unchecked" in L.reason  # no occupancy map given


# ---------------------------------------------------------------- ranking and forward cone

def test_rank_candidates_by_hand():
    # Robot at the origin facing +x. A: big, near, straight ahead. B: small, near, 30° left.
    # C: big, far, 30° right. D: big, near, 50° left (outside θ_fwd = 45°).
    cen = np.array([[2.0, 0.0], [2.0 * math.cos(0.5236), 2.0 * math.sin(0.5236)],
                    [4.0 * math.cos(-0.5236), 4.0 * math.sin(-0.5236)],
                    [2.0 * math.cos(math.radians(50)), 2.0 * math.sin(math.radians(50))]])
    area = np.array([0.6, 0.1, 0.6, 0.9])
    rk = rank_candidates(cen, area, [0.0, 0.0], 0.0, math.radians(45))
    assert rk["forward"].tolist() == [True, True, True, False]
    h = np.array([1.0, math.cos(0.5236), math.cos(0.5236)])
    A_bar = area[:3] / 0.6
    d_bar = np.array([2.0, 2.0, 4.0]) / 4.0
    rho = A_bar + (1 - d_bar) + h / 1.0
    assert np.allclose(rk["rho"][:3], rho, atol=TOL) and np.isnan(rk["rho"][3])
    # ρ = 2.5 (A), 0.1/0.6 + 0.5 + cos 30° = 1.533 (B), 1 + 0 + cos 30° = 1.866 (C).
    assert rk["rho"][0] == pytest.approx(2.5) and rk["order"].tolist() == [0, 2, 1]
    # The paper's min-max N(·) variant, and the single-candidate case.
    mm = rank_candidates(cen[:3], area[:3], [0, 0], 0.0, math.radians(45), "minmax", 1e-6)
    N = lambda x: (x - x.min()) / (x.max() - x.min() + 1e-6)  # noqa: E731
    rho_mm = N(area[:3]) + (1 - N(np.array([2.0, 2.0, 4.0]))) + N(h)
    assert np.allclose(mm["rho"], rho_mm, atol=TOL) and mm["order"][0] == 0
    one = rank_candidates(cen[:1], area[:1], [0, 0], 0.0, math.radians(45))
    assert one["rho"][0] == pytest.approx(2.0)  # Ā = 1, d̄ = 1, h̄ = 1
    one_mm = rank_candidates(cen[:1], area[:1], [0, 0], 0.0, math.radians(45), "minmax")
    assert one_mm["rho"][0] == pytest.approx(1.0) and np.isfinite(one_mm["rho"]).all()
    # Forward cone edge: |bearing| ≤ θ_fwd is in.
    edge = rank_candidates(np.array([[1.0, 1.0]]), [1.0], [0, 0], 0.0, math.radians(45))
    assert edge["forward"][0]


def test_pipeline_prefers_big_near_aligned_and_filters_the_cone():
    X_WB = pose_xy_yaw(0.0, 0.0, 0.0)
    X_WC = camera_of(X_WB)
    big_near = box_points(2.0, 2.6, -0.5, 0.5)  # ahead
    small_near = box_points(2.0, 2.3, 1.0, 1.3, floor=False)  # ~28° left
    big_far = box_points(4.5, 5.1, -2.6, -1.6, floor=False)  # ~-24°, far
    side = box_points(0.8, 2.0, 2.0, 3.5, floor=False)  # bigger, 60° left: outside the cone
    pts = np.concatenate([big_near, small_near, big_far, side])
    res = sample_from_points(pts, X_WC, X_WB, None, SamplerParams())
    assert np.allclose(res.occluder.center, [2.3, 0.0], atol=TOL)
    by_id = {c.id: c for c in res.candidates}
    assert len(by_id) == 4
    side_row = [c for c in res.candidates if c.centroid[1] > 2.0][0]
    assert not side_row.forward and side_row.note == "outside the forward cone" and side_row.rank == -1
    ranks = sorted((c.rank, c.id) for c in res.candidates if c.forward)
    assert by_id[ranks[0][1]].rho == pytest.approx(max(c.rho for c in res.candidates if c.forward))
    # Only the side box: no forward candidate.
    res = sample_from_points(side, X_WC, X_WB, None, SamplerParams())
    assert res.occluder is None and res.trajectories == [] and res.reason == "no forward candidates"
    # A wider cone accepts it.
    res = sample_from_points(side, X_WC, X_WB, None, SamplerParams(theta_fwd_deg=70.0))
    assert res.occluder is not None


def test_max_occluders_option_within_budget():
    X_WB = pose_xy_yaw(0.0, 0.0, 0.0)
    pts = np.concatenate([box_points(2.0, 2.6, -0.5, 0.5), box_points(3.0, 3.5, 1.8, 2.6, floor=False)])
    res = sample_from_points(pts, camera_of(X_WB), X_WB, None, SamplerParams())
    assert len(res.occluders) == 1 and len(res.trajectories) == 3  # the paper: one occluder
    res = sample_from_points(pts, camera_of(X_WB), X_WB, None,
                             SamplerParams(max_occluders=2, max_trajectories=5))
    assert len(res.occluders) == 2 and [o.rank for o in res.occluders] == [0, 1]
    assert len(res.valid_trajectories) == 5
    assert [t.occluder_id for t in res.trajectories[:3]] == [res.occluders[0].id] * 3
    assert {t.occluder_id for t in res.trajectories[3:]} == {res.occluders[1].id}


# ---------------------------------------------------------------- traversability

def test_lateral_truncation_and_drop_against_occupancy():
    h = hand_box_a()
    pts = box_points(0.5, 1.5, 2.7, 3.3)
    params = SamplerParams()
    c, d_c, th0 = h["c"], h["d_c"], h["theta_0"]

    def on_orbit(phi, extra=0.0):
        return c + (d_c + extra) * np.array([math.cos(phi), math.sin(phi)])

    # Obstacle 0.3 m outside the orbit near the end of the left path: L is truncated.
    occ = free_map()
    occupy_disk(occ, on_orbit(h["bar_L"] + 0.05, 0.30))
    res = sample_from_points(pts, X_WC_A, X_WB_A, occ, params)
    L, R, U = res.trajectories
    assert L.kind == "L" and L.valid and L.truncated and "truncated" in L.reason
    assert params.d_v_min <= L.arc_length < h["d_L"] - 0.05
    assert h["bar_L"] < L.theta_terminal < th0 and L.poses.shape == (24, 4, 4)
    assert not blocked_positions(occ, L.poses[:, :2, 3], R_ROBOT).any()
    step = h["d_L"] / 23 / d_c  # one original pose spacing further would hit the obstacle
    fine = np.linspace(L.theta_terminal, L.theta_terminal - 2 * step, 20)
    assert blocked_positions(occ, np.stack([on_orbit(p) for p in fine]), R_ROBOT).any()
    assert R.valid and R.reason == "clear" and not R.truncated and U.valid
    assert R.theta_terminal == pytest.approx(h["bar_R"], abs=TOL)

    # Obstacle on the orbit 0.9 m into the left path: the clear prefix (~0.4 m) is < d_v^min,
    # so L is dropped.
    occ = free_map()
    occupy_disk(occ, on_orbit(th0 - 0.9 / d_c))
    res = sample_from_points(pts, X_WC_A, X_WB_A, occ, params)
    L, R, U = res.trajectories
    assert not L.valid and L.reason.startswith("blocked at pose") and "< 1.00 m" in L.reason
    assert R.valid and U.valid and len(res.valid_trajectories) == 2 and res.reason.startswith("ok")
    # With truncate_min_fraction 0.3 the ~0.4 m prefix is kept.
    res = sample_from_points(pts, X_WC_A, X_WB_A, occ, SamplerParams(truncate_min_fraction=0.3))
    L = res.trajectories[0]
    assert L.valid and L.truncated and 0.3 <= L.arc_length < 0.5, L.arc_length

    # Start pose blocked: both laterals dropped; U's anchor is its own cell, so U is too.
    occ = free_map()
    occupy_disk(occ, on_orbit(th0))
    res = sample_from_points(pts, X_WC_A, X_WB_A, occ, params)
    L, R, U = res.trajectories
    assert not L.valid and not R.valid and "start pose blocked" in L.reason
    assert not U.valid and U.reason == "anchor blocked"
    assert res.reason.startswith("no valid trajectory")

    # Unknown cells do not block (what is behind the occluder is unknown); a pit (NEGATIVE) does.
    occ = free_map()
    occ.cells[:] = 0
    assert all(t.valid for t in sample_from_points(pts, X_WC_A, X_WB_A, occ, params).trajectories)
    assert blocked_positions(occ, [[0.0, 0.0]], 0.3).tolist() == [False]
    occ.cells[:] = 3
    assert blocked_positions(occ, [[0.0, 0.0]], 0.3).tolist() == [True]


def test_u_view_check_rejects_an_occluder_taller_than_the_apex():
    pts = box_points(0.5, 1.5, 2.7, 3.3, z1=1.9)
    res = sample_from_points(pts, X_WC_A, X_WB_A, None, SamplerParams())
    U = res.trajectories[2]
    assert U.kind == "U" and not U.valid and "apex 1.65 m not above" in U.reason


# ---------------------------------------------------------------- rendered frames

SOFA_SCENE = """
format: 1
name: sofa_in_front
target: cat
start: {xy: [4.0, 0.8], yaw_deg: 90}
floor: {min: [0.0, 0.0], max: [8.0, 6.0]}
walls:
  - {start: [0, 0], end: [8, 0]}
  - {start: [8, 0], end: [8, 6]}
  - {start: [8, 6], end: [0, 6]}
  - {start: [0, 6], end: [0, 0]}
objects:
  - {category: sofa, center: [4.0, 3.0], size: [2.0, 0.9, 0.8], yaw_deg: 180}
  - {category: cat, center: [4.0, 3.9], size: [0.45, 0.20, 0.30]}
"""

EMPTY_SCENE = """
format: 1
name: empty_room
target: cat
start: {xy: [4.0, 0.8], yaw_deg: 90}
floor: {min: [0.0, 0.0], max: [8.0, 6.0]}
walls:
  - {start: [0, 0], end: [8, 0]}
  - {start: [8, 0], end: [8, 6]}
  - {start: [8, 6], end: [0, 6]}
  - {start: [0, 6], end: [0, 0]}
objects:
  - {category: cat, center: [4.0, 0.3], size: [0.45, 0.20, 0.30]}  # behind the robot
"""

W, H = 320, 240


def render_frame(text, X_WB) -> RgbdFrame:
    cam = CameraMount()
    K = cam.intrinsics(W, H)
    X_WC = camera_of(X_WB)
    depth, labels, rgb, _ = SceneRaycaster(scenario_mesh(parse_scenario(text))).render(
        K, X_WC, W, H, cam.depth_min, cam.depth_max)
    return RgbdFrame(rgb=rgb, depth=depth, labels=labels, K=K, X_WC=X_WC, timestamp=0.0, source="replay")


@pytest.fixture(scope="module")
def sofa_frame():
    X_WB = pose_xy_yaw(4.0, 0.8, math.pi / 2)
    return render_frame(SOFA_SCENE, X_WB), X_WB


def test_rendered_sofa_is_the_occluder(sofa_frame):
    frame, X_WB = sofa_frame
    sofa = categories.by_name("sofa").id
    for labels in (frame.labels, np.zeros((0, 0), np.int32)):
        f = RgbdFrame(depth=frame.depth, labels=labels, K=frame.K, X_WC=frame.X_WC, timestamp=0.0)
        for stride in (2, 4):
            res = sample_trajectories(f, X_WB, free_map(0.0, 0.0, 8.0, 6.0), SamplerParams(pixel_stride=stride))
            o = res.occluder
            assert o is not None and res.reason.startswith("ok"), res.reason
            assert o.category == (sofa if labels.size else 0)
            assert np.linalg.norm(o.center - [4.0, 3.0]) < 0.15
            assert o.theta_min < o.theta_0 < o.theta_max
            assert len(res.valid_trajectories) == 3
            L, R, U = res.trajectories
            assert L.poses[-1, 0, 3] < 4.0 < R.poses[-1, 0, 3]  # robot faces +y: left is -x
            assert U.poses[:, 2, 3].max() == pytest.approx(0.45 + 1.2 * math.sin(math.pi * 11 / 23), abs=1e-6)
            if not labels.size:  # the back wall is a cluster, rejected as structure
                assert any(c.note.startswith("structure") for c in res.candidates)


def test_no_occluder_reasons():
    X_WB = pose_xy_yaw(4.0, 0.8, math.pi / 2)
    frame = render_frame(EMPTY_SCENE, X_WB)
    res = sample_trajectories(frame, X_WB, None, SamplerParams())
    assert res.trajectories == [] and res.occluder is None
    assert res.reason.startswith("no non-ground points (")  # the walls in view are labelled structure
    unlabelled = RgbdFrame(depth=frame.depth, K=frame.K, X_WC=frame.X_WC, timestamp=0.0)
    res = sample_trajectories(unlabelled, X_WB, None, SamplerParams())
    assert res.trajectories == [] and "structure" in res.reason
    # Floor only (the camera looks down at an empty floor).
    floor = np.mgrid[0:3:0.05, -1:1:0.05].reshape(2, -1).T
    pts = np.column_stack([floor, np.zeros(len(floor))])
    res = sample_from_points(pts, X_WC_A, X_WB_A, None, SamplerParams())
    assert res.reason == "no non-ground points" and res.trajectories == []
    # Only a low object (0.1 m high debris).
    res = sample_from_points(box_points(0.5, 1.5, 2.7, 3.3, z1=0.15), X_WC_A, X_WB_A, None, SamplerParams())
    assert res.occluder is None and "low" in res.candidates[0].note


# ---------------------------------------------------------------- the LeafSystem

def evaluate(dut, frame, X_WB, occ=None):
    ctx = dut.CreateDefaultContext()
    dut.GetInputPort("rgbd").FixValue(ctx, AbstractValue.Make(frame))
    dut.GetInputPort("X_WB").FixValue(ctx, AbstractValue.Make(X_WB))
    if occ is not None:
        dut.GetInputPort("occupancy").FixValue(ctx, AbstractValue.Make(occ))
    return dut.GetOutputPort("trajectories").Eval(ctx)


def test_bad_inputs_give_reasons_not_exceptions(sofa_frame):
    frame, X_WB_np = sofa_frame
    dut = OccluderSampler(SamplerParams())
    X_WB = RigidTransform(X_WB_np)
    ok = evaluate(dut, frame, X_WB)
    assert ok.reason.startswith("ok") and len(ok.valid_trajectories) == 3

    def variant(**kw):
        d = dict(depth=frame.depth, labels=frame.labels, K=frame.K, X_WC=frame.X_WC, timestamp=0.0)
        d.update(kw)
        return RgbdFrame(**d)

    cases = {
        "no frame": variant(depth=np.zeros((0, 0), np.float32)),
        "no valid depth": variant(depth=np.zeros_like(frame.depth)),
        "no valid depth (": variant(depth=np.full_like(frame.depth, np.nan)),
        "bad input: pose is not finite": variant(X_WC=np.full((4, 4), np.nan)),
        "bad input: K is singular": variant(K=np.zeros((3, 3))),
        "bad input: K is not finite": variant(K=np.full((3, 3), np.inf)),
        "bad input: ValueError": variant(depth=np.zeros((4, 4, 2), np.float32)),
    }
    for expected, f in cases.items():
        res = evaluate(dut, f, X_WB)
        assert isinstance(res, SamplerResult) and res.trajectories == [] and res.occluder is None
        assert res.reason.startswith(expected), (expected, res.reason)
    nan_pose = RigidTransform(p=[np.nan, 0.0, 0.0])
    assert evaluate(dut, frame, nan_pose).reason == "bad input: pose is not finite"
    # Some NaN pixels are just invalid pixels (DESIGN.md §4): still a result, and counted.
    d = frame.depth.copy()
    d[:40, :] = np.nan
    res = evaluate(dut, variant(depth=d), X_WB)
    assert res.reason.startswith("ok") and res.stats["n_nonfinite_depth"] > 0
    # A label image of the wrong shape is ignored.
    res = evaluate(dut, variant(labels=np.zeros((3, 3), np.int32)), X_WB)
    assert res.reason.startswith("ok") and res.occluder.category == 0
    # Unconnected ports.
    ctx = dut.CreateDefaultContext()
    assert dut.GetOutputPort("trajectories").Eval(ctx).reason == "rgbd not connected"
    with pytest.raises(ValueError):
        OccluderSampler(SamplerParams(kinds=["L", "X"]))


def test_leaf_system_in_a_diagram(sofa_frame):
    frame, X_WB_np = sofa_frame
    occ = free_map(0.0, 0.0, 8.0, 6.0)
    builder = DiagramBuilder()
    rgbd = builder.AddSystem(ConstantValueSource(AbstractValue.Make(frame)))
    pose = builder.AddSystem(ConstantValueSource(AbstractValue.Make(RigidTransform(X_WB_np))))
    grid = builder.AddSystem(ConstantValueSource(AbstractValue.Make(occ)))
    dut = AddOccluderSampler(builder, SamplerParams(pixel_stride=4), rgbd=rgbd.get_output_port(),
                             X_WB=pose.get_output_port(), occupancy=grid.get_output_port())
    builder.ExportOutput(dut.GetOutputPort("trajectories"), "trajectories")
    diagram = builder.Build()
    assert dut.get_name() == "occluder_sampler"
    assert [dut.get_input_port(i).get_name() for i in range(3)] == ["rgbd", "X_WB", "occupancy"]
    simulator = Simulator(diagram)
    simulator.AdvanceTo(1.0)
    res = diagram.GetOutputPort("trajectories").Eval(simulator.get_context())
    assert res.reason.startswith("ok") and res.occluder.category == categories.by_name("sofa").id
    assert len(res.valid_trajectories) == 3
    assert all(t.poses.shape == (24, 4, 4) for t in res.trajectories)
    # A second context of the same diagram gives the same answer (no state on the system).
    ctx2 = diagram.CreateDefaultContext()
    assert diagram.GetOutputPort("trajectories").Eval(ctx2).reason == res.reason


def test_params_load_from_yaml():
    p = yaml_load_typed(schema=SamplerParams, data="""
n_pose: 12
kinds: [L, U]
delta_theta_deg: 10.0
pixel_stride: 4
lateral_naming: paper_literal
max_occluders: 2
""")
    assert p.n_pose == 12 and p.kinds == ["L", "U"] and p.pixel_stride == 4 and p.max_occluders == 2
    defaults = SamplerParams()
    assert (defaults.n_pose, defaults.safety_margin, defaults.d_c_min, defaults.delta_theta_deg,
            defaults.d_v_min, defaults.d_v_max, defaults.theta_fwd_deg, defaults.h_max,
            defaults.robot_radius) == (24, 0.20, 1.0, 20.0, 1.0, 3.0, 45.0, 1.2, 0.35)
    res = sample_from_points(box_points(0.5, 1.5, 2.7, 3.3), X_WC_A, X_WB_A, None, p)
    assert [t.kind for t in res.trajectories] == ["L", "U"] and res.trajectories[0].poses.shape == (12, 4, 4)
    # paper_literal: "L" is θ_max + Δθ, which in W (z up) is the robot's right.
    assert res.trajectories[0].poses[-1, 0, 3] > 1.0
    with pytest.raises(Exception, match="unknown"):
        yaml_load_typed(schema=SamplerParams, data="n_poses: 3\n")
