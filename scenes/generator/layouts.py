"""Layout: a BSP split of a rectangle into rooms, a door in every split wall."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from scenes.generator.constants import (DOOR_CLEAR_WIDTH, DOOR_JAMB_MIN, DOOR_ZONE_DEPTH, MIN_ROOM_SIDE, WALL_HEIGHT,
                                        WALL_THICKNESS)
from scenes.generator.geometry2d import q, rect_pts
from scenes.scenario import Room, Wall


@dataclasses.dataclass
class Layout:
    size: tuple[float, float]
    rooms: list[Room]
    walls: list[Wall]
    doors: list[tuple[float, float, float, str]]  # centre x, y, clear width, axis of the wall ("x"|"y")
    door_zones: list[list[tuple[float, float]]]  # furniture-free rectangles in front of doors

    def interior(self, room: Room) -> tuple[float, float, float, float]:
        h = WALL_THICKNESS / 2
        return room.min[0] + h, room.min[1] + h, room.max[0] - h, room.max[1] - h


def _wall(p0, p1) -> Wall:
    return Wall(start=list(p0), end=list(p1), height=WALL_HEIGHT, thickness=WALL_THICKNESS)


def _room_types(n: int, rng, single=("living_room", "office", "bedroom")) -> list[str]:
    """Types for rooms sorted by decreasing area: living room largest, bathroom smallest."""
    if n == 1:
        return [str(rng.choice(list(single)))]
    if n == 2:
        return ["living_room", str(rng.choice(["bedroom", "kitchen", "office"]))]
    middle = ["bedroom"] + [str(x) for x in rng.permutation(["kitchen", "office", "bedroom"])][:n - 3]
    return ["living_room"] + middle + ["bathroom"]


def make_layout(rng, n_rooms: int, side_range, room_area,
                 single_types=("living_room", "office", "bedroom")) -> Layout | None:
    area = float(rng.uniform(*room_area, n_rooms).sum())
    aspect = rng.uniform(0.7, 1.45)
    W = q(np.clip(math.sqrt(area * aspect), *side_range), 0.1)
    H = q(np.clip(area / W, *side_range), 0.1)
    leaves = [(0.0, 0.0, W, H)]
    lines = []  # (axis, c, a0, a1): axis "x" = the line x = c from y = a0 to a1
    while len(leaves) < n_rooms:
        cands = [i for i, (x0, y0, x1, y1) in enumerate(leaves)
                 if max(x1 - x0, y1 - y0) >= 2 * MIN_ROOM_SIDE]
        if not cands:
            return None
        areas = np.array([(leaves[i][2] - leaves[i][0]) * (leaves[i][3] - leaves[i][1]) for i in cands])
        i = cands[int(rng.choice(len(cands), p=areas / areas.sum()))]
        x0, y0, x1, y1 = leaves.pop(i)
        w, h = x1 - x0, y1 - y0
        can_x, can_y = w >= 2 * MIN_ROOM_SIDE, h >= 2 * MIN_ROOM_SIDE
        split_x = can_x and (not can_y or w > 1.15 * h or (h <= 1.15 * w and rng.random() < 0.5))
        lo, hi = (x0, x1) if split_x else (y0, y1)
        c = lo + (hi - lo) * rng.uniform(0.35, 0.65)
        c = q(np.clip(c, lo + MIN_ROOM_SIDE, hi - MIN_ROOM_SIDE), 0.05)
        if split_x:
            leaves += [(x0, y0, c, y1), (c, y0, x1, y1)]
            lines.append(("x", c, y0, y1))
        else:
            leaves += [(x0, y0, x1, c), (x0, c, x1, y1)]
            lines.append(("y", c, x0, x1))
    walls = [_wall([0.0, 0.0], [W, 0.0]), _wall([W, 0.0], [W, H]), _wall([W, H], [0.0, H]),
             _wall([0.0, H], [0.0, 0.0])]
    doors, zones = [], []
    half_t = WALL_THICKNESS / 2
    for axis, c, a0, a1 in lines:
        junctions = [a0, a1]
        for ax2, c2, b0, b1 in lines:
            if ax2 != axis and a0 < c2 < a1 and (abs(b0 - c) < 1e-6 or abs(b1 - c) < 1e-6):
                junctions.append(c2)
        clear = q(rng.uniform(*DOOR_CLEAR_WIDTH), 0.05)
        keep_off = half_t + DOOR_JAMB_MIN + clear / 2
        grid = np.arange(a0, a1 + 1e-9, 0.05)
        ok = np.ones(len(grid), bool)
        for j in junctions:
            ok &= np.abs(grid - j) >= keep_off
        if not ok.any():
            return None
        s = q(grid[int(rng.choice(np.flatnonzero(ok)))], 0.05)
        g0, g1 = s - clear / 2 - half_t, s + clear / 2 + half_t  # wall segment end points
        for e0, e1 in ((a0, g0), (g1, a1)):
            e0, e1 = q(e0), q(e1)
            if axis == "x":
                walls.append(_wall([c, e0], [c, e1]))
            else:
                walls.append(_wall([e0, c], [e1, c]))
        if axis == "x":
            doors.append((c, s, clear, "x"))
            zones.append(rect_pts(c - DOOR_ZONE_DEPTH, s - clear / 2, c + DOOR_ZONE_DEPTH, s + clear / 2))
        else:
            doors.append((s, c, clear, "y"))
            zones.append(rect_pts(s - clear / 2, c - DOOR_ZONE_DEPTH, s + clear / 2, c + DOOR_ZONE_DEPTH))
    order = sorted(range(len(leaves)), key=lambda k: (-(leaves[k][2] - leaves[k][0]) * (leaves[k][3] - leaves[k][1]),
                                                      leaves[k][0], leaves[k][1]))
    types = _room_types(n_rooms, rng, single_types)
    rooms, counts = [], {}
    for t, k in zip(types, order):
        counts[t] = counts.get(t, 0) + 1
        x0, y0, x1, y1 = leaves[k]
        rooms.append(Room(name=t if counts[t] == 1 else f"{t}_{counts[t]}", type=t,
                          min=[q(x0), q(y0)], max=[q(x1), q(y1)]))
    return Layout(size=(W, H), rooms=rooms, walls=walls, doors=doors, door_zones=zones)
