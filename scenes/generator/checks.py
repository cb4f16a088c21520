"""Scene checks shared by the families: ground truth, reachability, camera and visibility."""

from __future__ import annotations

import collections
import contextvars
import dataclasses
import functools
import math

import numpy as np

from models.go2.params import load_go2_params
from scenes.generator.constants import ROBOT_RADIUS, VIEW_NEAR_DEPTH, VIEW_NEAR_MAX_FRACTION, VIS_TOL
from scenes.generator.furnish import Furniture
from scenes.generator.geometry2d import aabb, point_rect_distance
from scenes.generator.layouts import Layout
from scenes.geometry import pose_xyz_yaw
from scenes.grid import build_nav_grid
from scenes.ground_truth import GroundTruth
from scenes.mesh import SceneRaycaster
from scenes.scenario import Pose2, Rect, Room, Scenario


@functools.lru_cache(maxsize=1)
def _camera():
    cam = load_go2_params().camera
    return cam, cam.X_BC(), cam.intrinsics()


def camera_pose(start: Pose2) -> np.ndarray:
    """X_WC of the Go2 head camera for a start pose (base on the floor, mount from go2.yaml)."""
    _, X_BC, _ = _camera()
    return pose_xyz_yaw(start.xy[0], start.xy[1], 0.0, math.radians(start.yaw_deg)) @ X_BC


def scenario(name, target, layout: Layout, objects, hazards=(), start=None, instruction=None) -> Scenario:
    W, H = layout.size
    return Scenario(name=name, target=target, instruction=instruction,
                    start=start or Pose2(xy=[W / 2, H / 2], yaw_deg=0.0),
                    floor=Rect(min=[0.0, 0.0], max=[W, H]),
                    rooms=[dataclasses.replace(r) for r in layout.rooms],
                    walls=[dataclasses.replace(w) for w in layout.walls],
                    objects=list(objects), hazards=list(hazards))


# Rejection counts of the generate() call in progress (reason -> attempts rejected for it).
_REJECTS: contextvars.ContextVar[collections.Counter | None] = contextvars.ContextVar("rejects", default=None)

# The reason a candidate scene is rejected when its success region, a room or the start's way to the
# target is unreachable at the robot's footprint (ROBOT_RADIUS): the count issue 13 asks for.
FOOTPRINT_UNREACHABLE = "footprint_unreachable"


def reject(reason: str) -> None:
    """Counts one rejected attempt for ``reason`` (in the generate() call in progress); returns
    None, so a family writes ``return reject(...)``."""
    counts = _REJECTS.get()
    if counts is not None:
        counts[reason] += 1
    return None


def ground_truth(sc: Scenario) -> GroundTruth:
    return GroundTruth.build(sc, build_nav_grid(sc, robot_radius=ROBOT_RADIUS))


def rooms_reachable(gt: GroundTruth, rooms: list[Room]) -> bool:
    """Every room has navigable cells, at least half of them reachable from the success region."""
    centers = gt.grid.spec.cell_centers()
    reach = np.isfinite(gt.dist_to_success)
    for r in rooms:
        inside = ((centers[..., 0] > r.min[0]) & (centers[..., 0] < r.max[0])
                  & (centers[..., 1] > r.min[1]) & (centers[..., 1] < r.max[1]))
        nav = gt.grid.navigable & inside
        n = int(nav.sum())
        if n == 0 or int((nav & reach).sum()) < 0.5 * n:
            return False
    return True


def start_clear(xy, furn: Furniture) -> bool:
    """The robot's disc at the start touches no footprint, whatever its height."""
    return all(point_rect_distance(xy, q) >= ROBOT_RADIUS for q in furn.polys)


def in_doorway(xy, layout: Layout) -> bool:
    for z in layout.door_zones:
        x0, y0, x1, y1 = aabb(z)
        if x0 <= xy[0] <= x1 and y0 <= xy[1] <= y1:
            return True
    return False


def view_open(rc: SceneRaycaster, start: Pose2) -> bool:
    """The start camera is not staring into something close: at most VIEW_NEAR_MAX_FRACTION of a
    coarse depth image is nearer than VIEW_NEAR_DEPTH."""
    cam, _, _ = _camera()
    w, h = 64, 48
    depth = rc.render(cam.intrinsics(w, h), camera_pose(start), w, h)[0]
    return float(((depth > 0) & (depth < VIEW_NEAR_DEPTH)).mean()) <= VIEW_NEAR_MAX_FRACTION


def seen(rc: SceneRaycaster, X_WC: np.ndarray, pts: np.ndarray, accept=None) -> np.ndarray:
    """Per sample: inside the camera frustum and the first hit along the ray is the sample
    itself (within VIS_TOL; ``accept(hits)`` may further require the hit's label)."""
    cam, _, K = _camera()
    p = X_WC[:3, 3]
    d = pts - p
    pc = d @ X_WC[:3, :3]
    z = pc[:, 2]
    ok = z > 1e-6
    zs = np.where(ok, z, 1.0)
    u = K[0, 0] * pc[:, 0] / zs + K[0, 2]
    v = K[1, 1] * pc[:, 1] / zs + K[1, 2]
    ok &= (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
    out = np.zeros(len(pts), bool)
    sel = np.flatnonzero(ok)
    if len(sel) == 0:
        return out
    dist = np.linalg.norm(d[sel], axis=1)
    hits = rc.cast(np.broadcast_to(p, (len(sel), 3)), d[sel] / dist[:, None])
    vis = hits.t_hit >= dist - VIS_TOL
    if accept is not None:
        vis &= accept(hits)
    out[sel] = vis
    return out
