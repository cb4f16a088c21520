"""Frontiers: connected groups of FREE cells bordering UNKNOWN cells of an ``OccupancyMap``."""

import dataclasses

import numpy as np
from scipy import ndimage

from systems.nputil import has_4_neighbour
from systems.types import FREE, UNKNOWN, OccupancyMap


@dataclasses.dataclass(kw_only=True)
class Frontier:
    """A connected group of FREE cells bordering UNKNOWN cells."""

    frontier_id: int = 0
    size: int = 0  # cells
    centroid_xy: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(2))  # world xy of the mean cell centre
    anchor_xy: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(2))  # world xy of the member cell nearest the centroid
    cells: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 2), np.int64))  # (size, 2) (row, col)


def extract_frontiers(occ: OccupancyMap, min_cells: int = 5, bbox: tuple = ()) -> list[Frontier]:
    """FREE cells with an UNKNOWN 4-neighbour, grouped 8-connected; groups < min_cells dropped.

    ``bbox`` (row0, row1, col0, col1) restricts the search (the explored extent); cells outside
    the grid are not unknown (the grid edge is no frontier). Sorted by size, largest first.
    """
    cells = np.asarray(occ.cells)
    if cells.size == 0:
        return []
    r0, c0 = 0, 0
    if bbox:
        r0, r1, c0, c1 = bbox
        r0, c0 = max(0, r0 - 1), max(0, c0 - 1)
        cells = cells[r0:min(cells.shape[0], r1 + 2), c0:min(cells.shape[1], c1 + 2)]
    front = (cells == FREE) & has_4_neighbour(cells == UNKNOWN)
    if not front.any():
        return []
    lab, n = ndimage.label(front, structure=np.ones((3, 3), bool))
    rr, cc = np.nonzero(lab)
    ll = lab[rr, cc]
    size = np.bincount(ll, minlength=n + 1)
    out = []
    order = np.argsort(ll, kind="stable")
    rr, cc, ll = rr[order], cc[order], ll[order]
    starts = np.searchsorted(ll, np.arange(1, n + 2))
    for k in np.argsort(-size[1:], kind="stable") + 1:
        if size[k] < min_cells:
            continue
        sl = slice(starts[k - 1], starts[k])
        rows = rr[sl] + r0
        cols = cc[sl] + c0
        world = occ.cell_to_world(rows, cols)
        centroid = world.mean(0)
        anchor = world[np.argmin(np.sum((world - centroid) ** 2, 1))]
        out.append(Frontier(frontier_id=len(out), size=int(size[k]), centroid_xy=centroid, anchor_xy=anchor,
                            cells=np.stack([rows, cols], 1)))
    return out
