"""Furniture recipes: the item catalog, furniture groups and the furniture of each room type."""

from __future__ import annotations

import dataclasses
import functools
import math

from scenes.generator.constants import OPEN_CLEARANCE, WALL_GAP
from scenes.generator.geometry2d import q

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


def sample_size(rng, kind) -> tuple[float, float, float]:
    _, lr, wr, hr = _ITEMS[kind]
    length = q(rng.uniform(*lr))
    width = length if wr is None else q(rng.uniform(*wr))
    return length, width, q(rng.uniform(*hr))


def cat(kind: str) -> str:
    return _ITEMS[kind][0]


# Furniture groups, built in a group frame: u along the wall (or the group's x axis), v away
# from the wall (the group's y axis); facing 90 = the front looks towards +v (into the room).

@dataclasses.dataclass
class Part:
    kind: str
    size: tuple[float, float, float]
    u: float
    v: float
    facing: float  # degrees in the group frame
    on: int | None = None  # index of the part (within the group) this one stands on
    role: str = ""  # "target" | "occluder" | ""


@dataclasses.dataclass
class Group:
    parts: list[Part]
    mode: str  # "wall" (backs to a wall) | "open"
    corner: bool = False  # wall groups: prefer a room corner
    free_yaw: bool = False  # open groups: any rotation (else multiples of 90 deg)
    clearance: float = OPEN_CLEARANCE  # open groups: distance of every part from the walls


def rel_yaw(kind: str, facing: float) -> float:
    """Object yaw relative to the group frame for a given facing (degrees)."""
    return facing if cat(kind) in _BACK_X else facing - 90.0


def half_uv(part: Part) -> tuple[float, float]:
    a = math.radians(rel_yaw(part.kind, part.facing))
    c, s = abs(math.cos(a)), abs(math.sin(a))
    L, W = part.size[0] / 2, part.size[1] / 2
    return c * L + s * W, s * L + c * W


def against_wall(kind, size, u=0.0, facing=90.0, role="") -> Part:
    p = Part(kind, size, u, 0.0, facing, role=role)
    p.v = WALL_GAP + half_uv(p)[1]
    return p


def _single(kind):
    def build(rng):
        size = sample_size(rng, kind)
        if kind in ("cat", "backpack"):
            if rng.random() < 0.5:
                return Group([Part(kind, size, 0, 0, rng.uniform(0, 360))], "open", free_yaw=True,
                              clearance=0.15)
            return Group([against_wall(kind, size, facing=float(rng.choice([0, 90, 180])))], "wall")
        if kind in ("chair", "armchair") and rng.random() < 0.5:
            return Group([Part(kind, size, 0, 0, 90)], "open", free_yaw=True, clearance=0.4)
        corner = kind in ("plant", "big_plant", "trash_can", "wardrobe", "refrigerator", "bathtub",
                          "shelf") and rng.random() < 0.6
        return Group([against_wall(kind, size)], "wall", corner=corner)
    return build


def _sofa_set(rng):
    sofa = against_wall("sofa", sample_size(rng, "sofa"))
    parts = [sofa]
    if rng.random() < 0.7:
        ct = sample_size(rng, "coffee_table")
        parts.append(Part("coffee_table", ct, q(rng.uniform(-0.1, 0.1)),
                           WALL_GAP + sofa.size[1] + rng.uniform(0.4, 0.55) + ct[1] / 2, 90))
    return Group(parts, "wall")


def _bed_set(rng):
    kind = "bed" if rng.random() < 0.8 else "single_bed"
    bed = against_wall(kind, sample_size(rng, kind))
    parts = [bed]
    half_u = half_uv(bed)[0]
    for side in (-1, 1):
        if rng.random() < 0.75:
            ns = sample_size(rng, "nightstand")
            parts.append(against_wall("nightstand", ns, u=side * (half_u + 0.05 + ns[0] / 2)))
    return Group(parts, "wall")


def _tv_set(rng):
    stand = against_wall("tv_stand", sample_size(rng, "tv_stand"))
    l, w, h = sample_size(rng, "tv")
    tv = Part("tv", (q(min(l, stand.size[0] - 0.1)), q(min(w, stand.size[1] - 0.05)), h), 0.0,
               stand.v, 90, on=0)
    return Group([stand, tv], "wall")


def _desk_set(rng, monitor_p=0.6):
    desk = against_wall("desk", sample_size(rng, "desk"))
    parts = [desk]
    if rng.random() < 0.9:
        ch = sample_size(rng, "chair")
        parts.append(Part("chair", ch, q(rng.uniform(-0.15, 0.15)),
                           WALL_GAP + desk.size[1] + 0.08 + ch[1] / 2, 270))
    if rng.random() < monitor_p:
        m = sample_size(rng, "monitor")
        parts.append(Part("monitor", m, q(rng.uniform(-0.2, 0.2)), WALL_GAP + 0.05 + m[1] / 2,
                           90, on=0))
    return Group(parts, "wall")


def _counter_run(rng):
    counter = against_wall("counter", sample_size(rng, "counter"))
    parts = [counter]
    if rng.random() < 0.8:
        sink = sample_size(rng, "kitchen_sink")
        side = 1 if rng.random() < 0.5 else -1
        parts.append(against_wall("kitchen_sink", sink, u=side * (counter.size[0] / 2 + 0.02 + sink[0] / 2)))
    return Group(parts, "wall", corner=rng.random() < 0.5)


def _dining_set(rng):
    tl, tw, th = sample_size(rng, "dining_table")
    parts = [Part("dining_table", (tl, tw, th), 0.0, 0.0, 90)]
    per_side = 2 if tl >= 1.3 else 1
    for side in (-1, 1):
        for k in range(per_side):
            if rng.random() < 0.8:
                ch = sample_size(rng, "chair")
                u = 0.0 if per_side == 1 else (k - 0.5) * tl / 2
                parts.append(Part("chair", ch, u, side * (tw / 2 + 0.08 + ch[1] / 2),
                                   270 if side > 0 else 90))
    for side in (-1, 1):
        if rng.random() < 0.25:
            ch = sample_size(rng, "chair")
            parts.append(Part("chair", ch, side * (tl / 2 + 0.08 + ch[1] / 2), 0.0,
                               180 if side > 0 else 0))
    return Group(parts, "open", clearance=0.5)


def _coffee_corner(rng):
    """An armchair with a side plant, against a wall."""
    ac = against_wall("armchair", sample_size(rng, "armchair"))
    parts = [ac]
    if rng.random() < 0.6:
        pl = sample_size(rng, "plant")
        parts.append(against_wall("plant", pl, u=ac.size[0] / 2 + 0.08 + pl[0] / 2))
    return Group(parts, "wall")


GROUPS = {
    "sofa_set": _sofa_set, "bed_set": _bed_set, "tv_set": _tv_set, "desk_set": _desk_set,
    "desk_monitor": functools.partial(_desk_set, monitor_p=1.0), "counter_run": _counter_run,
    "dining_set": _dining_set, "coffee_corner": _coffee_corner,
    **{k: _single(k) for k in ("shelf", "cabinet", "small_cabinet", "wardrobe", "plant", "trash_can",
                               "backpack", "cat", "chair", "toilet", "vanity", "bathtub",
                               "refrigerator", "floor_tv", "sofa", "armchair")},
}

# The category of each group's first (main) part.
GROUP_MAIN = {"sofa_set": "sofa", "bed_set": "bed", "tv_set": "cabinet", "desk_set": "desk",
               "desk_monitor": "desk", "counter_run": "counter", "dining_set": "table",
               "coffee_corner": "sofa", **{k: _ITEMS[k][0] for k in GROUPS if k in _ITEMS}}

# Room recipes: (group, probability), placed in order (large pieces first); probability 1 means
# mandatory (a bedroom without its bed is rejected).
RECIPES = {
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
TARGET_GROUPS = {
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
LANDMARKS = {"sofa", "bed", "table", "desk", "cabinet", "shelf", "wardrobe", "counter", "refrigerator",
              "bathtub", "sink", "tv_monitor", "divider", "toilet", "nightstand", "plant"}
_SAY = {"tv_monitor": "tv", "trash_can": "trash can", "living_room": "living room"}


def say(name: str) -> str:
    return _SAY.get(name, name.replace("_", " "))
