"""evaluation.map_errors: phantom pits and obstacles of a final map against the true scene."""

import numpy as np

from evaluation.map_errors import map_errors
from scenes.scenario import parse_scenario
from systems.types import FREE, NEGATIVE, OCCUPIED, UNKNOWN

# A 5 m x 4 m room with one pit (3.2-3.8, 0.7-1.3) and a cabinet (1.2-1.8, 2.8-3.2).
ROOM = """
format: 1
name: map_errors_room
target: cat
max_steps: 100
start: {xy: [0.8, 0.8], yaw_deg: 0}
floor: {min: [0.0, 0.0], max: [5.0, 4.0]}
rooms:
  - {name: r, type: living_room, min: [0.0, 0.0], max: [5.0, 4.0]}
walls:
  - {start: [0, 0], end: [5, 0]}
  - {start: [5, 0], end: [5, 4]}
  - {start: [5, 4], end: [0, 4]}
  - {start: [0, 4], end: [0, 0]}
hazards:
  - {kind: pit, center: [3.5, 1.0], size: [0.6, 0.6]}
objects:
  - {category: cat, center: [4.3, 3.3], size: [0.45, 0.20, 0.30], yaw_deg: 0}
  - {category: cabinet, center: [1.5, 3.0], size: [0.6, 0.4, 0.8], yaw_deg: 0}
"""
RES = 0.05
FRAME = (0.0, 0.0, RES)  # cell (0, 0)'s lower-left corner at the room's corner


def cells(x0, x1, y0, y1):
    """Row / column slices of the cells whose centres lie in [x0, x1] x [y0, y1]."""
    return slice(int(round(y0 / RES)), int(round(y1 / RES))), slice(int(round(x0 / RES)), int(round(x1 / RES)))


def test_phantom_pits_and_obstacles_are_counted_true_ones_are_not():
    sc = parse_scenario(ROOM)
    occ = np.full((80, 100), FREE, np.uint8)
    occ[cells(3.2, 3.8, 0.7, 1.3)] = NEGATIVE  # the true pit: 12 x 12 cells
    occ[cells(3.85, 3.9, 0.7, 1.3)] = NEGATIVE  # its rim, 0.05-0.1 m outside: within the tolerance
    occ[cells(0.9, 1.05, 1.0, 1.15)] = NEGATIVE  # a phantom, 2 m from the pit: 3 x 3 cells
    occ[cells(1.2, 1.8, 2.8, 3.2)] = OCCUPIED  # the cabinet: 12 x 8 cells
    occ[cells(2.5, 2.6, 2.0, 2.1)] = OCCUPIED  # a phantom obstacle in the open: 2 x 2 cells
    occ[0, :] = OCCUPIED  # the south wall's face
    occ[cells(0.0, 0.5, 3.5, 4.0)] = UNKNOWN
    e = map_errors(sc, occ, FRAME)
    assert e.pit_cells == 144 + 12 + 9 and e.phantom_pit_cells == 9
    assert e.occupied_cells == 96 + 4 + 100 and e.phantom_obstacle_cells == 4


def test_a_pit_cell_beyond_the_tolerance_is_a_phantom_and_an_empty_map_has_no_errors():
    sc = parse_scenario(ROOM)
    occ = np.full((80, 100), FREE, np.uint8)
    occ[cells(3.2, 3.8, 1.6, 1.65)] = NEGATIVE  # 0.3 m north of the pit's edge: 12 cells
    assert map_errors(sc, occ, FRAME).phantom_pit_cells == 12
    assert map_errors(sc, occ, FRAME, pit_tolerance=0.5).phantom_pit_cells == 0
    assert map_errors(sc, np.zeros((0, 0), np.uint8), np.zeros(0)).as_dict() == dict(
        pit_cells=0, phantom_pit_cells=0, occupied_cells=0, phantom_obstacle_cells=0)
    # A map cell outside the scene's grid counts as a phantom of its kind.
    far = np.full((4, 4), NEGATIVE, np.uint8)
    assert map_errors(sc, far, (50.0, 50.0, RES)).phantom_pit_cells == 16
