"""HM3D episodes through the simulator and the evaluation harness, on the tiny scene of
tests/test_hm3d.py (written here in the HM3D formats): collision proxies from the GT grid, the
station, run_episode (observation and full@oracle navigators) and scripts/evaluate.py."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from pydrake.geometry import Role
from pydrake.systems.analysis import Simulator

from diagrams.station import MakeNavigationStation, SetInitialPose, StationConfig
from evaluation.episode import EpisodeConfig, run_episode, sim_world
from scenes.hm3d import grid_rectangles, hm3d_collision_primitives, load_hm3d_episode
from scenes.mesh import build_mesh
from models.go2.params import load_go2_params
from systems.perception.rgbd_sensor import SensorConfig
from test_hm3d import make_scene  # the scene writer (tests/ is on sys.path under pytest)

REPO = Path(__file__).resolve().parent.parent
HALF_LENGTH = 0.35  # Go2 collision box half length
FAST = StationConfig(sensor=SensorConfig(width=32, height=24, rate_hz=1.0))


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("hm3d_episode")
    root, ep_file, _ = make_scene(tmp)
    return root, ep_file, load_hm3d_episode(ep_file, root, out_dir=tmp / "out")


def test_grid_rectangles_cover_the_mask_exactly():
    L = np.zeros((4, 5), bool)
    L[0:3, 0] = True  # an L: a column and a row sharing a corner
    L[2, 0:4] = True
    rects = grid_rectangles(L)
    assert rects == [(0, 0, 3, 1), (2, 1, 3, 4)]
    rng = np.random.default_rng(3)
    for _ in range(20):
        mask = rng.random((17, 23)) < 0.6
        cover = np.zeros(mask.shape, int)
        for r0, c0, r1, c1 in grid_rectangles(mask):
            assert r0 < r1 and c0 < c1
            cover[r0:r1, c0:c1] += 1
        np.testing.assert_array_equal(cover, mask.astype(int))  # covered once, nothing else
    assert grid_rectangles(np.zeros((3, 3), bool)) == []


def test_collision_proxies_cover_walls_near_the_floor_only(scene):
    _, _, ep = scene
    grid = ep.nav_grid(robot_radius=0.35)
    proxies = hm3d_collision_primitives(grid, floor_z=ep.floor_z)
    assert proxies and all(p.collision and not p.visual and p.shape == "box" for p in proxies)
    # Far fewer boxes than obstacle cells (merged), and every box spans the blocking height band.
    n_cells = int((~grid.floor | grid.blocked).sum())
    assert len(proxies) < n_cells / 10
    assert all(np.isclose(p.z_range()[0], 0.02) and np.isclose(p.z_range()[1], 0.40) for p in proxies)

    def covered(x, y):
        return any(abs(x - p.X_WG[0, 3]) <= p.size[0] / 2 and abs(y - p.X_WG[1, 3]) <= p.size[1] / 2 for p in proxies)

    assert covered(3.0, 1.0)  # the divider wall
    assert covered(4.8, 2.76)  # the chair's side (its hollow inside is floor the base cannot reach)
    assert not covered(2.0, 1.5) and not covered(4.5, 1.2)  # open floor; under the table top
    assert not covered(8.0, 2.0)  # outside the scan, farther than the band from any floor
    # A collision-only proxy is never seen: not drawn, not in the ray-cast mesh.
    assert len(build_mesh(list(ep.primitives) + proxies).triangles) == len(build_mesh(ep.primitives).triangles)


def test_station_walls_stop_the_base_and_proxies_are_not_rendered(scene):
    _, _, ep = scene
    grid = ep.nav_grid(robot_radius=0.35)
    dut = MakeNavigationStation(ep.scenario, config=FAST, prims=ep.sim_primitives(grid))
    inspector = dut.GetSubsystemByName("scene_graph").model_inspector()
    perceived = [inspector.GetName(g) for g in inspector.GetAllGeometryIds(Role.kPerception)]
    assert not any("proxy" in name for name in perceived)
    assert sum("hm3d_" in name and "proxy" not in name for name in perceived) == len(ep.primitives)

    context = dut.CreateDefaultContext()
    SetInitialPose(dut, context, [1.5, 1.0], 0.0)
    dut.GetInputPort("velocity_command").FixValue(context, np.array([1.0, 0.0, 0.0]))
    Simulator(dut, context).AdvanceTo(4.0)
    x = dut.GetOutputPort("gt_X_WB").Eval(context).translation()[0]
    events = dut.GetOutputPort("gt_events").Eval(context)
    # The divider's face is at x = 2.95, quantised to the 0.05 m grid; without proxies the base
    # would be past x = 5 by now.
    assert 2.95 - 0.05 - HALF_LENGTH - 0.05 < x < 2.95 + 0.05 - HALF_LENGTH + 0.01
    assert events.collisions == 1 and not events.in_hazard


def test_sim_world_of_an_hm3d_episode(scene):
    _, _, ep = scene
    world = sim_world(ep, load_go2_params().planning_radius)
    assert world.scenario is ep.scenario and world.oracle_scene is ep.mesh
    assert len(world.prims) > len(ep.primitives)
    assert world.nav_grid.is_navigable(np.array(ep.scenario.start.xy))
    with pytest.raises(TypeError, match="Scenario or an Hm3dEpisode"):
        sim_world("occlusion:0", 0.35)


def test_observation_navigator_finds_the_chair_in_the_hm3d_scene(scene):
    _, _, ep = scene
    r = run_episode(ep, EpisodeConfig(variant="no_imagination", max_steps=80, width=160, height=120))
    assert r["outcome"] != "error", r.get("message")
    assert r["message"] == ""
    assert 3.0 < r["shortest_path_m"] < 8.0  # around the divider (tests/test_hm3d.py)
    assert r["outcome"] == "success" and r["dtg_m"] == 0.0 and 0.0 < r["spl"] <= 1.0
    assert r["target"] == "chair"


def test_full_navigator_with_the_oracle_ray_casts_the_hm3d_mesh(scene):
    _, _, ep = scene
    r = run_episode(ep, EpisodeConfig(variant="full", world_model="oracle", max_steps=12, width=160, height=120))
    assert r["outcome"] != "error", r.get("message")
    assert r["is_oracle"] is True and r["world_model"] == "oracle"
    assert r["triggers"] >= 1


def test_evaluate_runs_an_hm3d_suite(scene, tmp_path):
    root, ep_file, _ = scene
    out = tmp_path / "run"
    cmd = [sys.executable, str(REPO / "scripts/evaluate.py"), "--suite", f"hm3d:{ep_file}", "--hm3d-scenes", str(root),
           "--variants", "no_imagination", "--max-steps", "6", "--width", "80", "--height", "60",
           "--workers", "1", "--progress", "lines", "--no-report", "--out", str(out)]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=REPO)
    assert p.returncode == 0, p.stdout + p.stderr
    rows = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    assert len(rows) == 1 and rows[0]["outcome"] in ("timeout", "success"), rows[0].get("message")
    assert rows[0]["suite"] == "hm3d" and rows[0]["steps"] >= 1
    # A scenes folder that does not exist is a usage error (exit 2), not a run of errors.
    bad = cmd[:cmd.index("--hm3d-scenes") + 1] + [str(tmp_path / "nope")] + cmd[cmd.index("--hm3d-scenes") + 2:]
    p = subprocess.run(bad[:-1] + [str(tmp_path / "run2")], capture_output=True, text=True, timeout=120, cwd=REPO)
    assert p.returncode == 2 and "--hm3d-scenes" in p.stderr


def test_simulate_script_runs_an_hm3d_episode(scene, tmp_path):
    root, ep_file, _ = scene
    out = tmp_path / "r.json"
    p = subprocess.run([sys.executable, str(REPO / "scripts/simulate.py"), "--scenario", f"hm3d:{ep_file}#0",
                        "--hm3d-scenes", str(root), "--max-steps", "4", "--resolution", "80x60", "--out", str(out)],
                       capture_output=True, text=True, timeout=300, cwd=REPO)
    assert p.returncode == 0, p.stdout + p.stderr
    r = json.loads(out.read_text())
    assert r["outcome"] in ("timeout", "success") and r["steps"] >= 1 and r["target"] == "chair"
