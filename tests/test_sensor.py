"""Head RGB-D camera (systems/perception/rgbd_sensor.py) against hand-computed geometry and the ray caster."""

import math
import textwrap

from pathlib import Path
import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from diagrams.station import MakeNavigationStation, SetInitialPose, StationConfig
from scenes import categories
from scenes.geometry import scene_primitives
from scenes.mesh import SceneRaycaster, scenario_mesh
from scenes.scenario import parse_scenario
from models.go2.params import load_go2_params
from systems.perception.rgbd_sensor import (
    RESERVED_LABEL_MIN,
    DepthNoiseConfig,
    SensorConfig,
    add_depth_noise,
    clean_depth,
    clean_labels,
)

W, H = 160, 120
CABINET = categories.id_of("cabinet")
SOFA = categories.id_of("sofa")
SCENE = textwrap.dedent("""
    format: 1
    name: sensor_test
    target: sofa
    start: {xy: [0.5, 0.0], yaw_deg: 0}
    floor: {min: [-1, -2], max: [6, 5]}
    walls:
      - {start: [6, -2], end: [6, 5]}
    objects:
      - {category: cabinet, center: [3.0, 0.0], size: [0.5, 1.0, 1.2]}
      - {category: sofa, center: [0.5, 3.0], size: [2.0, 0.9, 0.8], yaw_deg: 180}
""")


@pytest.fixture(scope="module")
def station():
    sc = parse_scenario(SCENE)
    return sc, MakeNavigationStation(sc, config=StationConfig(sensor=SensorConfig(width=W, height=H)))


def _frame(station, xy, yaw, t=0.0):
    sc, dut = station
    context = dut.CreateDefaultContext()
    SetInitialPose(dut, context, xy, yaw)
    simulator = Simulator(dut, context)
    simulator.Initialize()
    if t > 0:
        simulator.AdvanceTo(t)
    return dut.GetOutputPort("rgbd").Eval(context)


def test_depth_and_label_of_a_box_in_front(station):
    frame = _frame(station, [0.5, 0.0], 0.0)
    params = load_go2_params()
    assert frame.valid and frame.source == "sim_vtk"
    assert frame.rgb.shape == (H, W, 3) and frame.rgb.dtype == np.uint8
    assert frame.depth.shape == (H, W) and frame.depth.dtype == np.float32
    assert frame.labels.shape == (H, W) and frame.labels.dtype == np.int32
    np.testing.assert_allclose(frame.K, params.camera.intrinsics(W, H))
    # Camera 0.30 m ahead of the base centre, cabinet face at x = 3.0 - 0.25.
    expected = 2.75 - (0.5 + 0.30)
    centre = frame.depth[H // 2 - 1:H // 2 + 1, W // 2 - 1:W // 2 + 1]
    np.testing.assert_allclose(centre, expected, atol=2e-3)
    assert np.all(frame.labels[H // 2 - 1:H // 2 + 1, W // 2 - 1:W // 2 + 1] == CABINET)
    # The face's edges land where the pinhole model (pixel centres at j + 0.5) puts them.
    f = frame.K[0, 0]
    u_left, u_right = W / 2 - f * 0.5 / expected, W / 2 + f * 0.5 / expected
    row = H // 2
    inside = [j for j in range(W) if u_left + 1.0 < j + 0.5 < u_right - 1.0]
    outside = [j for j in range(W) if j + 0.5 < u_left - 1.0 or j + 0.5 > u_right + 1.0]
    assert np.all(frame.labels[row, inside] == CABINET)
    assert not np.any(frame.labels[row, outside] == CABINET)
    v_top = H / 2 - frame.K[1, 1] * (1.2 - params.camera.z) / expected
    assert np.all(frame.labels[math.ceil(v_top + 1.0):row, W // 2] == CABINET)
    assert frame.labels[math.floor(v_top - 1.5), W // 2] != CABINET
    # X_WC is the camera pose in world (Drake camera axes: z forward = +x world here).
    np.testing.assert_allclose(frame.X_WC[:3, 3], [0.8, 0.0, 0.45], atol=1e-9)
    np.testing.assert_allclose(frame.X_WC[:3, 2], [1.0, 0.0, 0.0], atol=1e-9)


def test_sofa_in_view_carries_its_label_at_the_right_depth(station):
    frame = _frame(station, [0.5, 0.5], math.pi / 2)
    # Base faces +y; camera at y = 0.8, z = 0.45. The ray of the pixel just above the centre
    # rises, passes over the seat (top 0.44 m, front at y = 2.55) and hits the backrest's front
    # at y = 3.0 + 0.45 - 0.25; the one just below the centre drops 1.0e-2 m by 2.33 m and hits
    # the seat's top.
    sofa = frame.labels == SOFA
    assert sofa.sum() > 0.1 * W * H
    assert frame.labels[H // 2 - 1, W // 2] == SOFA
    assert frame.depth[H // 2 - 1, W // 2] == pytest.approx(3.2 - 0.8, abs=2e-3)
    slope = 0.5 / frame.K[1, 1]
    assert frame.labels[H // 2, W // 2] == SOFA
    assert frame.depth[H // 2, W // 2] == pytest.approx(0.01 / slope, abs=0.01)
    assert np.all(frame.depth[sofa & (frame.depth > 0)] < 3.45 - 0.8 + 0.01)
    assert categories.FLOOR in np.unique(frame.labels)


def test_matches_the_open3d_ray_caster(station):
    sc, _ = station
    frame = _frame(station, [0.2, -0.5], math.radians(25.0))
    params = load_go2_params()
    depth, labels, _, _ = SceneRaycaster(scenario_mesh(sc)).render(
        frame.K, frame.X_WC, W, H, params.camera.depth_min, params.camera.depth_max)
    both = (depth > 0) & (frame.depth > 0)
    assert both.mean() > 0.5
    # Same pinhole convention (principal point W/2, H/2; pixel centres at j + 0.5).
    assert np.median(np.abs(depth[both] - frame.depth[both])) < 1e-4
    assert np.percentile(np.abs(depth[both] - frame.depth[both]), 99) < 0.01
    assert (labels[both] == frame.labels[both]).mean() > 0.99
    assert ((depth > 0) == (frame.depth > 0)).mean() > 0.99


def test_frames_are_sampled_at_the_sensor_rate(station):
    frame = _frame(station, [0.5, 0.0], 0.0, t=0.5)
    assert frame.timestamp == pytest.approx(0.4)  # frames at 0, 0.2, 0.4 (5 Hz)
    with pytest.raises(ValueError):
        frame.depth[0, 0] = 1.0  # frames are shared read-only


def test_clean_depth_and_labels():
    d = np.array([[np.inf, 0.0, 0.1], [0.2, 2.5, 5.0], [5.01, np.nan, -1.0]], np.float32)
    out = clean_depth(d[..., None], 0.2, 5.0)
    np.testing.assert_array_equal(out, np.array([[0, 0, 0], [0.2, 2.5, 5.0], [0, 0, 0]], np.float32))
    assert out.dtype == np.float32
    lab = np.array([[6, 32764, 32765], [32766, 32767, 31]], np.int16)
    np.testing.assert_array_equal(clean_labels(lab[..., None]), [[6, 0, 0], [0, 0, 31]])
    assert RESERVED_LABEL_MIN == 32764


def test_depth_noise_is_reproducible_and_off_by_default():
    depth = np.full((48, 64), 3.0, np.float32)
    depth[:, :4] = 0.0
    assert add_depth_noise(depth, DepthNoiseConfig(), 3, 0.2, 5.0) is depth
    cfg = DepthNoiseConfig(enabled=True, sigma_a=0.005, dropout=0.05, seed=7)
    a = add_depth_noise(depth, cfg, 3, 0.2, 5.0)
    b = add_depth_noise(depth, cfg, 3, 0.2, 5.0)
    c = add_depth_noise(depth, cfg, 4, 0.2, 5.0)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert np.all(a[:, :4] == 0)  # invalid stays invalid
    valid = a[:, 4:] > 0
    assert 0.9 < valid.mean() < 0.99  # ~5 % dropout
    assert np.std(a[:, 4:][valid] - 3.0) == pytest.approx(0.005 * 9.0, rel=0.15)


def test_reduced_colour_resolution_is_upsampled_to_the_depth_grid():
    from diagrams.station import MakeNavigationStation, SetStartPose, StationConfig
    from pydrake.systems.analysis import Simulator
    from scenes.scenario import load_scenario
    from systems.perception.rgbd_sensor import SensorConfig

    sc = load_scenario(Path(__file__).resolve().parent.parent / "scenes" / "builtin" / "cat_behind_sofa.yaml")
    dut = MakeNavigationStation(sc, config=StationConfig(sensor=SensorConfig(width=160, height=120, color_scale=0.5)))
    ctx = dut.CreateDefaultContext()
    SetStartPose(dut, ctx, sc)
    Simulator(dut, ctx).Initialize()
    f = dut.GetOutputPort("rgbd").Eval(ctx)
    assert f.rgb.shape == (120, 160, 3) and f.labels.shape == (120, 160) and f.depth.shape == (120, 160)
    # Labels still name what depth sees: where the depth is valid and labelled, it is a real category.
    assert set(np.unique(f.labels)) <= {0, 3, 6, 7, 9, 30, 31, 40, 41}
    assert (f.labels == 31).mean() > 0.1  # the floor


# ------------------------------------------------------------------------------------------
# Colour from labels and depth (SensorConfig.color_mode = "shaded_labels", the default).

def _plane_depth(n_C, d, K, w, h):
    """Depth image of the plane {P : n . P = d} (camera frame) seen through K."""
    u, v = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    r = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    return (d / (r @ n_C)).astype(np.float32)


def test_depth_normals_of_a_tilted_plane_match_its_normal():
    from systems.perception.rgbd_sensor import depth_normals

    K = load_go2_params().camera.intrinsics(W, H)
    n = np.array([0.3, -0.4, -1.0])
    n /= np.linalg.norm(n)  # facing the camera (n . P < 0 for points in front)
    depth = _plane_depth(n, -2.0, K, W, H)
    assert np.all(depth > 0)
    got = depth_normals(depth, K)
    # Chords between neighbouring back-projected points lie in the plane: exact up to float32.
    np.testing.assert_allclose(got.reshape(-1, 3), np.tile(n, (W * H, 1)), atol=1e-4)


def test_depth_normals_next_to_a_depth_edge_take_their_own_surface():
    from systems.perception.rgbd_sensor import depth_normals

    K = load_go2_params().camera.intrinsics(W, H)
    near = _plane_depth(np.array([0.0, 0.0, -1.0]), -1.0, K, W, H)  # fronto-parallel at 1 m
    n_far = np.array([0.6, 0.0, -0.8])
    far = _plane_depth(n_far, -3.0, K, W, H)
    depth = np.where(np.arange(W)[None, :] < W // 2, near, far)
    depth[:, -3:] = 0.0  # no return
    got = depth_normals(depth, K)
    np.testing.assert_allclose(got[:, W // 2 - 1], np.tile([0.0, 0.0, -1.0], (H, 1)), atol=1e-4)  # last near column
    np.testing.assert_allclose(got[:, W // 2], np.tile(n_far, (H, 1)), atol=1e-4)  # first far one
    assert np.all(got[:, -3:] == 0)


def test_shaded_labels_are_albedo_times_lambert_light():
    from systems.perception.rgbd_sensor import LabelShading, shade_labels

    K = load_go2_params().camera.intrinsics(W, H)
    cfg = SensorConfig(ambient=0.2, headlight_intensity=0.5, ceiling_light_intensity=0.8,
                       ceiling_light_direction=(0.0, 0.0, -1.0))
    shading = LabelShading.from_config(cfg)
    depth = _plane_depth(np.array([0.0, 0.0, -1.0]), -2.0, K, W, H)  # a wall 2 m ahead
    labels = np.full((H, W), CABINET, np.int32)
    labels[:, :10] = 0  # nothing in view
    depth[:5] = 0.0  # beyond the depth range
    # Camera looking along world +x, level: z_C = x_W, y_C = -z_W. The ceiling light travels
    # along -z_W = +y_C, i.e. parallel to the wall: no ceiling term on it.
    R_WC = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    rgb = shade_labels(labels, depth, K, R_WC, shading).astype(float)
    albedo = np.round(np.array(categories.by_id(CABINET).color) * 255)
    np.testing.assert_allclose(rgb[10:, 10:].reshape(-1, 3), np.tile(albedo * 0.7, ((H - 10) * (W - 10), 1)), atol=1.01)
    np.testing.assert_allclose(rgb[:5, 10:].reshape(-1, 3), np.tile(albedo * 0.7, (5 * (W - 10), 1)), atol=1.01)
    np.testing.assert_allclose(rgb[:, :10].reshape(-1, 3), np.tile(np.round(np.array(shading.background) * 255), (H * 10, 1)), atol=1.01)
    # The floor (normal up, +(-y_C)) gets the ceiling light in full, not the headlight.
    floor = _plane_depth(np.array([0.0, -1.0, 0.0]), -0.3, K, W, H)  # y_C = 0.3 below the camera
    floor[floor <= 0] = 0.0  # above the horizon: no floor
    rgb_f = shade_labels(np.full((H, W), categories.FLOOR, np.int32), floor, K, R_WC, shading).astype(float)
    alb_f = np.round(np.array(categories.by_id(categories.FLOOR).color) * 255)
    np.testing.assert_allclose(rgb_f[H // 2 + 2:].reshape(-1, 3), np.tile(alb_f, ((H // 2 - 2) * W, 1)), atol=1.01)


def test_default_colour_is_shaded_from_labels_with_the_render_hues():
    """Same scene and pose, colour render vs label shading: for each category in view, the
    median chromaticity (r, g, b) / (r + g + b) agrees (shading only scales the albedo)."""
    sc = parse_scenario(SCENE)
    frames = {}
    for mode in ("shaded_labels", "render"):
        dut = MakeNavigationStation(sc, config=StationConfig(sensor=SensorConfig(width=W, height=H, color_mode=mode)))
        context = dut.CreateDefaultContext()
        SetInitialPose(dut, context, [0.5, -0.5], 0.9)
        Simulator(dut, context).Initialize()
        frames[mode] = dut.GetOutputPort("rgbd").Eval(context)
        assert ("color_image" in [dut.GetSubsystemByName("rgbd_packer").get_input_port(i).get_name()
                                  for i in range(dut.GetSubsystemByName("rgbd_packer").num_input_ports())]) == (mode == "render")
    shaded, render = frames["shaded_labels"], frames["render"]
    np.testing.assert_array_equal(shaded.labels, render.labels)
    np.testing.assert_allclose(shaded.depth, render.depth, atol=1e-4)  # merged vs per-primitive geometry
    seen = 0
    for cat in (CABINET, SOFA, categories.WALL, categories.FLOOR):
        mask = (shaded.labels == cat) & (render.rgb.astype(int).sum(-1) > 60)  # lit in the render
        if mask.sum() < 30:
            continue
        seen += 1
        chroma = [np.median(f.rgb[mask].astype(float) / f.rgb[mask].astype(float).sum(-1, keepdims=True), 0)
                  for f in (shaded, render)]
        np.testing.assert_allclose(chroma[0], chroma[1], atol=0.03, err_msg=categories.by_id(cat).name)
    assert seen >= 3


def test_unknown_colour_mode_is_refused():
    with pytest.raises(ValueError, match="color_mode"):
        MakeNavigationStation(parse_scenario(SCENE), config=StationConfig(sensor=SensorConfig(width=W, height=H, color_mode="vtk")))


def test_merged_perception_geometry_renders_the_same_depth_and_labels():
    from pydrake.geometry import Role

    sc = parse_scenario(SCENE)
    frames, n_perception = {}, {}
    for merge in (False, True):
        dut = MakeNavigationStation(sc, config=StationConfig(
            sensor=SensorConfig(width=W, height=H), merge_perception_geometry=merge))
        context = dut.CreateDefaultContext()
        SetInitialPose(dut, context, [0.5, -0.5], 0.9)
        Simulator(dut, context).Initialize()
        frames[merge] = dut.GetOutputPort("rgbd").Eval(context)
        plant = dut.GetSubsystemByName("plant")
        sg = dut.GetSubsystemByName("scene_graph") if dut.HasSubsystemNamed("scene_graph") else None
        if sg is not None:
            world = plant.GetBodyFrameIdOrThrow(plant.world_body().index())
            n_perception[merge] = len(sg.model_inspector().GetGeometries(world, Role.kPerception))
    np.testing.assert_array_equal(frames[True].labels, frames[False].labels)
    np.testing.assert_allclose(frames[True].depth, frames[False].depth, atol=1e-4)
    assert (frames[True].labels == CABINET).sum() > 50 and (frames[True].labels == SOFA).sum() > 50
    if n_perception:
        # One mesh per category in the scene (floor, wall, cabinet, sofa) instead of one per part.
        assert n_perception[True] < n_perception[False]
        assert n_perception[True] == len({p.category_id for p in scene_primitives(sc)})
