"""evaluation.view_points: where the target can be seen and stopped at (a benchmark diagnostic)."""

import math

import pytest

from evaluation.view_points import success_view_points
from scenes.scenario import parse_scenario

# A 5 m x 4 m room. The cat sits in a pocket closed by a 1.2 m divider at x = 1.2 (from the south
# wall to the north wall but for nothing: sealed), so the success region's reachable cells lie on
# the divider's far side: no view point, and nothing of the cat is visible from the floor.
SEALED = """
format: 1
name: sealed_pocket
target: cat
max_steps: 100
start: {xy: [3.5, 2.0], yaw_deg: 180}
floor: {min: [0.0, 0.0], max: [5.0, 4.0]}
rooms:
  - {name: r, type: living_room, min: [0.0, 0.0], max: [5.0, 4.0]}
walls:
  - {start: [0, 0], end: [5, 0]}
  - {start: [5, 0], end: [5, 4]}
  - {start: [5, 4], end: [0, 4]}
  - {start: [0, 4], end: [0, 0]}
objects:
  - {category: cat, center: [0.6, 2.0], size: [0.45, 0.20, 0.30], yaw_deg: 0}
  - {category: divider, center: [1.2, 2.0], size: [0.1, 4.0, 1.2], yaw_deg: 0}
"""


def test_a_target_sealed_behind_a_divider_has_no_view_point_and_no_evidence():
    v = success_view_points(parse_scenario(SEALED))
    assert v.success_cells > 0  # the success region reaches across the divider...
    assert v.view_points == 0 and v.best_fraction == 0.0  # ...but the cat is never seen from it
    assert v.visible_fraction == 0.0 and math.isinf(v.stop_gap_m) and not v.stoppable
    assert v.as_dict()["stop_gap_m"] is None and v.as_dict()["viewable"] is False


def test_a_target_in_the_open_is_seen_from_its_success_region():
    sc = parse_scenario(SEALED.replace("  - {category: divider, center: [1.2, 2.0], size: [0.1, 4.0, 1.2], yaw_deg: 0}\n", ""))
    v = success_view_points(sc)
    assert v.view_points > 0.5 * v.success_cells and v.viewable
    assert v.visible_fraction > 0.2
    # The nearest reachable cell to the cat's seen surface: the ground-truth grid keeps the base
    # centre ~0.45 m from the cat's footprint (circumscribed radius + margin), well inside 0.95 m.
    assert 0.3 < v.stop_gap_m < 0.7 and v.stoppable


def test_a_low_divider_is_seen_over():
    v = success_view_points(parse_scenario(SEALED.replace("[0.1, 4.0, 1.2]", "[0.1, 4.0, 0.2]")))
    assert v.view_points > 0 and v.stoppable
