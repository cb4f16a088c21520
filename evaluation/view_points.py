"""Can the target be seen, and stopped at, from where the robot can go? A per-episode diagnostic.

The benchmark's success rule (SCENARIO_FORMAT: STOP within ``success_distance`` of a target's
footprint, Euclidean) admits cells on the far side of a wall or a divider, and the navigator's
STOP rule (systems/decision/waypoint_selector.py) needs observed target points within
``stop_distance`` (0.95 m). An episode whose target is seen from the reachable floor only from
afar, through a gap, on its far face, has no cell where that rule can fire: it is solvable only
by a STOP without evidence. Issue 14's `no_stop_near_target` class of the occlusion family holds
such episodes. This module measures, per episode (changing no scenario, no success rule and no
result):

* ``view_points``: navigable cells of the success region, in the start's connected component of
  the ground-truth grid, from which the Go2's head camera (models/go2/go2.yaml), turned towards the
  target's nearest instance, sees at least ``min_fraction`` of the target's surface samples (Habitat's
  ObjectNav view points, at our success distance);
* ``visible_fraction``: the fraction of the target's surface samples seen from *some* reachable
  cell within the camera's depth range (the cells every ``view_stride`` cells, camera turned to
  the target);
* ``stop_gap_m``: the smallest horizontal distance from a reachable cell to a visible sample: the
  closest the robot can stand to target evidence it can collect (inf if it can see none).
  ``stoppable`` is ``stop_gap_m <= stop_distance``.

A sample counts as seen when the first ray hit is the target's category within
scenes.generator.constants.VIS_TOL. The thresholds were fixed before any episode was counted:
view points need 2 % of the samples (4x the generator's "hidden" bound HIDDEN_MAX_FRACTION, 0.5 %,
at 320x240 tens of target pixels); ``stop_distance`` is the selector's default (0.95 m).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy import ndimage

from models.go2.params import load_go2_params
from scenes.generator.checks import camera_pose, seen
from scenes.generator.occlusion import _sample_triangles as sample_triangles
from scenes.grid import build_nav_grid, ground_truth_radius
from scenes.ground_truth import success_mask
from scenes.mesh import SceneRaycaster, scenario_mesh
from scenes.scenario import Pose2, Scenario

MIN_FRACTION = 0.02  # of the target's surface samples seen from a cell: a view point
SAMPLES = 600  # surface samples of the target(s)
CELL_STRIDE = 1  # every success cell (a stride of 2 missed the one viewable sliver of occlusion 5401)
VIEW_STRIDE = 4  # cells between viewing positions for visible_fraction / stop_gap_m (0.2 m)
STOP_DISTANCE = 0.95  # m, SelectorParams.stop_distance


@dataclasses.dataclass(frozen=True, kw_only=True)
class ViewPoints:
    success_cells: int  # reachable navigable success cells examined (after the stride)
    view_points: int  # of those, cells from which the target is seen
    best_fraction: float  # the largest fraction of target samples seen from one of them
    visible_fraction: float = 0.0  # of the target's samples, seen from some reachable cell
    stop_gap_m: float = math.inf  # nearest reachable cell to a visible sample (horizontal)
    stop_distance: float = STOP_DISTANCE

    @property
    def viewable(self) -> bool:
        return self.view_points > 0

    @property
    def stoppable(self) -> bool:
        return self.stop_gap_m <= self.stop_distance

    def as_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["stop_gap_m"] = None if not math.isfinite(self.stop_gap_m) else round(self.stop_gap_m, 3)
        d.update(viewable=self.viewable, stoppable=self.stoppable)
        return d


def _target_samples(mesh, category_id: int, n: int) -> np.ndarray:
    """``n`` area-weighted samples on the target category's triangles (the generator's sampler,
    seeded: the same points every call)."""
    mask = mesh.category_ids == category_id
    if not mask.any():
        return np.zeros((0, 3))
    return sample_triangles(mesh, mask, n, np.random.default_rng(0))


def _camera_at(xy, towards) -> np.ndarray:
    yaw = math.degrees(math.atan2(towards[1] - xy[1], towards[0] - xy[0]))
    return camera_pose(Pose2(xy=[float(xy[0]), float(xy[1])], yaw_deg=yaw))


def success_view_points(sc: Scenario, *, min_fraction: float = MIN_FRACTION, samples: int = SAMPLES,
                        stride: int = CELL_STRIDE, view_stride: int = VIEW_STRIDE,
                        stop_distance: float = STOP_DISTANCE) -> ViewPoints:
    """The :class:`ViewPoints` of ``sc`` (its start, target category and success region), on the
    ground-truth grid the evaluation uses (scenes.grid.ground_truth_radius)."""
    grid = build_nav_grid(sc, robot_radius=ground_truth_radius())
    lab, _ = ndimage.label(grid.navigable, structure=np.ones((3, 3), bool))
    r, c = grid.spec.world_to_cell(np.asarray(sc.start.xy, float))
    start_label = lab[r, c] if 0 <= r < lab.shape[0] and 0 <= c < lab.shape[1] else 0
    if start_label == 0:  # the start cell itself is not navigable: its nearest navigable component
        rr, cc = np.nonzero(lab)
        if len(rr) == 0:
            return ViewPoints(success_cells=0, view_points=0, best_fraction=0.0, stop_distance=stop_distance)
        k = int(np.argmin((rr - r) ** 2 + (cc - c) ** 2))
        start_label = lab[rr[k], cc[k]]
    reach = lab == start_label
    centers = grid.spec.cell_centers()
    mesh = scenario_mesh(sc)
    cat = sc.target_category.id
    pts = _target_samples(mesh, cat, samples)
    keep = np.zeros_like(reach)
    keep[::stride, ::stride] = True
    rr, cc = np.nonzero(success_mask(sc, grid) & reach & keep)
    if len(pts) == 0:
        return ViewPoints(success_cells=len(rr), view_points=0, best_fraction=0.0, stop_distance=stop_distance)
    rc = SceneRaycaster(mesh)
    centres = np.array([o.center[:2] for o in sc.target_objects()], float).reshape(-1, 2)

    def aim(p):  # the camera turns to the nearest instance (a mean of several may be between them)
        return centres[int(np.argmin(np.hypot(*(centres - p).T)))]

    on_target = lambda h: h.category_id == cat  # noqa: E731
    n_view, best = 0, 0.0
    for p in centers[rr, cc]:
        frac = float(seen(rc, _camera_at(p, aim(p)), pts, on_target).mean())
        best = max(best, frac)
        n_view += int(frac >= min_fraction)
    # Everything the robot could see of the target from the reachable floor, within depth range.
    depth_max = load_go2_params().camera.depth_max
    vkeep = np.zeros_like(reach)
    vkeep[::view_stride, ::view_stride] = True
    vr, vc = np.nonzero(reach & vkeep)
    vxy = centers[vr, vc]
    near = np.min(np.hypot(vxy[:, None, 0] - pts[None, :, 0], vxy[:, None, 1] - pts[None, :, 1]), axis=1) <= depth_max
    vis = np.zeros(len(pts), bool)
    for p in vxy[near]:
        vis |= seen(rc, _camera_at(p, aim(p)), pts, on_target)
    gap = math.inf
    if vis.any():
        rxy = centers[reach]
        s = pts[vis][:, :2]
        for k in range(0, len(s), 64):  # bounded (cells x 64) temporaries
            d = np.hypot(rxy[:, None, 0] - s[None, k:k + 64, 0], rxy[:, None, 1] - s[None, k:k + 64, 1])
            gap = min(gap, float(d.min()))
    return ViewPoints(success_cells=len(rr), view_points=n_view, best_fraction=best,
                      visible_fraction=float(vis.mean()), stop_gap_m=gap, stop_distance=stop_distance)
