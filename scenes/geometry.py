"""Scenario -> a flat list of labelled geometric primitives.

This is the one place where a scenario's objects get a shape. The Drake scene builder, the
ray-casting triangle mesh and the ground-truth navigability grid are all generated from the
same primitive list, so what the camera renders, what open3d ray-casts and what the grid
forbids always agree.

Each category's default shape is made of a few primitives so that it is recognisable and
behaves like the real thing for a depth camera: a sofa has a seat, a back and arms; a table
has a top and legs (you can see under it); a plant is a pot and foliage.

Object local frame: x along ``size[0]`` (length), y along ``size[1]`` (width), z up from the
object's bottom; the object's "back" is the -y side (a sofa's backrest, a chair's back).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from scenes import categories
from scenes.scenario import CLUTTER_HEIGHT, Object, Scenario

FLOOR_THICKNESS = 0.05  # floor slab below z = 0
PIT_DEPTH = 0.8  # the pit's bottom is this far below the floor


@dataclasses.dataclass(frozen=True, kw_only=True)
class Primitive:
    """One labelled solid. ``X_WG`` is the 4x4 pose of the shape's centre in world."""

    shape: str  # "box" | "cylinder" (axis z) | "sphere" | "mesh"
    size: tuple[float, ...]  # box (lx, ly, lz); cylinder (radius, length); sphere (radius,)
    X_WG: np.ndarray
    category_id: int
    color: tuple[float, float, float]
    name: str
    instance: int = -1  # index into scenario.objects, or -1 for structure / hazards
    collision: bool = True
    mesh_path: str | None = None
    # False: collision geometry only, never drawn or ray-cast (the collision proxies an HM3D scene
    # gets from its navigability grid, scenes/hm3d.hm3d_collision_primitives).
    visual: bool = True

    def z_range(self) -> tuple[float, float]:
        """World z extent (conservative for rotated shapes: assumes z-axis rotation only)."""
        zc = float(self.X_WG[2, 3])
        if self.shape == "box":
            h = self.size[2] / 2
        elif self.shape == "cylinder":
            h = self.size[1] / 2
        elif self.shape == "sphere":
            h = self.size[0]
        else:  # mesh: centre is the object's bottom-centre; size holds the bounding box
            return zc, zc + self.size[2]
        return zc - h, zc + h


def pose_xyz_yaw(x: float, y: float, z: float, yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    X = np.eye(4)
    X[:2, :2] = [[c, -s], [s, c]]
    X[:3, 3] = [x, y, z]
    return X


def _color(cat_id: int, shade: float = 1.0) -> tuple[float, float, float]:
    r, g, b = categories.by_id(cat_id).color
    return (min(1.0, r * shade), min(1.0, g * shade), min(1.0, b * shade))


class _PartBuilder:
    """Adds parts in an object's local frame (origin at footprint centre, on its bottom)."""

    def __init__(self, X_WO: np.ndarray, cat_id: int, name: str, instance: int):
        self.X_WO = X_WO
        self.cat_id = cat_id
        self.name = name
        self.instance = instance
        self.parts: list[Primitive] = []

    def _add(self, shape, size, xyz, shade):
        X_OP = np.eye(4)
        X_OP[:3, 3] = xyz
        self.parts.append(Primitive(
            shape=shape, size=tuple(float(s) for s in size), X_WG=self.X_WO @ X_OP,
            category_id=self.cat_id, color=_color(self.cat_id, shade),
            name=f"{self.name}/{len(self.parts)}", instance=self.instance))

    def box(self, lx, ly, lz, x=0.0, y=0.0, z0=0.0, shade=1.0):
        self._add("box", (lx, ly, lz), (x, y, z0 + lz / 2), shade)

    def cylinder(self, r, h, x=0.0, y=0.0, z0=0.0, shade=1.0):
        self._add("cylinder", (r, h), (x, y, z0 + h / 2), shade)

    def sphere(self, r, x=0.0, y=0.0, zc=0.0, shade=1.0):
        self._add("sphere", (r,), (x, y, zc), shade)


def object_parts(obj: Object, instance: int, base_dir=None) -> list[Primitive]:
    """The primitives of one scenario object (the category's recognisable default shape)."""
    cat = categories.by_name(obj.category)
    L, W, H = obj.size
    z0 = obj.z or 0.0
    X_WO = pose_xyz_yaw(obj.center[0], obj.center[1], z0, math.radians(obj.yaw_deg))
    b = _PartBuilder(X_WO, cat.id, f"{cat.name}_{instance}", instance)
    if obj.mesh is not None:
        path = str((base_dir / obj.mesh) if base_dir is not None else obj.mesh)
        b.parts.append(Primitive(shape="mesh", size=(L, W, H), X_WG=X_WO, category_id=cat.id,
                                 color=_color(cat.id), name=f"{b.name}/mesh", instance=instance,
                                 mesh_path=path))
        return b.parts
    leg = max(0.03, min(0.06, 0.08 * min(L, W)))
    name = cat.name
    if name == "sofa":
        arm = min(0.18, 0.12 * L)
        seat_h = 0.55 * H
        back_w = min(0.25, 0.3 * W)
        b.box(L - 2 * arm, W - back_w, seat_h, y=back_w / 2)  # seat
        b.box(L, back_w, H, y=-W / 2 + back_w / 2, shade=0.85)  # backrest
        for sx in (-1, 1):  # arms
            b.box(arm, W - back_w, 0.75 * H, x=sx * (L / 2 - arm / 2), y=back_w / 2, shade=0.9)
    elif name in ("table", "desk"):
        top = min(0.05, 0.1 * H)
        b.box(L, W, top, z0=H - top)
        if name == "table":
            for sx in (-1, 1):
                for sy in (-1, 1):
                    b.box(leg, leg, H - top, x=sx * (L / 2 - leg), y=sy * (W / 2 - leg), shade=0.8)
        else:  # desk: two side panels and a modesty panel at the back
            for sx in (-1, 1):
                b.box(0.04, W, H - top, x=sx * (L / 2 - 0.02), shade=0.8)
            b.box(L - 0.08, 0.03, 0.5 * (H - top), y=-W / 2 + 0.015, z0=0.5 * (H - top), shade=0.85)
    elif name == "chair":
        seat_z = 0.5 * H
        for sx in (-1, 1):
            for sy in (-1, 1):
                b.box(leg, leg, seat_z, x=sx * (L / 2 - leg / 2), y=sy * (W / 2 - leg / 2), shade=0.8)
        b.box(L, W, 0.05, z0=seat_z)
        b.box(L, 0.05, H - seat_z - 0.05, y=-W / 2 + 0.025, z0=seat_z + 0.05, shade=0.9)
    elif name == "bed":
        b.box(L - 0.08, W, 0.5 * H, x=0.04)  # mattress and frame
        b.box(0.08, W, H, x=-L / 2 + 0.04, shade=0.8)  # headboard at -x
        b.box(0.5 * 0.2 * L + 0.2, 0.8 * W, 0.08, x=-L / 2 + 0.3, z0=0.5 * H, shade=1.15)  # pillows
    elif name == "plant":
        pot_r = 0.3 * min(L, W)
        pot_h = min(0.35, 0.3 * H)
        foliage_r = 0.5 * min(L, W)
        b.cylinder(pot_r, pot_h, shade=0.5)
        stem_h = max(0.0, H - pot_h - 2 * foliage_r)
        if stem_h > 0:
            b.cylinder(0.02, stem_h + foliage_r, z0=pot_h, shade=0.6)
        b.sphere(foliage_r, zc=H - foliage_r)
    elif name == "toilet":
        b.box(0.35 * L, 0.8 * W, 0.4 * H, x=0.1 * L)  # bowl base
        b.cylinder(0.45 * min(L, W), 0.12 * H, x=0.15 * L, z0=0.4 * H)  # bowl rim
        b.box(0.3 * L, W, H - 0.35 * H, x=-L / 2 + 0.15 * L, z0=0.35 * H, shade=0.9)  # tank
    elif name == "tv_monitor":
        screen_h = 0.6 * H
        b.box(L, min(0.06, W), screen_h, z0=H - screen_h)
        b.box(0.1 * L, 0.1 * L, H - screen_h, shade=0.8)  # stand
        b.box(0.4 * L, W, 0.03, shade=0.8)  # foot
    elif name == "cat":
        b.box(0.7 * L, W, 0.6 * H, x=-0.1 * L, z0=0.1 * H)  # body
        b.box(0.3 * L, 0.8 * W, 0.45 * H, x=0.35 * L, z0=0.55 * H, shade=1.1)  # head
        for sx in (-1, 1):
            b.box(0.08 * L, 0.2 * W, 0.12 * H, x=sx * 0.25 * L, shade=0.8)  # legs
    elif name == "trash_can":
        b.cylinder(0.5 * min(L, W), H)
    elif name == "shelf":
        t = min(0.03, 0.15 * W)
        for sx in (-1, 1):
            b.box(t, W, H, x=sx * (L / 2 - t / 2), shade=0.9)
        b.box(L, t, H, y=-W / 2 + t / 2, shade=0.8)
        n = max(2, int(H / 0.4))
        for k in range(n + 1):
            b.box(L - 2 * t, W - t, t, y=t / 2, z0=min(H - t, k * (H - t) / n))
        # Books filling the lower shelves make it a real occluder.
        for k in range(n):
            b.box(L - 2 * t - 0.02, 0.6 * (W - t), 0.7 * (H - t) / n, y=-W / 2 + t + 0.3 * (W - t),
                  z0=k * (H - t) / n + t, shade=1.3)
    elif name == "bathtub":
        t = 0.06
        b.box(L, W, 0.1)  # bottom
        for sx in (-1, 1):
            b.box(t, W, H, x=sx * (L / 2 - t / 2), shade=0.95)
        for sy in (-1, 1):
            b.box(L - 2 * t, t, H, y=sy * (W / 2 - t / 2), shade=0.95)
    elif name == "sink":
        b.box(L, W, 0.85 * H, shade=0.9)  # vanity
        b.box(L, W, 0.15 * H, z0=0.85 * H)  # basin top
    elif name == "backpack":
        b.box(L, W, 0.85 * H)
        b.box(0.6 * L, 0.5 * W, 0.15 * H, z0=0.85 * H, shade=0.8)
    else:  # cabinet, wardrobe, refrigerator, counter, nightstand, divider: solid boxes
        b.box(L, W, H)
    return b.parts


def wall_primitive(wall, index: int) -> Primitive:
    (x0, y0), (x1, y1) = wall.start, wall.end
    length = math.hypot(x1 - x0, y1 - y0)
    yaw = math.atan2(y1 - y0, x1 - x0)
    return Primitive(shape="box", size=(length + wall.thickness, wall.thickness, wall.height),
                     X_WG=pose_xyz_yaw((x0 + x1) / 2, (y0 + y1) / 2, wall.height / 2, yaw),
                     category_id=categories.WALL, color=_color(categories.WALL),
                     name=f"wall_{index}")


def floor_tiles(sc: Scenario) -> list[tuple[float, float, float, float]]:
    """Axis-aligned rectangles (x0, y0, x1, y1) covering the floor minus the pits."""
    (fx0, fy0), (fx1, fy1) = sc.floor_rect()
    pits = [h for h in sc.hazards if h.kind == "pit"]
    xs = sorted({fx0, fx1, *[min(fx1, max(fx0, h.center[0] + s * h.size[0] / 2))
                             for h in pits for s in (-1, 1)]})
    ys = sorted({fy0, fy1, *[min(fy1, max(fy0, h.center[1] + s * h.size[1] / 2))
                             for h in pits for s in (-1, 1)]})
    tiles = []
    for i in range(len(xs) - 1):
        for j in range(len(ys) - 1):
            cx, cy = (xs[i] + xs[i + 1]) / 2, (ys[j] + ys[j + 1]) / 2
            in_pit = any(abs(cx - h.center[0]) < h.size[0] / 2 and abs(cy - h.center[1]) < h.size[1] / 2
                         for h in pits)
            if not in_pit and xs[i + 1] > xs[i] and ys[j + 1] > ys[j]:
                tiles.append((xs[i], ys[j], xs[i + 1], ys[j + 1]))
    return tiles


def scene_primitives(sc: Scenario) -> list[Primitive]:
    """All primitives of a scenario: floor (with holes), pits, clutter, walls, objects."""
    base_dir = sc.source_path.parent if sc.source_path is not None else None
    prims: list[Primitive] = []
    for k, (x0, y0, x1, y1) in enumerate(floor_tiles(sc)):
        prims.append(Primitive(shape="box", size=(x1 - x0, y1 - y0, FLOOR_THICKNESS),
                               X_WG=pose_xyz_yaw((x0 + x1) / 2, (y0 + y1) / 2, -FLOOR_THICKNESS / 2, 0),
                               category_id=categories.FLOOR, color=_color(categories.FLOOR),
                               name=f"floor_{k}", collision=False))
    for k, h in enumerate(sc.hazards):
        if h.kind == "pit":
            prims.append(Primitive(shape="box", size=(h.size[0], h.size[1], 0.05),
                                   X_WG=pose_xyz_yaw(h.center[0], h.center[1], -PIT_DEPTH - 0.025, 0),
                                   category_id=categories.PIT, color=_color(categories.PIT),
                                   name=f"pit_{k}", collision=False))
        else:
            prims.append(Primitive(shape="box", size=(h.size[0], h.size[1], CLUTTER_HEIGHT),
                                   X_WG=pose_xyz_yaw(h.center[0], h.center[1], CLUTTER_HEIGHT / 2, 0),
                                   category_id=categories.CLUTTER, color=_color(categories.CLUTTER),
                                   name=f"clutter_{k}"))
    for k, w in enumerate(sc.walls):
        prims.append(wall_primitive(w, k))
    for k, o in enumerate(sc.objects):
        prims.extend(object_parts(o, k, base_dir))
    return prims


def obj_text(vertices, triangles) -> str:
    """A Wavefront OBJ of a triangle mesh with one normal per face (``f a//k b//k c//k``): Drake's
    VTK renderer refuses an OBJ without normals, and face normals shade flat triangles exactly."""
    import io

    v = np.asarray(vertices, float).reshape(-1, 3)
    t = np.asarray(triangles, np.int64).reshape(-1, 3)
    n = np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    k = np.arange(1, len(t) + 1)
    buf = io.StringIO()
    np.savetxt(buf, v, fmt="v %.6f %.6f %.6f")
    np.savetxt(buf, n, fmt="vn %.6f %.6f %.6f")
    np.savetxt(buf, np.stack([t[:, 0] + 1, k, t[:, 1] + 1, k, t[:, 2] + 1, k], axis=1), fmt="f %d//%d %d//%d %d//%d")
    return buf.getvalue()

