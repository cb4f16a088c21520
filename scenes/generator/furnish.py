"""Furnishing: placing groups with all the no-overlap / inside-room / doors-clear checks."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from scenes.generator.constants import OBJECT_MARGIN, PLACE_TRIES
from scenes.generator.geometry2d import aabb, corners, polys_overlap, q
from scenes.generator.layouts import Layout
from scenes.generator.recipes import GROUPS, RECIPES, Group, Part, cat, half_uv, rel_yaw
from scenes.scenario import Object, Room


class Furniture:
    def __init__(self, layout: Layout):
        self.layout = layout
        self.objects: list[Object] = []
        self.polys: list[list[tuple[float, float]]] = []
        self.stacked: list[bool] = []  # stands on another object (exempt from overlap tests)

    def _inside(self, poly, rect, clearance) -> bool:
        x0, y0, x1, y1 = rect
        return all(x0 + clearance - 1e-9 <= x <= x1 - clearance + 1e-9 and
                   y0 + clearance - 1e-9 <= y <= y1 - clearance + 1e-9 for x, y in poly)

    def free(self, poly, rect, clearance=0.0, margin=OBJECT_MARGIN) -> bool:
        if not self._inside(poly, rect, clearance):
            return False
        bx0, by0, bx1, by1 = aabb(poly)
        for z in self.layout.door_zones:
            zx0, zy0, zx1, zy1 = aabb(z)
            if bx0 < zx1 and zx0 < bx1 and by0 < zy1 and zy0 < by1:
                return False
        m = margin  # minimum gap to every other footprint on the floor
        for other, st in zip(self.polys, self.stacked):
            if st:
                continue
            qx0, qy0, qx1, qy1 = aabb(other)
            if bx0 < qx1 + m and qx0 < bx1 + m and by0 < qy1 + m and qy0 < by1 + m and polys_overlap(poly, other, m):
                return False
        return True

    def realise(self, group: Group, origin, e_u, e_v):
        """Group-frame parts -> (Object, footprint, stacked) in world, quantised."""
        base = math.degrees(math.atan2(e_u[1], e_u[0]))
        out = []
        for p in group.parts:
            x = origin[0] + p.u * e_u[0] + p.v * e_v[0]
            y = origin[1] + p.u * e_u[1] + p.v * e_v[1]
            yaw = (base + rel_yaw(p.kind, p.facing) + 180.0) % 360.0 - 180.0
            z = None if p.on is None else q(group.parts[p.on].size[2])
            obj = Object(category=cat(p.kind), center=[q(x), q(y)], size=[q(s) for s in p.size],
                         yaw_deg=q(yaw, 0.1), z=z)
            out.append((obj, corners(obj.center[0], obj.center[1], obj.size[0], obj.size[1], obj.yaw_deg),
                        p.on is not None, p.role, p.kind))
        return out

    def try_add(self, realised, rect, clearance_of, margin=OBJECT_MARGIN) -> list[int] | None:
        for k, (obj, poly, st, role, kind) in enumerate(realised):
            if st:
                continue
            if not self.free(poly, rect, clearance_of(kind), margin):
                return None
            for k2 in range(k):  # parts of the same group must not overlap either
                o2, q2, st2 = realised[k2][:3]
                if not st2 and polys_overlap(poly, q2, 0.0):
                    return None
        idx = []
        for obj, poly, st, role, kind in realised:
            idx.append(len(self.objects))
            self.objects.append(obj)
            self.polys.append(poly)
            self.stacked.append(st)
        return idx

    def place_on_wall(self, rng, group: Group, room: Room, side: int | None = None,
                      u0: float | None = None, tries=PLACE_TRIES,
                      clearance_of=lambda kind: 0.0) -> list[int] | None:
        rect = self.layout.interior(room)
        x0, y0, x1, y1 = rect
        sides = [((x0, y0), (1, 0), (0, 1), x1 - x0), ((x1, y1), (-1, 0), (0, -1), x1 - x0),
                 ((x0, y1), (0, -1), (1, 0), y1 - y0), ((x1, y0), (0, 1), (-1, 0), y1 - y0)]
        lo = min(p.u - half_uv(p)[0] for p in group.parts)
        hi = max(p.u + half_uv(p)[0] for p in group.parts)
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
            got = self.try_add(self.realise(group, o, e_u, e_v), rect, clearance_of)
            if got is not None:
                return got
        return None

    def place_open(self, rng, group: Group, room: Room, tries=PLACE_TRIES,
                   margin=OBJECT_MARGIN) -> list[int] | None:
        """The group in the open (every part ``group.clearance`` from the walls and ``margin`` from
        the other footprints); None if no try fits."""
        rect = self.layout.interior(room)
        x0, y0, x1, y1 = rect
        for _ in range(tries):
            rho = rng.uniform(0, 360) if group.free_yaw else 90.0 * int(rng.integers(4)) + rng.uniform(-8, 8)
            a = math.radians(rho)
            e_u, e_v = (math.cos(a), math.sin(a)), (-math.sin(a), math.cos(a))
            c = (rng.uniform(x0, x1), rng.uniform(y0, y1))
            got = self.try_add(self.realise(group, c, e_u, e_v), rect, lambda kind: group.clearance, margin)
            if got is not None:
                return got
        return None

    def place(self, rng, group: Group, room: Room) -> list[int] | None:
        if group.mode == "wall":
            return self.place_on_wall(rng, group, room)
        return self.place_open(rng, group, room)


def furnish_room(rng, furn: Furniture, room: Room, exclude: set[str], skip_groups: set[str] = frozenset(),
                  scale: float = 1.0) -> bool:
    """Places the room type's recipe; False if a mandatory piece (a bedroom's bed, ...) did not fit."""
    ok = True
    for name, prob in RECIPES[room.type]:
        if name in skip_groups or rng.random() >= prob * (scale if prob < 1.0 else 1.0):
            continue
        group = GROUPS[name](rng)
        if cat(group.parts[0].kind) in exclude:
            continue
        group.parts = _drop_parts(group.parts, exclude)
        if furn.place(rng, group, room) is None and prob >= 1.0:
            ok = False
    return ok


def _drop_parts(parts: list[Part], exclude: set[str]) -> list[Part]:
    keep = [k for k, p in enumerate(parts) if cat(p.kind) not in exclude
            and (p.on is None or cat(parts[p.on].kind) not in exclude)]
    remap = {k: i for i, k in enumerate(keep)}
    out = []
    for k in keep:
        p = dataclasses.replace(parts[k])
        if p.on is not None:
            p.on = remap[p.on]
        out.append(p)
    return out
