"""Families: occlusion and unknown_risk (occluder set-ups hiding the target from the start camera)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from scenes.generator.apartment import instruction, room_of
from scenes.generator.checks import (FOOTPRINT_UNREACHABLE, camera_pose, ground_truth, in_doorway, reject,
                                     rooms_reachable, scenario, seen, start_clear, view_open)
from scenes.generator.constants import (EXPOSED_MIN_FRACTION, HIDDEN_MAX_FRACTION, OCC_GEODESIC_RANGE, PLACE_TRIES,
                                        START_OCCLUDER_MIN, START_TRIES, VIS_SAMPLES, WALL_GAP)
from scenes.generator.furnish import Furniture, furnish_room
from scenes.generator.geometry2d import point_rect_distance, q
from scenes.generator.hazards import place_hazard
from scenes.generator.layouts import make_layout
from scenes.generator.recipes import GROUP_MAIN, RECIPES, Group, Part, against_wall, cat, half_uv, sample_size
from scenes.ground_truth import GroundTruth
from scenes.mesh import SceneRaycaster, scenario_mesh
from scenes.scenario import Pose2, Room, Scenario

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


def _place_setup(rng, furn: Furniture, room: Room, target: str, occ: str, setup: str) -> _Setup | None:
    t_kind = _OCC_TARGET_KIND[target]
    t_size = sample_size(rng, t_kind)
    o_size = sample_size(rng, occ)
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
        o = Part(occ, o_size, 0.0, 0.0, facing, role="occluder")
        ohu, ohv = half_uv(o)
        t = Part(t_kind, t_size, 0.0, 0.0, t_facing, role="target")
        thu, thv = half_uv(t)
        lat = max(0.0, ohu - thu - 0.05) * 0.8
        t.u = rng.uniform(-lat, lat)
        t.v = -(ohv + rng.uniform(0.05, 0.3) + thv)
        parts = [o, t]
        if target != "plant" and rng.random() < 0.3:  # a plant at one end of the occluder, target side
            pl = sample_size(rng, "big_plant")
            side = 1 if rng.random() < 0.5 else -1
            parts.append(Part("big_plant", pl, side * (ohu + 0.05 + pl[0] / 2), t.v, 90, role="occluder"))
        group = Group(parts, "open", clearance=0.0)
        rect = furn.layout.interior(room)
        x0, y0, x1, y1 = rect
        for _ in range(PLACE_TRIES):
            # Furniture mostly square to the room; a free-standing divider at any angle.
            rho = rng.uniform(0, 360) if occ == "divider" else 90.0 * int(rng.integers(4)) + rng.uniform(-25, 25)
            a = math.radians(rho)
            e_u, e_v = (math.cos(a), math.sin(a)), (-math.sin(a), math.cos(a))
            c = (rng.uniform(x0, x1), rng.uniform(y0, y1))
            realised = furn.realise(group, c, e_u, e_v)
            got = furn.try_add(realised, rect, lambda kind: 0.9 if kind == occ else 0.1)
            if got is not None:
                return _Setup(target=got[1], occluders=[got[0]] + got[2:], anchor=c,
                              toward_start=math.atan2(e_v[1], e_v[0]), spread_deg=35.0)
        return None
    if setup == "wall_gap":  # a sofa pulled away from the wall, the target in the gap behind it
        gap = rng.uniform(0.35, 0.6)
        o = Part(occ, o_size, 0.0, 0.0, 90.0, role="occluder")
        o.v = gap + o.size[1] / 2
        t = Part(t_kind, t_size, 0.0, 0.0, 90.0, role="target")
        thu, thv = half_uv(t)
        if 2 * thv > gap - 0.04:
            return None
        side = 1 if rng.random() < 0.5 else -1
        t.u = side * (o.size[0] / 2 - thu - rng.uniform(0.05, 0.3))
        t.v = WALL_GAP + thv + rng.uniform(0.0, gap - 2 * thv - 0.04)
        # The sofa stays clear of the side walls too: its ends are the way to the target.
        got = furn.place_on_wall(rng, Group([o, t], "wall"), room,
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
        o = Part(occ, o_size, gap0 + L / 2, vd, 90.0, role="occluder")
        t = Part(t_kind, t_size, 0.0, 0.0, t_facing if t_kind in ("cat", "backpack") else 90.0,
                  role="target")  # against the wall: back to it
        thu, thv = half_uv(t)
        ulo, uhi = gap0 + 0.15 + thu, gap0 + L - 0.1 - thu
        if uhi <= ulo or 2 * thv > vd - o_size[1] / 2 - 0.06:
            return None
        t.u = rng.uniform(ulo, uhi)
        t.v = WALL_GAP + thv + rng.uniform(0.0, min(0.15, vd - o_size[1] / 2 - 2 * thv - 0.06))
        mirror = rng.random() < 0.5
        if mirror:  # the nook in the other corner of that wall: flip u
            for p in (o, t):
                p.u = -p.u
        group = Group([o, t], "wall")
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
    o = against_wall(occ, o_size, role="occluder")
    t = Part(t_kind, t_size, 0.0, 0.0, 90.0 if t_kind != "cat" else float(rng.choice([90.0, 180.0])),
              role="target")
    thu, thv = half_uv(t)
    side = 1 if rng.random() < 0.5 else -1
    t.u = side * (half_uv(o)[0] + rng.uniform(0.03, 0.15) + thu)
    t.v = WALL_GAP + thv + rng.uniform(0.0, 0.1)
    got = furn.place_on_wall(rng, Group([o, t], "wall"), room)
    if got is None:
        return None
    ob = furn.objects[got[0]]
    front = math.radians(ob.yaw_deg + 90.0)
    # Along the wall away from the target (front + side * 90 deg), tilted into the room by alpha.
    alpha = math.radians(rng.uniform(15, 35))
    toward = front + side * (math.pi / 2 - alpha)
    return _Setup(target=got[1], occluders=[got[0]], anchor=tuple(ob.center), toward_start=toward,
                  spread_deg=10.0)


def _choose_occ_start(rng, sc: Scenario, gt: GroundTruth, furn: Furniture, setup: _Setup,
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
        if not (gt.grid.navigable & np.isfinite(gt.dist_to_success) & (gt.dist_to_success > 0)).any():
            return reject(FOOTPRINT_UNREACHABLE)  # nothing outside the success region reaches it
        return None
    for cell in rng.choice(cells, size=min(START_TRIES, len(cells)), replace=False):
        p = centers.reshape(-1, 2)[cell]
        xy = np.array([q(p[0]), q(p[1])])
        if not start_clear(xy, furn) or not gt.grid.is_navigable(xy):
            continue
        if min(point_rect_distance(xy, furn.polys[j]) for j in setup.occluders) < START_OCCLUDER_MIN:
            continue  # far enough back to see the occluder and its surroundings
        if in_doorway(xy, furn.layout):
            continue
        yaw = math.degrees(math.atan2(aim[1] - xy[1], aim[0] - xy[0])) + rng.uniform(-10, 10)
        start = Pose2(xy=[float(xy[0]), float(xy[1])], yaw_deg=q((yaw + 180.0) % 360.0 - 180.0, 1.0))
        if not view_open(rc_full, start):
            continue
        X_WC = camera_pose(start)
        visible = seen(rc_full, X_WC, t_pts, lambda h: h.instance_id == t_inst)
        if visible.mean() > HIDDEN_MAX_FRACTION:
            continue
        exposed = seen(rc_bare, X_WC, t_pts, lambda h: h.instance_id == 0)
        if exposed.mean() < EXPOSED_MIN_FRACTION:
            continue
        if not OCC_GEODESIC_RANGE[0] <= gt.geodesic_to_success(xy) <= OCC_GEODESIC_RANGE[1]:
            continue
        return start
    return None


def _sample_triangles(mesh, mask, n, rng) -> np.ndarray:
    tris = mesh.triangles[mask]
    v = mesh.vertices[tris]  # (T, 3, 3)
    area = 0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1)
    k = rng.choice(len(tris), size=n, p=area / area.sum())
    a, b = rng.random(n), rng.random(n)
    flip = a + b > 1
    a[flip], b[flip] = 1 - a[flip], 1 - b[flip]
    return v[k, 0] + a[:, None] * (v[k, 1] - v[k, 0]) + b[:, None] * (v[k, 2] - v[k, 0])


def gen_occlusion(rng, name: str, with_hazard: bool) -> Scenario | None:
    names = list(_OCC_TARGETS)
    w = np.array([_OCC_TARGETS[n] for n in names])
    target = names[int(rng.choice(len(names), p=w / w.sum()))]
    occ = str(rng.choice(_OCCLUDERS_FOR[target]))
    setup_kind = str(rng.choice(_SETUPS_FOR[occ]))
    layout = make_layout(rng, int(rng.integers(1, 4)), (4.5, 10.0), (12.0, 25.0),
                          single_types=_OCCLUDER_ROOMS[occ])
    if layout is None:
        return None
    rooms = [r for r in layout.rooms if r.type in _OCCLUDER_ROOMS[occ]]
    if not rooms:
        return None
    areas = np.array([(r.max[0] - r.min[0]) * (r.max[1] - r.min[1]) for r in rooms])
    room = rooms[int(rng.choice(len(rooms), p=areas / areas.sum()))]
    furn = Furniture(layout)
    setup = _place_setup(rng, furn, room, target, occ, setup_kind)
    if setup is None:
        return None
    occ_cat = cat(occ)
    for r in layout.rooms:
        skip = {g for g, _ in RECIPES[r.type] if GROUP_MAIN[g] == occ_cat} if r is room else set()
        if not furnish_room(rng, furn, r, exclude={target}, skip_groups=skip, scale=0.8 if r is room else 1.0):
            return None
    sc = scenario(name, target, layout, furn.objects)
    gt = ground_truth(sc)
    if not np.isfinite(gt.dist_to_success).any() or not rooms_reachable(gt, layout.rooms):
        return reject(FOOTPRINT_UNREACHABLE)
    mesh = scenario_mesh(sc)
    rc_full = SceneRaycaster(mesh)
    bare = scenario(name, target, layout, [furn.objects[setup.target]])
    rc_bare = SceneRaycaster(scenario_mesh(bare))
    t_pts = _sample_triangles(mesh, mesh.instance_ids == setup.target, VIS_SAMPLES, np.random.default_rng(0))
    start = _choose_occ_start(rng, sc, gt, furn, setup, rc_full, rc_bare, t_pts)
    if start is None:
        return None
    sc.start = start
    if with_hazard:
        sc = place_hazard(rng, sc, gt, furn, layout, rc_full, rc_bare, t_pts, setup.target)
        if sc is None:
            return None
    occ_obj = furn.objects[setup.occluders[0]]
    sc.instruction = instruction(rng, target, sc.objects, setup.target, room_of(layout.rooms, occ_obj.center),
                                  landmark_idx=setup.occluders[0])
    return sc
