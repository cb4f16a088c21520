"""Procedural scene generator: deterministic by (family, seed), writes scenario files.

Families (:data:`FAMILIES`):

- ``apartment``: 2-5 typed rooms from a BSP split of a rectangle (6-14 m per side), closed outer
  walls, one door (a >= 1.0 m clear gap) in every split wall, furniture of plausible sizes chosen
  by room type, placed with its back to a wall or in the open, no overlaps, doorways clear; one
  goal category is the target; the start pose is on the ground-truth grid, navigable and looks
  into open space.
- ``occlusion``: 1-3 rooms furnished the same way, plus an occluder set-up hiding the single
  target instance from the start camera (behind a free-standing sofa, divider, shelf, cabinet or
  desk, sometimes with a plant beside it; in the gap behind a sofa pulled from the wall; in a
  corner nook closed by a divider; next to a cabinet / shelf / desk seen along the wall): at most :data:`HIDDEN_MAX_FRACTION` of the target's surface samples are visible
  (ray cast with :class:`scenes.mesh.SceneRaycaster` from the Go2 head camera), while with the
  furniture removed at least :data:`EXPOSED_MIN_FRACTION` would be visible (so "hidden" means
  occluded by furniture, not out of view or behind a wall). The target is 2-6 m geodesic away.
- ``unknown_risk``: an occlusion scene plus a hazard (pit or clutter) that is hidden from the
  start camera behind furniture and lies within 1.5 m of every hazard-free shortest path.

Every scene is solvable on the ground-truth grid. Rejection sampling uses one
``numpy.random.Generator`` seeded from ``[family_index, seed]``; retries draw from the same
stream, so a (family, seed) pair always yields the same scenario.

All placement rules live in this module and nowhere else: the navigator must never import it
(evaluation scripts call :func:`generate` and read the resulting scenario files only).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time

import cv2
import numpy as np
from scipy import ndimage

from evaluation.metrics import GroundTruth, geodesic_field
from scenes import categories
from scenes.geometry import PIT_DEPTH, pose_xyz_yaw
from scenes.grid import build_nav_grid
from scenes.mesh import SceneRaycaster, scenario_mesh
from scenes.scenario import (CLUTTER_HEIGHT, Hazard, Object, Pose2, Rect, Room, Scenario, Wall,
                             dump_scenario, parse_scenario)
from models.go2.params import load_go2_params

FAMILIES = ("apartment", "occlusion", "unknown_risk")

# ---- structure ------------------------------------------------------------------------------
WALL_THICKNESS = 0.1  # m (SCENARIO_FORMAT.md default)
WALL_HEIGHT = 2.5  # m
MIN_ROOM_SIDE = 2.6  # m, wall centre line to wall centre line
DOOR_CLEAR_WIDTH = (1.0, 1.2)  # m between the wall faces of a door gap
DOOR_JAMB_MIN = 0.3  # m of wall between a door opening and a corner / T-junction face
DOOR_ZONE_DEPTH = 0.9  # m on each side of a door kept free of furniture
ROBOT_RADIUS = 0.35  # m, the ground-truth grid's inflation (DESIGN.md section 5)

# ---- furniture ------------------------------------------------------------------------------
WALL_GAP = 0.02  # m between a piece of furniture's back and the wall face
OBJECT_MARGIN = 0.03  # m, minimum gap between two footprints that do not stack
OPEN_CLEARANCE = 0.6  # m from the walls for furniture placed in the open
PLACE_TRIES = 25  # placement tries per furniture group

# ---- visibility and the occlusion families -------------------------------------------------
HIDDEN_MAX_FRACTION = 0.005  # generator's bound; the acceptance bound is 1 %, half leaves noise room
EXPOSED_MIN_FRACTION = 0.10  # visible fraction with all furniture removed (occluded, not out of view)
VIS_SAMPLES = 1500  # surface samples per visibility test
VIS_TOL = 0.02  # m, a sample is seen if the first hit is within this of it
OCC_GEODESIC_RANGE = (2.0, 6.0)  # m, start to the success region
HAZARD_CUT_RADIUS = 1.4  # m: every hazard-free shortest path passes this close to the hazard centre
START_TRIES = 40  # start poses tried per occluder set-up
START_OCCLUDER_MIN = 1.2  # m from the start to the occluder's footprint
VIEW_NEAR_DEPTH = 0.7  # m: the start view may not be mostly this close ...
VIEW_NEAR_MAX_FRACTION = 0.2  # ... at most this fraction of the start image
HAZARD_TRIES = 60
MAX_ATTEMPTS = 400


class GenerationError(RuntimeError):
    """No scene satisfying the family's constraints was found within MAX_ATTEMPTS."""


# ============================================================================================
# Catalog: item kind -> (category, length range, width range (None = square), height range).
# size = [length along the object's x, width along y, height]; see scenes/geometry.py.

_ITEMS = {
    "sofa": ("sofa", (1.8, 2.2), (0.85, 0.95), (0.75, 0.90)),
    "armchair": ("sofa", (0.8, 1.0), (0.8, 0.9), (0.75, 0.90)),
    "bed": ("bed", (1.9, 2.1), (1.4, 1.8), (0.50, 0.65)),
    "single_bed": ("bed", (1.9, 2.0), (0.9, 1.0), (0.50, 0.60)),
    "dining_table": ("table", (1.1, 1.6), (0.7, 0.9), (0.72, 0.78)),
    "coffee_table": ("table", (0.9, 1.2), (0.5, 0.6), (0.40, 0.48)),
    "chair": ("chair", (0.45, 0.55), (0.45, 0.55), (0.85, 0.95)),
    "toilet": ("toilet", (0.65, 0.75), (0.38, 0.45), (0.75, 0.85)),
    "tv": ("tv_monitor", (0.9, 1.2), (0.22, 0.30), (0.60, 0.80)),  # stands on a TV cabinet
    "floor_tv": ("tv_monitor", (0.9, 1.2), (0.30, 0.40), (1.00, 1.25)),  # own stand on the floor
    "monitor": ("tv_monitor", (0.5, 0.7), (0.18, 0.22), (0.40, 0.50)),  # stands on a desk
    "plant": ("plant", (0.35, 0.50), None, (0.80, 1.30)),
    "big_plant": ("plant", (0.50, 0.60), None, (1.10, 1.40)),
    "shelf": ("shelf", (0.8, 1.2), (0.30, 0.40), (1.60, 2.00)),
    "cabinet": ("cabinet", (0.8, 1.2), (0.45, 0.60), (0.80, 1.20)),
    "small_cabinet": ("cabinet", (0.5, 0.7), (0.35, 0.45), (0.70, 0.90)),
    "tv_stand": ("cabinet", (1.2, 1.6), (0.40, 0.50), (0.45, 0.55)),
    "wardrobe": ("wardrobe", (1.0, 1.8), (0.55, 0.65), (1.90, 2.20)),
    "desk": ("desk", (1.1, 1.5), (0.60, 0.75), (0.72, 0.76)),
    "vanity": ("sink", (0.6, 0.9), (0.45, 0.55), (0.80, 0.90)),
    "kitchen_sink": ("sink", (0.8, 1.0), (0.60, 0.65), (0.88, 0.92)),
    "counter": ("counter", (1.4, 2.6), (0.60, 0.65), (0.88, 0.92)),
    "refrigerator": ("refrigerator", (0.7, 0.9), (0.65, 0.75), (1.70, 1.90)),
    "bathtub": ("bathtub", (1.5, 1.8), (0.70, 0.80), (0.50, 0.60)),
    "nightstand": ("nightstand", (0.40, 0.50), (0.35, 0.45), (0.50, 0.60)),
    "trash_can": ("trash_can", (0.25, 0.35), None, (0.40, 0.60)),
    "backpack": ("backpack", (0.30, 0.40), (0.20, 0.30), (0.40, 0.50)),
    "cat": ("cat", (0.40, 0.50), (0.18, 0.22), (0.25, 0.32)),
    "divider": ("divider", (1.3, 2.0), (0.05, 0.08), (1.50, 1.80)),
}
# Categories whose "back" (the side that goes against a wall) is -x rather than -y
# (scenes/geometry.py: the bed's headboard and the toilet's tank are at -x).
_BACK_X = {"bed", "toilet"}
# Small items that may take any yaw and stand close to walls in the open.
_SMALL = {"cat", "backpack", "trash_can", "plant", "big_plant", "chair"}


def _sample_size(rng, kind) -> tuple[float, float, float]:
    _, lr, wr, hr = _ITEMS[kind]
    length = _q(rng.uniform(*lr))
    width = length if wr is None else _q(rng.uniform(*wr))
    return length, width, _q(rng.uniform(*hr))


def _q(x: float, step: float = 0.01) -> float:
    """Rounds to a step (cm by default) and normalises -0.0, so files read cleanly."""
    return round(round(float(x) / step) * step, 4) + 0.0


def _cat(kind: str) -> str:
    return _ITEMS[kind][0]


# ============================================================================================
# Furniture groups, built in a group frame: u along the wall (or the group's x axis), v away
# from the wall (the group's y axis); facing 90 = the front looks towards +v (into the room).

@dataclasses.dataclass
class _Part:
    kind: str
    size: tuple[float, float, float]
    u: float
    v: float
    facing: float  # degrees in the group frame
    on: int | None = None  # index of the part (within the group) this one stands on
    role: str = ""  # "target" | "occluder" | ""


@dataclasses.dataclass
class _Group:
    parts: list[_Part]
    mode: str  # "wall" (backs to a wall) | "open"
    corner: bool = False  # wall groups: prefer a room corner
    free_yaw: bool = False  # open groups: any rotation (else multiples of 90 deg)
    clearance: float = OPEN_CLEARANCE  # open groups: distance of every part from the walls


def _rel_yaw(kind: str, facing: float) -> float:
    """Object yaw relative to the group frame for a given facing (degrees)."""
    return facing if _cat(kind) in _BACK_X else facing - 90.0


def _half_uv(part: _Part) -> tuple[float, float]:
    a = math.radians(_rel_yaw(part.kind, part.facing))
    c, s = abs(math.cos(a)), abs(math.sin(a))
    L, W = part.size[0] / 2, part.size[1] / 2
    return c * L + s * W, s * L + c * W


def _against_wall(kind, size, u=0.0, facing=90.0, role="") -> _Part:
    p = _Part(kind, size, u, 0.0, facing, role=role)
    p.v = WALL_GAP + _half_uv(p)[1]
    return p


def _single(kind):
    def build(rng):
        size = _sample_size(rng, kind)
        if kind in ("cat", "backpack"):
            if rng.random() < 0.5:
                return _Group([_Part(kind, size, 0, 0, rng.uniform(0, 360))], "open", free_yaw=True,
                              clearance=0.15)
            return _Group([_against_wall(kind, size, facing=float(rng.choice([0, 90, 180])))], "wall")
        if kind in ("chair", "armchair") and rng.random() < 0.5:
            return _Group([_Part(kind, size, 0, 0, 90)], "open", free_yaw=True, clearance=0.4)
        corner = kind in ("plant", "big_plant", "trash_can", "wardrobe", "refrigerator", "bathtub",
                          "shelf") and rng.random() < 0.6
        return _Group([_against_wall(kind, size)], "wall", corner=corner)
    return build


def _sofa_set(rng):
    sofa = _against_wall("sofa", _sample_size(rng, "sofa"))
    parts = [sofa]
    if rng.random() < 0.7:
        ct = _sample_size(rng, "coffee_table")
        parts.append(_Part("coffee_table", ct, _q(rng.uniform(-0.1, 0.1)),
                           WALL_GAP + sofa.size[1] + rng.uniform(0.4, 0.55) + ct[1] / 2, 90))
    return _Group(parts, "wall")


def _bed_set(rng):
    kind = "bed" if rng.random() < 0.8 else "single_bed"
    bed = _against_wall(kind, _sample_size(rng, kind))
    parts = [bed]
    half_u = _half_uv(bed)[0]
    for side in (-1, 1):
        if rng.random() < 0.75:
            ns = _sample_size(rng, "nightstand")
            parts.append(_against_wall("nightstand", ns, u=side * (half_u + 0.05 + ns[0] / 2)))
    return _Group(parts, "wall")


def _tv_set(rng):
    stand = _against_wall("tv_stand", _sample_size(rng, "tv_stand"))
    l, w, h = _sample_size(rng, "tv")
    tv = _Part("tv", (_q(min(l, stand.size[0] - 0.1)), _q(min(w, stand.size[1] - 0.05)), h), 0.0,
               stand.v, 90, on=0)
    return _Group([stand, tv], "wall")


def _desk_set(rng, monitor_p=0.6):
    desk = _against_wall("desk", _sample_size(rng, "desk"))
    parts = [desk]
    if rng.random() < 0.9:
        ch = _sample_size(rng, "chair")
        parts.append(_Part("chair", ch, _q(rng.uniform(-0.15, 0.15)),
                           WALL_GAP + desk.size[1] + 0.08 + ch[1] / 2, 270))
    if rng.random() < monitor_p:
        m = _sample_size(rng, "monitor")
        parts.append(_Part("monitor", m, _q(rng.uniform(-0.2, 0.2)), WALL_GAP + 0.05 + m[1] / 2,
                           90, on=0))
    return _Group(parts, "wall")


def _counter_run(rng):
    counter = _against_wall("counter", _sample_size(rng, "counter"))
    parts = [counter]
    if rng.random() < 0.8:
        sink = _sample_size(rng, "kitchen_sink")
        side = 1 if rng.random() < 0.5 else -1
        parts.append(_against_wall("kitchen_sink", sink, u=side * (counter.size[0] / 2 + 0.02 + sink[0] / 2)))
    return _Group(parts, "wall", corner=rng.random() < 0.5)


def _dining_set(rng):
    tl, tw, th = _sample_size(rng, "dining_table")
    parts = [_Part("dining_table", (tl, tw, th), 0.0, 0.0, 90)]
    per_side = 2 if tl >= 1.3 else 1
    for side in (-1, 1):
        for k in range(per_side):
            if rng.random() < 0.8:
                ch = _sample_size(rng, "chair")
                u = 0.0 if per_side == 1 else (k - 0.5) * tl / 2
                parts.append(_Part("chair", ch, u, side * (tw / 2 + 0.08 + ch[1] / 2),
                                   270 if side > 0 else 90))
    for side in (-1, 1):
        if rng.random() < 0.25:
            ch = _sample_size(rng, "chair")
            parts.append(_Part("chair", ch, side * (tl / 2 + 0.08 + ch[1] / 2), 0.0,
                               180 if side > 0 else 0))
    return _Group(parts, "open", clearance=0.5)


def _coffee_corner(rng):
    """An armchair with a side plant, against a wall."""
    ac = _against_wall("armchair", _sample_size(rng, "armchair"))
    parts = [ac]
    if rng.random() < 0.6:
        pl = _sample_size(rng, "plant")
        parts.append(_against_wall("plant", pl, u=ac.size[0] / 2 + 0.08 + pl[0] / 2))
    return _Group(parts, "wall")


_GROUPS = {
    "sofa_set": _sofa_set, "bed_set": _bed_set, "tv_set": _tv_set, "desk_set": _desk_set,
    "desk_monitor": functools.partial(_desk_set, monitor_p=1.0), "counter_run": _counter_run,
    "dining_set": _dining_set, "coffee_corner": _coffee_corner,
    **{k: _single(k) for k in ("shelf", "cabinet", "small_cabinet", "wardrobe", "plant", "trash_can",
                               "backpack", "cat", "chair", "toilet", "vanity", "bathtub",
                               "refrigerator", "floor_tv", "sofa", "armchair")},
}

# The category of each group's first (main) part.
_GROUP_MAIN = {"sofa_set": "sofa", "bed_set": "bed", "tv_set": "cabinet", "desk_set": "desk",
               "desk_monitor": "desk", "counter_run": "counter", "dining_set": "table",
               "coffee_corner": "sofa", **{k: _ITEMS[k][0] for k in _GROUPS if k in _ITEMS}}

# Room recipes: (group, probability), placed in order (large pieces first); probability 1 means
# mandatory (a bedroom without its bed is rejected).
_RECIPES = {
    "living_room": [("sofa_set", 1.0), ("tv_set", 0.8), ("shelf", 0.6), ("coffee_corner", 0.35),
                    ("plant", 0.7), ("plant", 0.3), ("chair", 0.3), ("trash_can", 0.3),
                    ("backpack", 0.25), ("cat", 0.3)],
    "bedroom": [("bed_set", 1.0), ("wardrobe", 0.8), ("desk_set", 0.35), ("plant", 0.4),
                ("trash_can", 0.3), ("backpack", 0.4), ("chair", 0.2), ("cat", 0.2)],
    "bathroom": [("toilet", 1.0), ("vanity", 1.0), ("bathtub", 0.7), ("trash_can", 0.6),
                 ("small_cabinet", 0.3), ("plant", 0.15)],
    "kitchen": [("counter_run", 1.0), ("refrigerator", 0.9), ("dining_set", 0.7), ("trash_can", 0.7),
                ("cabinet", 0.3), ("plant", 0.3), ("cat", 0.2)],
    "office": [("desk_set", 1.0), ("shelf", 0.8), ("cabinet", 0.5), ("plant", 0.5), ("trash_can", 0.6),
               ("backpack", 0.4), ("armchair", 0.2), ("chair", 0.3)],
}
# Apartment targets: goal category -> [(room type, group that provides it)].
_TARGET_GROUPS = {
    "chair": [(r, "chair") for r in ("living_room", "bedroom", "kitchen", "office")],
    "bed": [("bedroom", "bed_set")],
    "plant": [(r, "plant") for r in ("living_room", "bedroom", "kitchen", "office", "bathroom")],
    "toilet": [("bathroom", "toilet")],
    "tv_monitor": [("living_room", "tv_set"), ("office", "desk_monitor"), ("bedroom", "floor_tv")],
    "sofa": [("living_room", "sofa_set"), ("office", "sofa")],
    "cat": [(r, "cat") for r in ("living_room", "bedroom", "kitchen", "office")],
    "trash_can": [(r, "trash_can") for r in ("living_room", "bedroom", "kitchen", "office", "bathroom")],
    "backpack": [(r, "backpack") for r in ("living_room", "bedroom", "office")],
}
_LANDMARKS = {"sofa", "bed", "table", "desk", "cabinet", "shelf", "wardrobe", "counter", "refrigerator",
              "bathtub", "sink", "tv_monitor", "divider", "toilet", "nightstand", "plant"}
_SAY = {"tv_monitor": "tv", "trash_can": "trash can", "living_room": "living room"}


def _say(name: str) -> str:
    return _SAY.get(name, name.replace("_", " "))


# ============================================================================================
# Footprint geometry (pure Python: called tens of thousands of times per scene).

def _corners(cx, cy, l, w, yaw_deg):
    a = math.radians(yaw_deg)
    c, s = math.cos(a), math.sin(a)
    hx, hy = l / 2, w / 2
    return [(cx + c * x - s * y, cy + s * x + c * y) for x, y in ((-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy))]


def _aabb(pts):
    xs = [p[0] for p in pts]
    ys = [p[1] for p in pts]
    return min(xs), min(ys), max(xs), max(ys)


def _rect_pts(x0, y0, x1, y1):
    return [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]


def _polys_overlap(A, B, margin=0.0) -> bool:
    """Separating-axis test for two convex quadrilaterals, grown by margin."""
    for P in (A, B):
        for i in range(2):
            ex, ey = P[i + 1][0] - P[i][0], P[i + 1][1] - P[i][1]
            n = math.hypot(ex, ey)
            nx, ny = -ey / n, ex / n
            pa = [x * nx + y * ny for x, y in A]
            pb = [x * nx + y * ny for x, y in B]
            if max(pa) + margin <= min(pb) or max(pb) + margin <= min(pa):
                return False
    return True


def _point_rect_distance(p, pts) -> float:
    """Distance from a point to a convex quadrilateral (0 inside)."""
    (x0, y0), (x1, y1), _, (x3, y3) = pts
    ux, uy = x1 - x0, y1 - y0
    vx, vy = x3 - x0, y3 - y0
    lu, lv = math.hypot(ux, uy), math.hypot(vx, vy)
    dx, dy = p[0] - x0, p[1] - y0
    a = (dx * ux + dy * uy) / lu
    b = (dx * vx + dy * vy) / lv
    ea = max(0.0, -a, a - lu)
    eb = max(0.0, -b, b - lv)
    return math.hypot(ea, eb)


# ============================================================================================
# Layout: a BSP split of a rectangle into rooms, a door in every split wall.

@dataclasses.dataclass
class _Layout:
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


def _make_layout(rng, n_rooms: int, side_range, room_area,
                 single_types=("living_room", "office", "bedroom")) -> _Layout | None:
    area = float(rng.uniform(*room_area, n_rooms).sum())
    aspect = rng.uniform(0.7, 1.45)
    W = _q(np.clip(math.sqrt(area * aspect), *side_range), 0.1)
    H = _q(np.clip(area / W, *side_range), 0.1)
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
        c = _q(np.clip(c, lo + MIN_ROOM_SIDE, hi - MIN_ROOM_SIDE), 0.05)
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
        clear = _q(rng.uniform(*DOOR_CLEAR_WIDTH), 0.05)
        keep_off = half_t + DOOR_JAMB_MIN + clear / 2
        grid = np.arange(a0, a1 + 1e-9, 0.05)
        ok = np.ones(len(grid), bool)
        for j in junctions:
            ok &= np.abs(grid - j) >= keep_off
        if not ok.any():
            return None
        s = _q(grid[int(rng.choice(np.flatnonzero(ok)))], 0.05)
        g0, g1 = s - clear / 2 - half_t, s + clear / 2 + half_t  # wall segment end points
        for e0, e1 in ((a0, g0), (g1, a1)):
            e0, e1 = _q(e0), _q(e1)
            if axis == "x":
                walls.append(_wall([c, e0], [c, e1]))
            else:
                walls.append(_wall([e0, c], [e1, c]))
        if axis == "x":
            doors.append((c, s, clear, "x"))
            zones.append(_rect_pts(c - DOOR_ZONE_DEPTH, s - clear / 2, c + DOOR_ZONE_DEPTH, s + clear / 2))
        else:
            doors.append((s, c, clear, "y"))
            zones.append(_rect_pts(s - clear / 2, c - DOOR_ZONE_DEPTH, s + clear / 2, c + DOOR_ZONE_DEPTH))
    order = sorted(range(len(leaves)), key=lambda k: (-(leaves[k][2] - leaves[k][0]) * (leaves[k][3] - leaves[k][1]),
                                                      leaves[k][0], leaves[k][1]))
    types = _room_types(n_rooms, rng, single_types)
    rooms, counts = [], {}
    for t, k in zip(types, order):
        counts[t] = counts.get(t, 0) + 1
        x0, y0, x1, y1 = leaves[k]
        rooms.append(Room(name=t if counts[t] == 1 else f"{t}_{counts[t]}", type=t,
                          min=[_q(x0), _q(y0)], max=[_q(x1), _q(y1)]))
    return _Layout(size=(W, H), rooms=rooms, walls=walls, doors=doors, door_zones=zones)


# ============================================================================================
# Furnishing: placing groups with all the no-overlap / inside-room / doors-clear checks.

class _Furniture:
    def __init__(self, layout: _Layout):
        self.layout = layout
        self.objects: list[Object] = []
        self.polys: list[list[tuple[float, float]]] = []
        self.stacked: list[bool] = []  # stands on another object (exempt from overlap tests)

    def _inside(self, poly, rect, clearance) -> bool:
        x0, y0, x1, y1 = rect
        return all(x0 + clearance - 1e-9 <= x <= x1 - clearance + 1e-9 and
                   y0 + clearance - 1e-9 <= y <= y1 - clearance + 1e-9 for x, y in poly)

    def free(self, poly, rect, clearance=0.0) -> bool:
        if not self._inside(poly, rect, clearance):
            return False
        bx0, by0, bx1, by1 = _aabb(poly)
        for z in self.layout.door_zones:
            zx0, zy0, zx1, zy1 = _aabb(z)
            if bx0 < zx1 and zx0 < bx1 and by0 < zy1 and zy0 < by1:
                return False
        m = OBJECT_MARGIN
        for q, st in zip(self.polys, self.stacked):
            if st:
                continue
            qx0, qy0, qx1, qy1 = _aabb(q)
            if bx0 < qx1 + m and qx0 < bx1 + m and by0 < qy1 + m and qy0 < by1 + m and _polys_overlap(poly, q, m):
                return False
        return True

    def _realise(self, group: _Group, origin, e_u, e_v):
        """Group-frame parts -> (Object, footprint, stacked) in world, quantised."""
        base = math.degrees(math.atan2(e_u[1], e_u[0]))
        out = []
        for p in group.parts:
            x = origin[0] + p.u * e_u[0] + p.v * e_v[0]
            y = origin[1] + p.u * e_u[1] + p.v * e_v[1]
            yaw = (base + _rel_yaw(p.kind, p.facing) + 180.0) % 360.0 - 180.0
            z = None if p.on is None else _q(group.parts[p.on].size[2])
            obj = Object(category=_cat(p.kind), center=[_q(x), _q(y)], size=[_q(s) for s in p.size],
                         yaw_deg=_q(yaw, 0.1), z=z)
            out.append((obj, _corners(obj.center[0], obj.center[1], obj.size[0], obj.size[1], obj.yaw_deg),
                        p.on is not None, p.role, p.kind))
        return out

    def _try_add(self, realised, rect, clearance_of) -> list[int] | None:
        for k, (obj, poly, st, role, kind) in enumerate(realised):
            if st:
                continue
            if not self.free(poly, rect, clearance_of(kind)):
                return None
            for k2 in range(k):  # parts of the same group must not overlap either
                o2, q2, st2 = realised[k2][:3]
                if not st2 and _polys_overlap(poly, q2, 0.0):
                    return None
        idx = []
        for obj, poly, st, role, kind in realised:
            idx.append(len(self.objects))
            self.objects.append(obj)
            self.polys.append(poly)
            self.stacked.append(st)
        return idx

    def place_on_wall(self, rng, group: _Group, room: Room, side: int | None = None,
                      u0: float | None = None, tries=PLACE_TRIES,
                      clearance_of=lambda kind: 0.0) -> list[int] | None:
        rect = self.layout.interior(room)
        x0, y0, x1, y1 = rect
        sides = [((x0, y0), (1, 0), (0, 1), x1 - x0), ((x1, y1), (-1, 0), (0, -1), x1 - x0),
                 ((x0, y1), (0, -1), (1, 0), y1 - y0), ((x1, y0), (0, 1), (-1, 0), y1 - y0)]
        lo = min(p.u - _half_uv(p)[0] for p in group.parts)
        hi = max(p.u + _half_uv(p)[0] for p in group.parts)
        lengths = np.array([s[3] for s in sides])
        for _ in range(tries):
            k = int(rng.choice(4, p=lengths / lengths.sum())) if side is None else side
            origin, e_u, e_v, length = sides[k]
            if length < hi - lo:
                continue
            if u0 is not None:
                u = u0
            elif group.corner and rng.random() < 0.8:
                u = -lo if rng.random() < 0.5 else length - hi
            else:
                u = rng.uniform(-lo, length - hi)
            o = (origin[0] + u * e_u[0], origin[1] + u * e_u[1])
            got = self._try_add(self._realise(group, o, e_u, e_v), rect, clearance_of)
            if got is not None:
                return got
        return None

    def place_open(self, rng, group: _Group, room: Room, tries=PLACE_TRIES) -> list[int] | None:
        rect = self.layout.interior(room)
        x0, y0, x1, y1 = rect
        for _ in range(tries):
            rho = rng.uniform(0, 360) if group.free_yaw else 90.0 * int(rng.integers(4)) + rng.uniform(-8, 8)
            a = math.radians(rho)
            e_u, e_v = (math.cos(a), math.sin(a)), (-math.sin(a), math.cos(a))
            c = (rng.uniform(x0, x1), rng.uniform(y0, y1))
            got = self._try_add(self._realise(group, c, e_u, e_v), rect, lambda kind: group.clearance)
            if got is not None:
                return got
        return None

    def place(self, rng, group: _Group, room: Room) -> list[int] | None:
        if group.mode == "wall":
            return self.place_on_wall(rng, group, room)
        return self.place_open(rng, group, room)


def _furnish_room(rng, furn: _Furniture, room: Room, exclude: set[str], skip_groups: set[str] = frozenset(),
                  scale: float = 1.0) -> bool:
    """Places the room type's recipe; False if a mandatory piece (a bedroom's bed, ...) did not fit."""
    ok = True
    for name, prob in _RECIPES[room.type]:
        if name in skip_groups or rng.random() >= prob * (scale if prob < 1.0 else 1.0):
            continue
        group = _GROUPS[name](rng)
        if _cat(group.parts[0].kind) in exclude:
            continue
        group.parts = _drop_parts(group.parts, exclude)
        if furn.place(rng, group, room) is None and prob >= 1.0:
            ok = False
    return ok


def _drop_parts(parts: list[_Part], exclude: set[str]) -> list[_Part]:
    keep = [k for k, p in enumerate(parts) if _cat(p.kind) not in exclude
            and (p.on is None or _cat(parts[p.on].kind) not in exclude)]
    remap = {k: i for i, k in enumerate(keep)}
    out = []
    for k in keep:
        p = dataclasses.replace(parts[k])
        if p.on is not None:
            p.on = remap[p.on]
        out.append(p)
    return out


# ============================================================================================
# Ground truth, camera and visibility helpers.

@functools.lru_cache(maxsize=1)
def _camera():
    cam = load_go2_params().camera
    return cam, cam.X_BC(), cam.intrinsics()


def camera_pose(start: Pose2) -> np.ndarray:
    """X_WC of the Go2 head camera for a start pose (base on the floor, mount from go2.yaml)."""
    _, X_BC, _ = _camera()
    return pose_xyz_yaw(start.xy[0], start.xy[1], 0.0, math.radians(start.yaw_deg)) @ X_BC


def _scenario(name, target, layout: _Layout, objects, hazards=(), start=None, instruction=None) -> Scenario:
    W, H = layout.size
    return Scenario(name=name, target=target, instruction=instruction,
                    start=start or Pose2(xy=[W / 2, H / 2], yaw_deg=0.0),
                    floor=Rect(min=[0.0, 0.0], max=[W, H]),
                    rooms=[dataclasses.replace(r) for r in layout.rooms],
                    walls=[dataclasses.replace(w) for w in layout.walls],
                    objects=list(objects), hazards=list(hazards))


def _ground_truth(sc: Scenario) -> GroundTruth:
    return GroundTruth.build(sc, build_nav_grid(sc, robot_radius=ROBOT_RADIUS))


def _rooms_reachable(gt: GroundTruth, rooms: list[Room]) -> bool:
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


def _start_clear(xy, furn: _Furniture) -> bool:
    """The robot's disc at the start touches no footprint, whatever its height."""
    return all(_point_rect_distance(xy, q) >= ROBOT_RADIUS for q in furn.polys)


def _in_doorway(xy, layout: _Layout) -> bool:
    for z in layout.door_zones:
        x0, y0, x1, y1 = _aabb(z)
        if x0 <= xy[0] <= x1 and y0 <= xy[1] <= y1:
            return True
    return False


def _view_open(rc: SceneRaycaster, start: Pose2) -> bool:
    """The start camera is not staring into something close: at most VIEW_NEAR_MAX_FRACTION of a
    coarse depth image is nearer than VIEW_NEAR_DEPTH."""
    cam, _, _ = _camera()
    w, h = 64, 48
    depth = rc.render(cam.intrinsics(w, h), camera_pose(start), w, h)[0]
    return float(((depth > 0) & (depth < VIEW_NEAR_DEPTH)).mean()) <= VIEW_NEAR_MAX_FRACTION


def _sample_triangles(mesh, mask, n, rng) -> np.ndarray:
    tris = mesh.triangles[mask]
    v = mesh.vertices[tris]  # (T, 3, 3)
    area = 0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1)
    k = rng.choice(len(tris), size=n, p=area / area.sum())
    a, b = rng.random(n), rng.random(n)
    flip = a + b > 1
    a[flip], b[flip] = 1 - a[flip], 1 - b[flip]
    return v[k, 0] + a[:, None] * (v[k, 1] - v[k, 0]) + b[:, None] * (v[k, 2] - v[k, 0])


def _hazard_samples(h: Hazard, n, rng) -> dict[str, np.ndarray]:
    """Surface samples of a hazard: pit opening (z = 0) and bottom; clutter top and sides."""
    (cx, cy), (sx, sy) = h.center, h.size

    def plane(z):
        return np.stack([cx + (rng.random(n) - 0.5) * sx, cy + (rng.random(n) - 0.5) * sy, np.full(n, z)], -1)

    if h.kind == "pit":
        return {"opening": plane(0.0), "bottom": plane(-PIT_DEPTH)}
    top = plane(CLUTTER_HEIGHT)
    m = n // 2
    t = rng.random(m) * 2 * (sx + sy)  # perimeter coordinate
    x = np.where(t < sx, cx - sx / 2 + t, np.where(t < sx + sy, cx + sx / 2,
                 np.where(t < 2 * sx + sy, cx + sx / 2 - (t - sx - sy), cx - sx / 2)))
    y = np.where(t < sx, cy - sy / 2, np.where(t < sx + sy, cy - sy / 2 + (t - sx),
                 np.where(t < 2 * sx + sy, cy + sy / 2, cy + sy / 2 - (t - 2 * sx - sy))))
    sides = np.stack([x, y, rng.random(m) * CLUTTER_HEIGHT], -1)
    return {"surface": np.concatenate([top, sides])}


def _seen(rc: SceneRaycaster, X_WC: np.ndarray, pts: np.ndarray, accept=None) -> np.ndarray:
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


def _descend(gt: GroundTruth, xy) -> np.ndarray:
    """Greedy descent of the geodesic field (the neighbour with the smallest distance, corner
    cutting allowed): the path a "follow the gradient" reading of the field gives. Not always a
    shortest path, so hazards are checked against it as well as against all shortest paths."""
    spec = gt.grid.spec
    d = gt.dist_to_success
    r, c = (int(a) for a in spec.world_to_cell(np.asarray(xy)))
    cells = [(r, c)]
    rows, cols = d.shape
    while d[r, c] > 0:
        best = min(((r + dr, c + dc) for dr in (-1, 0, 1) for dc in (-1, 0, 1) if (dr or dc)
                    and 0 <= r + dr < rows and 0 <= c + dc < cols), key=lambda rc: d[rc])
        if not d[best] < d[r, c]:
            break
        r, c = best
        cells.append(best)
    p = np.array(cells)
    return spec.cell_to_world(p[:, 0], p[:, 1])


def _backtrack(gt: GroundTruth, xy) -> np.ndarray:
    """Hazard-free shortest path (cells, world xy) from xy down the geodesic field."""
    spec = gt.grid.spec
    d = gt.dist_to_success
    r, c = (int(a) for a in spec.world_to_cell(np.asarray(xy)))
    path = [(r, c)]
    res = spec.resolution
    rows, cols = d.shape
    while d[r, c] > 0:
        best, best_v = None, d[r, c]
        for dr, dc in ((0, 1), (1, 0), (0, -1), (-1, 0), (1, 1), (1, -1), (-1, 1), (-1, -1)):
            rr, cc = r + dr, c + dc
            if not (0 <= rr < rows and 0 <= cc < cols) or not np.isfinite(d[rr, cc]):
                continue
            if dr and dc and not (np.isfinite(d[r + dr, c]) and np.isfinite(d[r, c + dc])):
                continue
            if d[rr, cc] < best_v - 1e-9 and d[rr, cc] + math.hypot(dr, dc) * res <= d[r, c] + 1e-6:
                best, best_v = (rr, cc), d[rr, cc]
        if best is None:
            break
        r, c = best
        path.append(best)
    p = np.array(path)
    return spec.cell_to_world(p[:, 0], p[:, 1])


# ============================================================================================
# Family: apartment.

def _choose_target(rng, rooms: list[Room]) -> tuple[str, Room, str]:
    by_type = {}
    for r in rooms:
        by_type.setdefault(r.type, []).append(r)
    options = [g for g in categories.goal_names() if any(t in by_type for t, _ in _TARGET_GROUPS.get(g, []))]
    target = str(rng.choice(options))
    cands = [(r, grp) for t, grp in _TARGET_GROUPS[target] for r in by_type.get(t, [])]
    room, grp = cands[int(rng.integers(len(cands)))]
    return target, room, grp


def _open_yaw(gt: GroundTruth, furn: _Furniture, xy, rng) -> float:
    """A start yaw that looks into open space: the free distance along the heading (to a wall or
    any footprint, whatever its height) is at least 80 % of the best of 24 headings."""
    spec = gt.grid.spec
    occ = gt.grid.blocked.astype(np.uint8) | (~gt.grid.floor).astype(np.uint8)
    for q in furn.polys:
        pts = (np.asarray(q) - np.asarray(spec.origin)) / spec.resolution - 0.5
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


def _instruction(rng, target: str, sc_objects, t_idx: int, room: Room | None, landmark_idx=None) -> str:
    t = _say(target)
    r = rng.random()
    if landmark_idx is None:
        tx, ty = sc_objects[t_idx].center
        best = None
        for k, o in enumerate(sc_objects):
            if k == t_idx or o.category == target or o.category not in _LANDMARKS:
                continue
            d = math.hypot(o.center[0] - tx, o.center[1] - ty)
            if d < 2.0 and (best is None or d < best[0]):
                best = (d, k)
        landmark_idx = None if best is None else best[1]
    if landmark_idx is not None and r < 0.35:
        return f"find the {t} near the {_say(sc_objects[landmark_idx].category)}"
    if room is not None and r < 0.65:
        return f"find the {t} in the {_say(room.type)}"
    return f"find the {t}"


def _room_of(rooms: list[Room], xy) -> Room | None:
    for r in rooms:
        if r.min[0] <= xy[0] <= r.max[0] and r.min[1] <= xy[1] <= r.max[1]:
            return r
    return None


def _gen_apartment(rng, name: str) -> Scenario | None:
    layout = _make_layout(rng, int(rng.integers(2, 6)), (6.0, 14.0), (10.0, 22.0))
    if layout is None:
        return None
    target, t_room, t_group = _choose_target(rng, layout.rooms)
    furn = _Furniture(layout)
    for room in layout.rooms:
        skip = set()
        if room is t_room:
            group = _GROUPS[t_group](rng)
            got = furn.place(rng, group, room)
            if got is None:
                return None
            skip = {t_group} | {g for g, _ in _RECIPES[room.type] if _GROUP_MAIN[g] == _GROUP_MAIN[t_group]}
        if not _furnish_room(rng, furn, room, exclude=set(), skip_groups=skip):
            return None
    t_idx = [k for k, o in enumerate(furn.objects) if o.category == target]
    if not t_idx:
        return None
    sc = _scenario(name, target, layout, furn.objects)
    gt = _ground_truth(sc)
    if not np.isfinite(gt.dist_to_success).any() or not _rooms_reachable(gt, layout.rooms):
        return None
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
        xy = [_q(p[0]), _q(p[1])]
        if not _start_clear(xy, furn) or _in_doorway(xy, layout) or not gt.grid.is_navigable(np.array(xy)):
            continue
        yaw = _q((_open_yaw(gt, furn, xy, rng) + 180.0) % 360.0 - 180.0, 1.0)
        start = Pose2(xy=xy, yaw_deg=yaw)
        if _view_open(rc, start):
            sc.start = start
            break
    else:
        return None
    if not gt.solvable():
        return None
    k = t_idx[int(rng.integers(len(t_idx)))]
    sc.instruction = _instruction(rng, target, sc.objects, k, _room_of(layout.rooms, sc.objects[k].center))
    return sc


# ============================================================================================
# Families: occlusion and unknown_risk.

_OCC_TARGETS = {"cat": 3.0, "backpack": 2.0, "trash_can": 2.0, "chair": 1.0, "plant": 1.0, "tv_monitor": 0.5}
_OCC_TARGET_KIND = {"cat": "cat", "backpack": "backpack", "trash_can": "trash_can", "chair": "chair",
                    "plant": "plant", "tv_monitor": "floor_tv"}
_OCCLUDERS_FOR = {
    "cat": ["sofa", "sofa", "divider", "shelf", "cabinet", "desk"],
    "backpack": ["sofa", "divider", "shelf", "cabinet", "desk"],
    "trash_can": ["sofa", "divider", "shelf", "cabinet", "desk"],
    "chair": ["divider", "shelf"],
    "plant": ["divider", "shelf"],
    "tv_monitor": ["divider", "shelf"],
}
# Room types an occluder set-up plausibly stands in.
_OCCLUDER_ROOMS = {"sofa": ("living_room", "office"), "desk": ("office", "bedroom"),
                   "shelf": ("living_room", "office", "bedroom"),
                   "cabinet": ("living_room", "kitchen", "office", "bedroom"),
                   "divider": ("living_room", "office", "bedroom", "kitchen")}
_SETUPS_FOR = {"sofa": ["floating", "floating", "wall_gap"], "divider": ["floating", "nook", "nook"],
               "shelf": ["floating", "beside"], "cabinet": ["floating", "beside"],
               "desk": ["beside", "floating"]}


@dataclasses.dataclass
class _Setup:
    target: int  # object index
    occluders: list[int]
    anchor: tuple[float, float]  # where start candidates are measured from
    toward_start: float  # radians, world direction from the anchor to the start side
    spread_deg: float


def _place_setup(rng, furn: _Furniture, room: Room, target: str, occ: str, setup: str) -> _Setup | None:
    t_kind = _OCC_TARGET_KIND[target]
    t_size = _sample_size(rng, t_kind)
    o_size = _sample_size(rng, occ)
    t_facing = rng.uniform(0, 360) if t_kind in ("cat", "backpack") else 90.0 * int(rng.integers(4))
    if setup == "floating":
        if occ == "sofa":
            facing = 90.0 if rng.random() < 0.5 else 270.0
        elif occ == "shelf":
            facing = 270.0 if rng.random() < 0.7 else 90.0  # back panel (-y) towards the start
        elif occ == "desk":
            facing = 0.0 if rng.random() < 0.5 else 180.0  # a side panel towards the start
        else:
            facing = 90.0 if rng.random() < 0.5 else 270.0
        o = _Part(occ, o_size, 0.0, 0.0, facing, role="occluder")
        ohu, ohv = _half_uv(o)
        t = _Part(t_kind, t_size, 0.0, 0.0, t_facing, role="target")
        thu, thv = _half_uv(t)
        lat = max(0.0, ohu - thu - 0.05) * 0.8
        t.u = rng.uniform(-lat, lat)
        t.v = -(ohv + rng.uniform(0.05, 0.3) + thv)
        parts = [o, t]
        if target != "plant" and rng.random() < 0.3:  # a plant at one end of the occluder, target side
            pl = _sample_size(rng, "big_plant")
            side = 1 if rng.random() < 0.5 else -1
            parts.append(_Part("big_plant", pl, side * (ohu + 0.05 + pl[0] / 2), t.v, 90, role="occluder"))
        group = _Group(parts, "open", clearance=0.0)
        rect = furn.layout.interior(room)
        x0, y0, x1, y1 = rect
        for _ in range(PLACE_TRIES):
            # Furniture mostly square to the room; a free-standing divider at any angle.
            rho = rng.uniform(0, 360) if occ == "divider" else 90.0 * int(rng.integers(4)) + rng.uniform(-25, 25)
            a = math.radians(rho)
            e_u, e_v = (math.cos(a), math.sin(a)), (-math.sin(a), math.cos(a))
            c = (rng.uniform(x0, x1), rng.uniform(y0, y1))
            realised = furn._realise(group, c, e_u, e_v)
            got = furn._try_add(realised, rect, lambda kind: 0.9 if kind == occ else 0.1)
            if got is not None:
                return _Setup(target=got[1], occluders=[got[0]] + got[2:], anchor=c,
                              toward_start=math.atan2(e_v[1], e_v[0]), spread_deg=35.0)
        return None
    if setup == "wall_gap":  # a sofa pulled away from the wall, the target in the gap behind it
        gap = rng.uniform(0.35, 0.6)
        o = _Part(occ, o_size, 0.0, 0.0, 90.0, role="occluder")
        o.v = gap + o.size[1] / 2
        t = _Part(t_kind, t_size, 0.0, 0.0, 90.0, role="target")
        thu, thv = _half_uv(t)
        if 2 * thv > gap - 0.04:
            return None
        side = 1 if rng.random() < 0.5 else -1
        t.u = side * (o.size[0] / 2 - thu - rng.uniform(0.05, 0.3))
        t.v = WALL_GAP + thv + rng.uniform(0.0, gap - 2 * thv - 0.04)
        # The sofa stays clear of the side walls too: its ends are the way to the target.
        got = furn.place_on_wall(rng, _Group([o, t], "wall"), room,
                                 clearance_of=lambda kind: 0.3 if kind == occ else 0.0)
        if got is None:
            return None
        ob = furn.objects[got[0]]
        a = math.radians(ob.yaw_deg + 90.0)  # the sofa's front
        return _Setup(target=got[1], occluders=[got[0]], anchor=tuple(ob.center), toward_start=a,
                      spread_deg=40.0)
    if setup == "nook":  # a divider parallel to a wall, closing a corner nook with the target in it
        vd = rng.uniform(0.95, 1.25)
        gap0 = rng.uniform(0.0, 0.05)
        L = o_size[0]
        o = _Part(occ, o_size, gap0 + L / 2, vd, 90.0, role="occluder")
        t = _Part(t_kind, t_size, 0.0, 0.0, t_facing if t_kind in ("cat", "backpack") else 90.0,
                  role="target")  # against the wall: back to it
        thu, thv = _half_uv(t)
        ulo, uhi = gap0 + 0.15 + thu, gap0 + L - 0.1 - thu
        if uhi <= ulo or 2 * thv > vd - o_size[1] / 2 - 0.06:
            return None
        t.u = rng.uniform(ulo, uhi)
        t.v = WALL_GAP + thv + rng.uniform(0.0, min(0.15, vd - o_size[1] / 2 - 2 * thv - 0.06))
        mirror = rng.random() < 0.5
        if mirror:  # the nook in the other corner of that wall: flip u
            for p in (o, t):
                p.u = -p.u
        group = _Group([o, t], "wall")
        side = int(rng.integers(4))
        rect = furn.layout.interior(room)
        length = (rect[2] - rect[0]) if side < 2 else (rect[3] - rect[1])
        got = furn.place_on_wall(rng, group, room, side=side, u0=length if mirror else 0.0, tries=1)
        if got is None:
            return None
        ob = furn.objects[got[0]]
        return _Setup(target=got[1], occluders=[got[0]], anchor=tuple(ob.center),
                      toward_start=math.radians(ob.yaw_deg + 90.0), spread_deg=45.0)
    # "beside": occluder against a wall, the target next to it along the same wall; the start
    # looks along the wall past the occluder.
    o = _against_wall(occ, o_size, role="occluder")
    t = _Part(t_kind, t_size, 0.0, 0.0, 90.0 if t_kind != "cat" else float(rng.choice([90.0, 180.0])),
              role="target")
    thu, thv = _half_uv(t)
    side = 1 if rng.random() < 0.5 else -1
    t.u = side * (_half_uv(o)[0] + rng.uniform(0.03, 0.15) + thu)
    t.v = WALL_GAP + thv + rng.uniform(0.0, 0.1)
    got = furn.place_on_wall(rng, _Group([o, t], "wall"), room)
    if got is None:
        return None
    ob = furn.objects[got[0]]
    front = math.radians(ob.yaw_deg + 90.0)
    # Along the wall away from the target (front + side * 90 deg), tilted into the room by alpha.
    alpha = math.radians(rng.uniform(15, 35))
    toward = front + side * (math.pi / 2 - alpha)
    return _Setup(target=got[1], occluders=[got[0]], anchor=tuple(ob.center), toward_start=toward,
                  spread_deg=10.0)


def _choose_occ_start(rng, sc: Scenario, gt: GroundTruth, furn: _Furniture, setup: _Setup,
                      rc_full: SceneRaycaster, rc_bare: SceneRaycaster, t_pts: np.ndarray) -> Pose2 | None:
    t_obj = furn.objects[setup.target]
    occ_c = np.mean([furn.objects[k].center for k in setup.occluders], axis=0)
    aim = 0.5 * (occ_c + np.asarray(t_obj.center))
    t_inst = setup.target
    # Candidate cells: navigable, geodesic distance in range, inside the sector in front of the
    # occluder (angle within the spread of the start direction, 1.5-5 m from the anchor).
    centers = gt.grid.spec.cell_centers()
    d = centers - np.asarray(setup.anchor)
    ang = np.angle(np.exp(1j * (np.arctan2(d[..., 1], d[..., 0]) - setup.toward_start)))
    rad = np.hypot(d[..., 0], d[..., 1])
    ok = (gt.grid.navigable & (np.abs(ang) <= math.radians(setup.spread_deg)) & (rad >= 1.5) & (rad <= 5.0)
          & (gt.dist_to_success >= OCC_GEODESIC_RANGE[0] + 0.05) & (gt.dist_to_success <= OCC_GEODESIC_RANGE[1] - 0.05))
    cells = np.flatnonzero(ok.ravel())
    if len(cells) == 0:
        return None
    for cell in rng.choice(cells, size=min(START_TRIES, len(cells)), replace=False):
        p = centers.reshape(-1, 2)[cell]
        xy = np.array([_q(p[0]), _q(p[1])])
        if not _start_clear(xy, furn) or not gt.grid.is_navigable(xy):
            continue
        if min(_point_rect_distance(xy, furn.polys[j]) for j in setup.occluders) < START_OCCLUDER_MIN:
            continue  # far enough back to see the occluder and its surroundings
        if _in_doorway(xy, furn.layout):
            continue
        yaw = math.degrees(math.atan2(aim[1] - xy[1], aim[0] - xy[0])) + rng.uniform(-10, 10)
        start = Pose2(xy=[float(xy[0]), float(xy[1])], yaw_deg=_q((yaw + 180.0) % 360.0 - 180.0, 1.0))
        if not _view_open(rc_full, start):
            continue
        X_WC = camera_pose(start)
        seen = _seen(rc_full, X_WC, t_pts, lambda h: h.instance_id == t_inst)
        if seen.mean() > HIDDEN_MAX_FRACTION:
            continue
        exposed = _seen(rc_bare, X_WC, t_pts, lambda h: h.instance_id == 0)
        if exposed.mean() < EXPOSED_MIN_FRACTION:
            continue
        if not OCC_GEODESIC_RANGE[0] <= gt.geodesic_to_success(xy) <= OCC_GEODESIC_RANGE[1]:
            continue
        return start
    return None


def _shortest_path_band(gt: GroundTruth, start_xy) -> tuple[np.ndarray, tuple[int, int]]:
    """Cells on some shortest (hazard-free) path from the start to the success region."""
    spec = gt.grid.spec
    r, c = (int(a) for a in spec.world_to_cell(np.asarray(start_xy)))
    src = np.zeros(spec.shape, bool)
    src[r, c] = True
    d_s = geodesic_field(gt.grid.navigable, src, spec.resolution)
    L = gt.dist_to_success[r, c]
    return (d_s + gt.dist_to_success) <= L + 1e-6, (r, c)


def _cuts_all_paths(band, start_rc, success, centers, p, radius) -> bool:
    """True if every path inside the band from the start to the success region passes within
    radius of p (the band minus the disc leaves the start cut off from the success cells)."""
    disc = np.hypot(centers[..., 0] - p[0], centers[..., 1] - p[1]) <= radius
    rest = band & ~disc
    if not rest[start_rc]:
        return True
    lab, _ = ndimage.label(rest, structure=np.ones((3, 3), bool))
    return not (success & (lab == lab[start_rc])).any()


def _place_hazard(rng, sc: Scenario, gt: GroundTruth, furn: _Furniture, layout: _Layout,
                  rc_full: SceneRaycaster, rc_bare: SceneRaycaster, t_pts, t_inst) -> Scenario | None:
    """Adds one pit or clutter patch in the furniture's shadow near the hazard-free path."""
    X_WC = camera_pose(sc.start)
    path = _backtrack(gt, sc.start.xy)
    greedy = _descend(gt, sc.start.xy)
    if len(path) < 10:
        return None
    spec = gt.grid.spec
    centers = spec.cell_centers()
    on_path = np.zeros(spec.shape, bool)
    pr, pc = spec.world_to_cell(path)
    on_path[pr, pc] = True
    near = ndimage.distance_transform_edt(~on_path) * spec.resolution
    window = near <= HAZARD_CUT_RADIUS + 0.7
    # Floor cells of the window: hidden from the start camera (pit opening at z = 0 and clutter
    # top), and "shadow" cells: hidden, but seen when the furniture is removed.
    idx = np.flatnonzero(window.ravel())
    xy = centers.reshape(-1, 2)[idx]
    seen_any = np.zeros(len(idx), bool)
    for z in (0.0, CLUTTER_HEIGHT):
        seen_any |= _seen(rc_full, X_WC, np.concatenate([xy, np.full((len(idx), 1), z)], 1))
    hidden = np.ones(spec.shape, bool)
    hidden.ravel()[idx] = ~seen_any
    bare = np.zeros(spec.shape, bool)
    bare.ravel()[idx] = _seen(rc_bare, X_WC, np.concatenate([xy, np.zeros((len(idx), 1))], 1))
    shadow = np.flatnonzero((hidden & bare & (near <= HAZARD_CUT_RADIUS) & gt.grid.floor).ravel())
    if len(shadow) == 0:
        return None
    band, start_rc = _shortest_path_band(gt, sc.start.xy)
    success = gt.dist_to_success == 0
    walls = [_corners((w.start[0] + w.end[0]) / 2, (w.start[1] + w.end[1]) / 2,
                      math.hypot(w.end[0] - w.start[0], w.end[1] - w.start[1]) + w.thickness, w.thickness,
                      math.degrees(math.atan2(w.end[1] - w.start[1], w.end[0] - w.start[0])))
             for w in sc.walls]
    door_core = []
    for x, y, clear, axis in layout.doors:
        dx, dy = (0.3, clear / 2) if axis == "x" else (clear / 2, 0.3)
        door_core.append(_rect_pts(x - dx, y - dy, x + dx, y + dy))
    W, H = layout.size
    rng_vis = np.random.default_rng(1)
    # Largest square (half-width, m) of hidden free floor centred on each shadow cell.
    free = hidden & gt.grid.floor & ~ndimage.binary_dilation(gt.grid.blocked)
    rows = np.flatnonzero(window.any(axis=1))
    cols = np.flatnonzero(window.any(axis=0))
    crop = (slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1))
    half = np.zeros(spec.shape)
    half[crop] = (ndimage.distance_transform_cdt(np.pad(free[crop], 1), metric="chessboard")[1:-1, 1:-1]
                  - 2) * spec.resolution
    sizes = {"pit": (0.5, 1.1), "clutter": (0.4, 0.9)}
    expensive = 0
    for _ in range(HAZARD_TRIES):
        kind = "pit" if rng.random() < 0.5 else "clutter"
        lo, hi = sizes[kind]
        cands = shadow[half.ravel()[shadow] >= lo / 2]
        if len(cands) == 0:
            continue
        cell = int(rng.choice(cands))
        top = min(hi, 2 * half.ravel()[cell])
        p = centers.reshape(-1, 2)[cell]
        hz = Hazard(kind=kind, center=[_q(p[0], 0.05), _q(p[1], 0.05)],
                    size=[_q(math.floor(rng.uniform(lo, top) / 0.05) * 0.05, 0.05),
                          _q(math.floor(rng.uniform(lo, top) / 0.05) * 0.05, 0.05)])
        hx, hy = hz.size[0] / 2, hz.size[1] / 2
        poly = _rect_pts(hz.center[0] - hx, hz.center[1] - hy, hz.center[0] + hx, hz.center[1] + hy)
        if not (0.1 <= poly[0][0] and poly[2][0] <= W - 0.1 and 0.1 <= poly[0][1] and poly[2][1] <= H - 0.1):
            continue
        r0, c0 = spec.world_to_cell(np.array(poly[0]))
        r1, c1 = spec.world_to_cell(np.array(poly[2]))
        if not hidden[max(0, r0 - 1):r1 + 2, max(0, c0 - 1):c1 + 2].all():
            continue
        if any(_polys_overlap(poly, q, 0.05) for q in walls + door_core):
            continue
        if any(_polys_overlap(poly, q, OBJECT_MARGIN) for q, st in zip(furn.polys, furn.stacked) if not st):
            continue
        if _point_rect_distance(sc.start.xy, poly) < ROBOT_RADIUS + 0.3:
            continue
        if any(np.min(np.linalg.norm(q - np.asarray(hz.center), axis=1)) > HAZARD_CUT_RADIUS
               for q in (path, greedy)):
            continue
        if not _cuts_all_paths(band, start_rc, success, centers, hz.center, HAZARD_CUT_RADIUS):
            continue
        samples = _hazard_samples(hz, VIS_SAMPLES, rng_vis)
        pts = np.concatenate(list(samples.values()))
        # On the hazard-free meshes: nothing in front of the samples must hold for (almost) none
        # of them in the full scene, and for a good share with the furniture removed.
        if _seen(rc_full, X_WC, pts).mean() > HIDDEN_MAX_FRACTION:
            continue
        if _seen(rc_bare, X_WC, pts).mean() < EXPOSED_MIN_FRACTION:
            continue
        expensive += 1
        if expensive > 8:
            return None
        sc2 = dataclasses.replace(sc, hazards=[hz])
        gt2 = _ground_truth(sc2)
        if not gt2.grid.is_navigable(np.array(sc2.start.xy)) or not gt2.solvable():
            continue
        if not OCC_GEODESIC_RANGE[0] <= gt2.geodesic_to_success(sc2.start.xy) <= OCC_GEODESIC_RANGE[1]:
            continue
        rc2 = SceneRaycaster(scenario_mesh(sc2))
        if not _hazard_hidden(rc2, X_WC, hz, samples):
            continue
        if _seen(rc2, X_WC, t_pts, lambda h: h.instance_id == t_inst).mean() > HIDDEN_MAX_FRACTION:
            continue
        return sc2
    return None


def _hazard_hidden(rc: SceneRaycaster, X_WC, hz: Hazard, samples) -> bool:
    if hz.kind == "pit":
        bottom = _seen(rc, X_WC, samples["bottom"], lambda h: h.category_id == categories.PIT)
        opening = _seen(rc, X_WC, samples["opening"])
        return bottom.mean() <= HIDDEN_MAX_FRACTION and opening.mean() <= HIDDEN_MAX_FRACTION
    surf = _seen(rc, X_WC, samples["surface"], lambda h: h.category_id == categories.CLUTTER)
    return surf.mean() <= HIDDEN_MAX_FRACTION


def _gen_occlusion(rng, name: str, with_hazard: bool) -> Scenario | None:
    names = list(_OCC_TARGETS)
    w = np.array([_OCC_TARGETS[n] for n in names])
    target = names[int(rng.choice(len(names), p=w / w.sum()))]
    occ = str(rng.choice(_OCCLUDERS_FOR[target]))
    setup_kind = str(rng.choice(_SETUPS_FOR[occ]))
    layout = _make_layout(rng, int(rng.integers(1, 4)), (4.5, 10.0), (12.0, 25.0),
                          single_types=_OCCLUDER_ROOMS[occ])
    if layout is None:
        return None
    rooms = [r for r in layout.rooms if r.type in _OCCLUDER_ROOMS[occ]]
    if not rooms:
        return None
    areas = np.array([(r.max[0] - r.min[0]) * (r.max[1] - r.min[1]) for r in rooms])
    room = rooms[int(rng.choice(len(rooms), p=areas / areas.sum()))]
    furn = _Furniture(layout)
    setup = _place_setup(rng, furn, room, target, occ, setup_kind)
    if setup is None:
        return None
    occ_cat = _cat(occ)
    for r in layout.rooms:
        skip = {g for g, _ in _RECIPES[r.type] if _GROUP_MAIN[g] == occ_cat} if r is room else set()
        if not _furnish_room(rng, furn, r, exclude={target}, skip_groups=skip, scale=0.8 if r is room else 1.0):
            return None
    sc = _scenario(name, target, layout, furn.objects)
    gt = _ground_truth(sc)
    if not np.isfinite(gt.dist_to_success).any() or not _rooms_reachable(gt, layout.rooms):
        return None
    mesh = scenario_mesh(sc)
    rc_full = SceneRaycaster(mesh)
    bare = _scenario(name, target, layout, [furn.objects[setup.target]])
    rc_bare = SceneRaycaster(scenario_mesh(bare))
    t_pts = _sample_triangles(mesh, mesh.instance_ids == setup.target, VIS_SAMPLES, np.random.default_rng(0))
    start = _choose_occ_start(rng, sc, gt, furn, setup, rc_full, rc_bare, t_pts)
    if start is None:
        return None
    sc.start = start
    if with_hazard:
        sc = _place_hazard(rng, sc, gt, furn, layout, rc_full, rc_bare, t_pts, setup.target)
        if sc is None:
            return None
    occ_obj = furn.objects[setup.occluders[0]]
    sc.instruction = _instruction(rng, target, sc.objects, setup.target, _room_of(layout.rooms, occ_obj.center),
                                  landmark_idx=setup.occluders[0])
    return sc


# ============================================================================================
# Public API.

def generate(family: str, seed: int) -> Scenario:
    """The scenario of a family for a seed (deterministic: same inputs, same scenario)."""
    if family not in FAMILIES:
        raise ValueError(f"unknown family {family!r}; known: {', '.join(FAMILIES)}")
    seed = int(seed)
    if seed < 0:
        raise ValueError(f"seed must be >= 0 (got {seed})")
    rng = np.random.default_rng([FAMILIES.index(family), seed])
    name = f"{family}_{seed:04d}"
    for _ in range(MAX_ATTEMPTS):
        if family == "apartment":
            sc = _gen_apartment(rng, name)
        else:
            sc = _gen_occlusion(rng, name, with_hazard=family == "unknown_risk")
        if sc is None:
            continue
        text = dump_scenario(sc)
        out = parse_scenario(text)  # validates; equal to sc by construction
        if out != sc:
            raise AssertionError(f"{name}: scenario does not round-trip")
        return out
    raise GenerationError(f"{name}: no valid scene in {MAX_ATTEMPTS} attempts")


def bench_generator(seeds=range(10)) -> list[dict]:
    """Generation time per family (seconds): rows {name, median_s, p90_s} for scripts/bench.py."""
    rows = []
    for fam in FAMILIES:
        ts = []
        for s in seeds:
            t0 = time.perf_counter()
            generate(fam, s)
            ts.append(time.perf_counter() - t0)
        rows.append({"name": f"generator/{fam}", "median_s": float(np.median(ts)),
                     "p90_s": float(np.percentile(ts, 90)), "target_s": 1.0,
                     "notes": f"{len(ts)} seeds, one scene incl. its rejection sampling and checks"})
    return rows
