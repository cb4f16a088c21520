"""Issue 14 regression scenes: two built-in scenarios on which the navigator of before the progress
monitor waited forever once it had seen the target.

* ``doorway_target``: the cat is seen through a 1.0 m doorway at a steep angle, but no path
  through observed free space reaches it; the old navigator walked to the room A wall point
  nearest the cat and stood there, beside the doorway, until the timeout.
* ``shelf_blocked_end``: the plant shows over a long shelf whose near end is blocked by clutter;
  the old navigator stood south of the shelf by the blocked end, 0.29 m outside the success
  region, until the timeout, instead of going round the other end.

Measured when the scenes were written (320x240, 300 steps; `scripts/simulate.py`): the old
navigator (commit 503dfac) timed out in all three variants on both scenes; the new one succeeded
in 56 / 56 / 60 steps (no_imagination / frontier / full) on doorway_target and 56 / 56 / 42 on
shelf_blocked_end.
"""

from pathlib import Path

import numpy as np
import pytest

from evaluation.episode import EpisodeConfig, run_episode
from models.go2.params import load_go2_params
from scenes import categories
from scenes.generator.checks import camera_pose, ground_truth
from scenes.generator.constants import ROBOT_RADIUS
from scenes.ground_truth import distance_to_target
from scenes.mesh import SceneRaycaster, scenario_mesh
from scenes.scenario import load_scenario

BUILTIN = Path(__file__).resolve().parent.parent / "scenes" / "builtin"
SCENES = ("doorway_target", "shelf_blocked_end")
VARIANTS = ("no_imagination", "frontier", "full")
MAX_STEPS = 300

# Per scene: (axis, limit) of the side the success region must not reach (room A: x < 3; south
# of the shelf: y < 2.3). Standing there is not finding the target.
WRONG_SIDE = {"doorway_target": (0, 3.0), "shelf_blocked_end": (1, 2.3)}


def _scene(name):
    return load_scenario(BUILTIN / f"{name}.yaml")


@pytest.mark.parametrize("name", SCENES)
def test_scene_loads_is_solvable_and_shows_the_target_from_the_start(name):
    sc = _scene(name)
    assert sc.name == name and sc.max_steps == MAX_STEPS
    gt = ground_truth(sc)
    assert gt.grid.is_navigable(np.array(sc.start.xy))
    assert gt.solvable()
    # Not reachable in a straight line: the segment from the start to the target leaves the
    # navigable cells (door jamb / shelf) away from the target's own footprint.
    target = np.asarray(sc.target_objects()[0].center, float)
    seg = np.asarray(sc.start.xy, float) + np.linspace(0.0, 1.0, 400)[:, None] * (target - sc.start.xy)
    away = seg[distance_to_target(sc, seg) > ROBOT_RADIUS + 0.1]
    assert not gt.grid.is_navigable(away).all()
    # The success region stays on the target's side of the wall / shelf.
    axis, limit = WRONG_SIDE[name]
    centers = gt.grid.spec.cell_centers()
    wrong = gt.grid.navigable & (centers[..., axis] < limit)
    assert not (gt.success & wrong).any()
    assert float(distance_to_target(sc, centers[wrong]).min()) > sc.success_distance + 0.1
    # The target is in the start camera's view (through the doorway / over the shelf).
    cam = load_go2_params().camera
    w, h = 160, 120
    _, labels, _, _ = SceneRaycaster(scenario_mesh(sc)).render(cam.intrinsics(w, h), camera_pose(sc.start), w, h,
                                                              max_depth=cam.depth_max)
    assert int((labels == sc.target_category.id).sum()) >= 5
    if name == "shelf_blocked_end":
        assert any(hz.kind == "clutter" for hz in sc.hazards)
        assert categories.by_name("clutter").kind == "hazard"


@pytest.mark.slow
@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("name", SCENES)
def test_navigator_reaches_the_target_without_deadlock(name, variant):
    r = run_episode(_scene(name), EpisodeConfig(variant=variant, max_steps=MAX_STEPS))
    info = {k: r.get(k) for k in ("outcome", "steps", "final_xy", "dtg_m", "monitor", "planner_last_status",
                                  "first_target_sighting_step", "message")}
    assert r["message"] == "", info
    assert r["first_target_sighting_step"] >= 1, info
    assert r["outcome"] == "success", info  # STOP inside the success region
    assert r["steps"] <= MAX_STEPS and r["dtg_m"] == 0.0, info
