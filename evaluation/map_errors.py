"""Errors of the robot's final observed map against the true scene (an evaluator-side diagnostic).

The navigator never sees this: it reads the scenario's ground truth, as the metrics do. For one
episode it compares the mapper's final occupancy (``EpisodeTrace.final_occupancy``, the
UNKNOWN / FREE / OCCUPIED / NEGATIVE codes of systems.types) with the scene:

- ``phantom_pit_cells``: NEGATIVE cells farther than ``pit_tolerance`` from every true pit. The
  planner inflates pit cells into no-go zones, so a phantom pit on the robot's way is a wall that
  is not there (issue 14, version 15: 22 of 200 final maps of a pit-free family held some, up to
  907 cells, from no-return depth beside too-close surfaces).
- ``phantom_obstacle_cells``: OCCUPIED cells farther than ``obstacle_tolerance`` from every true
  obstacle footprint (walls, objects with parts in the mapper's obstacle band, clutter).

Tolerances absorb the mapper's quantisation (5 cm cells, a cell proud of a true surface) and the
pit rim; the true footprints come from ``scenes.grid.build_nav_grid`` with the body height set to
the mapper's ``obstacle_max_z`` (what the mapper calls an obstacle).
"""

import dataclasses

import cv2
import numpy as np

from scenes import categories
from scenes.grid import build_nav_grid
from scenes.scenario import Scenario
from systems.perception.mapper_config import MapperConfig
from systems.types import NEGATIVE, OCCUPIED

PIT_TOLERANCE_M = 0.2  # a NEGATIVE cell this close to a true pit is the pit (its rim, quantisation)
OBSTACLE_TOLERANCE_M = 0.15  # an OCCUPIED cell this close to a true footprint is that obstacle


@dataclasses.dataclass(frozen=True)
class MapErrors:
    pit_cells: int  # NEGATIVE cells of the final map
    phantom_pit_cells: int  # ... farther than the pit tolerance from every true pit
    occupied_cells: int  # OCCUPIED cells of the final map
    phantom_obstacle_cells: int  # ... farther than the obstacle tolerance from every true obstacle

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


def _near(mask: np.ndarray, radius_cells: int) -> np.ndarray:
    """``mask`` dilated by a (2r + 1)-square: cells within r cells of a set cell (Chebyshev)."""
    if radius_cells <= 0:
        return mask.astype(bool)
    k = np.ones((2 * radius_cells + 1, 2 * radius_cells + 1), np.uint8)
    return cv2.dilate(mask.astype(np.uint8), k) > 0


def map_errors(sc: Scenario, occupancy: np.ndarray, frame, *, pit_tolerance: float = PIT_TOLERANCE_M,
               obstacle_tolerance: float = OBSTACLE_TOLERANCE_M) -> MapErrors:
    """The final map's phantom pits and obstacles; ``frame`` = (x0, y0, resolution) of the
    occupancy's cell (0, 0) lower-left corner (``EpisodeTrace.final_occupancy_frame``). An
    observed cell outside the scene's grid counts as a phantom of its kind."""
    occ = np.asarray(occupancy)
    if occ.size == 0:
        return MapErrors(pit_cells=0, phantom_pit_cells=0, occupied_cells=0, phantom_obstacle_cells=0)
    x0, y0, res = (float(v) for v in frame)
    grid = build_nav_grid(sc, body_height=MapperConfig().obstacle_max_z)
    spec = grid.spec
    pits = _near(grid.hazard_kind == categories.PIT, int(np.ceil(pit_tolerance / spec.resolution)))
    obstacles = _near(grid.blocked | (grid.hazard_kind == categories.CLUTTER),
                      int(np.ceil(obstacle_tolerance / spec.resolution)))

    def phantoms(code: int, truth: np.ndarray) -> tuple[int, int]:
        rows, cols = np.nonzero(occ == code)
        if rows.size == 0:
            return 0, 0
        xy = np.stack([x0 + (cols + 0.5) * res, y0 + (rows + 0.5) * res], axis=-1)
        r, c = spec.world_to_cell(xy)
        inside = spec.in_bounds(r, c)
        hit = np.zeros(rows.size, bool)
        hit[inside] = truth[r[inside], c[inside]]
        return int(rows.size), int(np.count_nonzero(~hit))

    n_pit, ph_pit = phantoms(NEGATIVE, pits)
    n_occ, ph_occ = phantoms(OCCUPIED, obstacles)
    return MapErrors(pit_cells=n_pit, phantom_pit_cells=ph_pit, occupied_cells=n_occ, phantom_obstacle_cells=ph_occ)
