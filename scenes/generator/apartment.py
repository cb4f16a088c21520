"""Family: apartment."""

from __future__ import annotations

import math

import cv2
import numpy as np

from scenes import categories
from scenes.generator.checks import (FOOTPRINT_UNREACHABLE, ground_truth, in_doorway, reject, rooms_reachable, scenario,
                                     start_clear, view_open)
from scenes.generator.constants import START_TRIES
from scenes.generator.furnish import Furniture, furnish_room
from scenes.generator.geometry2d import q
from scenes.generator.layouts import make_layout
from scenes.generator.recipes import GROUP_MAIN, GROUPS, LANDMARKS, RECIPES, TARGET_GROUPS, say
from scenes.ground_truth import GroundTruth
from scenes.mesh import SceneRaycaster, scenario_mesh
from scenes.scenario import Pose2, Room, Scenario


def _choose_target(rng, rooms: list[Room]) -> tuple[str, Room, str]:
    by_type = {}
    for r in rooms:
        by_type.setdefault(r.type, []).append(r)
    options = [g for g in categories.goal_names() if any(t in by_type for t, _ in TARGET_GROUPS.get(g, []))]
    target = str(rng.choice(options))
    cands = [(r, grp) for t, grp in TARGET_GROUPS[target] for r in by_type.get(t, [])]
    room, grp = cands[int(rng.integers(len(cands)))]
    return target, room, grp


def _open_yaw(gt: GroundTruth, furn: Furniture, xy, rng) -> float:
    """A start yaw that looks into open space: the free distance along the heading (to a wall or
    any footprint, whatever its height) is at least 80 % of the best of 24 headings."""
    spec = gt.grid.spec
    occ = gt.grid.blocked.astype(np.uint8) | (~gt.grid.floor).astype(np.uint8)
    for poly in furn.polys:
        pts = (np.asarray(poly) - np.asarray(spec.origin)) / spec.resolution - 0.5
        cv2.fillConvexPoly(occ, np.round(pts * 16).astype(np.int32).reshape(-1, 1, 2), 1, shift=4)
    angles = np.radians(np.arange(0, 360, 15.0))
    steps = np.arange(0.0, 12.0, spec.resolution)
    px = xy[0] + np.cos(angles)[:, None] * steps
    py = xy[1] + np.sin(angles)[:, None] * steps
    row, col = spec.world_to_cell(np.stack([px, py], -1))
    inside = spec.in_bounds(row, col)
    hit = ~inside
    hit[inside] = occ[row[inside], col[inside]] > 0
    free = np.where(hit.any(axis=1), steps[np.argmax(hit, axis=1)], steps[-1])
    good = np.flatnonzero(free >= 0.8 * free.max())
    return float(np.degrees(angles[int(rng.choice(good))]) + rng.uniform(-7, 7))


def instruction(rng, target: str, sc_objects, t_idx: int, room: Room | None, landmark_idx=None) -> str:
    t = say(target)
    r = rng.random()
    if landmark_idx is None:
        tx, ty = sc_objects[t_idx].center
        best = None
        for k, o in enumerate(sc_objects):
            if k == t_idx or o.category == target or o.category not in LANDMARKS:
                continue
            d = math.hypot(o.center[0] - tx, o.center[1] - ty)
            if d < 2.0 and (best is None or d < best[0]):
                best = (d, k)
        landmark_idx = None if best is None else best[1]
    if landmark_idx is not None and r < 0.35:
        return f"find the {t} near the {say(sc_objects[landmark_idx].category)}"
    if room is not None and r < 0.65:
        return f"find the {t} in the {say(room.type)}"
    return f"find the {t}"


def room_of(rooms: list[Room], xy) -> Room | None:
    for r in rooms:
        if r.min[0] <= xy[0] <= r.max[0] and r.min[1] <= xy[1] <= r.max[1]:
            return r
    return None


def gen_apartment(rng, name: str) -> Scenario | None:
    layout = make_layout(rng, int(rng.integers(2, 6)), (6.0, 14.0), (10.0, 22.0))
    if layout is None:
        return None
    target, t_room, t_group = _choose_target(rng, layout.rooms)
    furn = Furniture(layout)
    for room in layout.rooms:
        skip = set()
        if room is t_room:
            group = GROUPS[t_group](rng)
            got = furn.place(rng, group, room)
            if got is None:
                return None
            skip = {t_group} | {g for g, _ in RECIPES[room.type] if GROUP_MAIN[g] == GROUP_MAIN[t_group]}
        if not furnish_room(rng, furn, room, exclude=set(), skip_groups=skip):
            return None
    t_idx = [k for k, o in enumerate(furn.objects) if o.category == target]
    if not t_idx:
        return None
    sc = scenario(name, target, layout, furn.objects)
    gt = ground_truth(sc)
    if not np.isfinite(gt.dist_to_success).any() or not rooms_reachable(gt, layout.rooms):
        return reject(FOOTPRINT_UNREACHABLE)
    # Start: a reachable navigable cell outside the success region (with margin), in a room that
    # is, more often than not, not the target's.
    centers = gt.grid.spec.cell_centers()
    cand = gt.grid.navigable & np.isfinite(gt.dist_to_success) & (gt.dist_to_success > 1.5)
    rooms = [r for r in layout.rooms if r is not t_room] if rng.random() < 0.7 else list(layout.rooms)
    room = rooms[int(rng.integers(len(rooms)))]
    inside = ((centers[..., 0] > room.min[0]) & (centers[..., 0] < room.max[0])
              & (centers[..., 1] > room.min[1]) & (centers[..., 1] < room.max[1]))
    cells = np.flatnonzero((cand & inside).ravel())
    if len(cells) == 0:
        cells = np.flatnonzero(cand.ravel())
        if len(cells) == 0:
            return None
    rc = SceneRaycaster(scenario_mesh(sc))
    for k in rng.choice(cells, size=min(START_TRIES, len(cells)), replace=False):
        p = centers.reshape(-1, 2)[k]
        xy = [q(p[0]), q(p[1])]
        if not start_clear(xy, furn) or in_doorway(xy, layout) or not gt.grid.is_navigable(np.array(xy)):
            continue
        yaw = q((_open_yaw(gt, furn, xy, rng) + 180.0) % 360.0 - 180.0, 1.0)
        start = Pose2(xy=xy, yaw_deg=yaw)
        if view_open(rc, start):
            sc.start = start
            break
    else:
        return None
    if not gt.solvable():
        return reject(FOOTPRINT_UNREACHABLE)
    k = t_idx[int(rng.integers(len(t_idx)))]
    sc.instruction = instruction(rng, target, sc.objects, k, room_of(layout.rooms, sc.objects[k].center))
    return sc
