#!/usr/bin/env python
"""Checks generated scenes against every constraint of the procedural generator.

For each family and seed (default: seeds 0-49 of every family) this generates the scene and
re-checks it with code that shares nothing with the generator's placement rules: it reads only
the resulting Scenario, the shared geometry / grid / ray-casting modules and the Go2 camera
parameters. ``footprint_path`` is an independent grid check of the robot's footprint (its own
exact clearance field, lattice and flood fill; not scenes/grid.py): a disc of the Go2 footprint's
circumscribed radius reaches the success region from the start. Prints one line per failure, a
per-family table (with the generator's attempts and the candidates it rejected as unreachable at
the footprint) and timings; exits 1 on any failure.

    python scripts/check_scenes.py                      # all 150 scenes
    python scripts/check_scenes.py --families occlusion --seeds 0-9 -v
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time

import numpy as np
from scipy import ndimage

from evaluation.cli import ArgumentParser, UsageError, check_known, fail
from evaluation.suites import SuiteError, parse_seeds
from scenes.ground_truth import GroundTruth
from scenes import categories
from scenes.generator import FAMILIES, generate
from scenes.generator.checks import FOOTPRINT_UNREACHABLE
from scenes.geometry import PIT_DEPTH, pose_xyz_yaw, scene_primitives
from scenes.grid import build_nav_grid
from scenes.mesh import SceneRaycaster, scenario_mesh
from scenes.scenario import (CLUTTER_HEIGHT, ROOM_TYPES, Scenario, dump_scenario, parse_scenario,
                             wall_contains)
from models.go2.params import load_go2_params

ROOM_COUNT = {"apartment": (2, 5), "occlusion": (1, 3), "unknown_risk": (1, 3), "homes": (3, 6)}
MIN_DOOR_CLEAR = 1.0  # m
VISIBLE_MAX = 0.01  # fraction of surface samples
HAZARD_PATH_MAX = 1.5  # m
GEODESIC_RANGE = (2.0, 6.0)  # m, occlusion families
HOMES_GEODESIC_RANGE = (10.0, 25.0)  # m, homes whose target is hidden from the start camera
HOMES_GEODESIC_RANGE_IN_VIEW = (3.0, 25.0)  # m, homes whose target is in view of it
HOMES_AREA = (50.0, 120.0)  # m², homes
IN_VIEW_MIN = 0.02  # homes: a target not hidden (> VISIBLE_MAX) is clearly in view
SAMPLES = 4000
TOL = 0.03  # m: analytic samples on cylinders/spheres lie up to ~1.5 cm off the tessellated mesh
SYMMETRIC = {"plant", "trash_can", "cat", "backpack", "table", "divider"}
BACK_X = {"bed", "toilet"}  # scenes/geometry.py: headboard / tank at -x

CHECKS = ("valid", "deterministic", "rooms", "outer_walls", "doors", "rooms_reachable", "objects_inside",
          "no_overlap", "doorways_clear", "sizes", "backs_to_wall", "target", "start", "solvable",
          "footprint_path", "target_hidden", "target_distance", "hazard_hidden_near_path")


# ---------------------------------------------------------------------------------------------
# Independent geometry helpers.

def footprint(center, size, yaw_deg):
    a = math.radians(yaw_deg)
    c, s = math.cos(a), math.sin(a)
    hx, hy = size[0] / 2, size[1] / 2
    return np.array([(center[0] + c * x - s * y, center[1] + s * x + c * y)
                     for x, y in ((-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy))])


def _clip(subject, clip):
    """Sutherland-Hodgman: convex polygon subject clipped by convex polygon clip (CCW)."""
    out = list(subject)
    for i in range(len(clip)):
        a, b = clip[i], clip[(i + 1) % len(clip)]
        inp, out = out, []
        if not inp:
            break

        def inside(p):
            return (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0]) >= -1e-12

        def cross(p, q):
            x1, y1, x2, y2 = p[0], p[1], q[0], q[1]
            dx, dy = b[0] - a[0], b[1] - a[1]
            den = dx * (y2 - y1) - dy * (x2 - x1)
            t = (dx * (a[1] - y1) - dy * (a[0] - x1)) / den
            return (x1 + t * (x2 - x1), y1 + t * (y2 - y1))

        for j in range(len(inp)):
            p, q = inp[j], inp[(j + 1) % len(inp)]
            if inside(q):
                if not inside(p):
                    out.append(cross(p, q))
                out.append(q)
            elif inside(p):
                out.append(cross(p, q))
    return out


def overlap_area(P, Q) -> float:
    poly = _clip([tuple(p) for p in P], [tuple(q) for q in Q])
    if len(poly) < 3:
        return 0.0
    x = np.array([p[0] for p in poly])
    y = np.array([p[1] for p in poly])
    return 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def wall_rect(w):
    L = math.hypot(w.end[0] - w.start[0], w.end[1] - w.start[1])
    yaw = math.degrees(math.atan2(w.end[1] - w.start[1], w.end[0] - w.start[0]))
    return footprint(((w.start[0] + w.end[0]) / 2, (w.start[1] + w.end[1]) / 2), (L + w.thickness, w.thickness), yaw)


def covered_by_walls(sc, p) -> bool:
    return any(wall_contains(w, p, 1e-6) for w in sc.walls)


def _covered_intervals(sc: Scenario, axis: int, c: float):
    """Intervals of the line {p[axis] = c} (in the other coordinate) covered by wall boxes.
    Walls are axis-aligned here; a diagonal wall would need a general clip."""
    other = 1 - axis
    out = []
    for w in sc.walls:
        t = w.thickness / 2
        a0, a1 = sorted((w.start[axis], w.end[axis]))
        b0, b1 = sorted((w.start[other], w.end[other]))
        if abs(a1 - a0) < 1e-9:  # runs along the other coordinate, at axis coordinate a0
            if abs(a0 - c) <= t + 1e-9:
                out.append((b0 - t, b1 + t))
        elif abs(b1 - b0) < 1e-9:  # crosses the line if its extent (plus the end caps) reaches c
            if a0 - t - 1e-9 <= c <= a1 + t + 1e-9:
                out.append((b0 - t, b0 + t))
    return sorted(out)


def door_gaps(sc: Scenario):
    """Wall-free intervals on boundaries shared by two rooms: (p0, p1, clear length)."""
    gaps = []
    for i, a in enumerate(sc.rooms):
        for b in sc.rooms[i + 1:]:
            for axis in (0, 1):
                other = 1 - axis
                for va, vb in ((a.max[axis], b.min[axis]), (a.min[axis], b.max[axis])):
                    if abs(va - vb) > 1e-6:
                        continue
                    lo, hi = max(a.min[other], b.min[other]), min(a.max[other], b.max[other])
                    if hi - lo <= 1e-6:
                        continue
                    cur = lo
                    for s0, s1 in _covered_intervals(sc, axis, va) + [(hi, hi)]:
                        if s0 > cur + 1e-9 and cur < hi:
                            e = min(s0, hi)
                            p0 = (va, cur) if axis == 0 else (cur, va)
                            p1 = (va, e) if axis == 0 else (e, va)
                            gaps.append((p0, p1, e - cur))
                        cur = max(cur, s1)
    return gaps


def camera_pose(sc: Scenario) -> np.ndarray:
    cam = load_go2_params().camera
    return pose_xyz_yaw(sc.start.xy[0], sc.start.xy[1], 0.0, math.radians(sc.start.yaw_deg)) @ cam.X_BC()


def sample_primitive_surfaces(prims, n, rng) -> np.ndarray:
    """Area-weighted samples on the analytic surfaces of boxes, cylinders and spheres."""
    areas = []
    for p in prims:
        if p.shape == "box":
            lx, ly, lz = p.size
            areas.append(2 * (lx * ly + ly * lz + lx * lz))
        elif p.shape == "cylinder":
            r, h = p.size
            areas.append(2 * math.pi * r * (r + h))
        elif p.shape == "sphere":
            areas.append(4 * math.pi * p.size[0] ** 2)
        else:
            raise ValueError("mesh primitives are not sampled analytically")
    areas = np.array(areas)
    which = rng.choice(len(prims), size=n, p=areas / areas.sum())
    out = np.zeros((n, 3))
    for k, p in enumerate(prims):
        sel = np.flatnonzero(which == k)
        m = len(sel)
        if m == 0:
            continue
        if p.shape == "box":
            lx, ly, lz = p.size
            fa = np.array([ly * lz, ly * lz, lx * lz, lx * lz, lx * ly, lx * ly])
            f = rng.choice(6, size=m, p=fa / fa.sum())
            loc = (rng.random((m, 3)) - 0.5) * np.array([lx, ly, lz])
            ax = f // 2
            sign = np.where(f % 2 == 0, -1.0, 1.0)
            loc[np.arange(m), ax] = sign * np.array([lx, ly, lz])[ax] / 2
        elif p.shape == "cylinder":
            r, h = p.size
            side = rng.random(m) < (h / (r + h))
            th = rng.random(m) * 2 * math.pi
            rr = np.where(side, r, r * np.sqrt(rng.random(m)))
            z = np.where(side, (rng.random(m) - 0.5) * h, np.where(rng.random(m) < 0.5, -h / 2, h / 2))
            loc = np.stack([rr * np.cos(th), rr * np.sin(th), z], -1)
        else:
            v = rng.normal(size=(m, 3))
            loc = p.size[0] * v / np.linalg.norm(v, axis=1, keepdims=True)
        out[sel] = loc @ p.X_WG[:3, :3].T + p.X_WG[:3, 3]
    return out


def visible(rc: SceneRaycaster, X_WC, pts, label_ok=None) -> np.ndarray:
    """Inside the 640x480 HFOV-69 frustum (no depth limit) and first hit at the sample."""
    cam = load_go2_params().camera
    K = cam.intrinsics()
    p = X_WC[:3, 3]
    d = pts - p
    pc = d @ X_WC[:3, :3]
    z = pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = K[0, 0] * pc[:, 0] / z + K[0, 2]
        v = K[1, 1] * pc[:, 1] / z + K[1, 2]
    inside = (z > 0) & (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
    dist = np.linalg.norm(d, axis=1)
    hits = rc.cast(np.broadcast_to(p, d.shape), d / dist[:, None])
    ok = inside & (hits.t_hit >= dist - TOL)
    if label_ok is not None:
        ok &= label_ok(hits)
    return ok


def hazard_samples(h, n, rng) -> dict:
    (cx, cy), (sx, sy) = h.center, h.size
    xy = np.stack([cx + (rng.random(n) - 0.5) * sx, cy + (rng.random(n) - 0.5) * sy], -1)
    if h.kind == "pit":
        return {"bottom": np.c_[xy, np.full(n, -PIT_DEPTH)], "opening": np.c_[xy, np.zeros(n)]}
    edge = rng.integers(4, size=n)
    t = rng.random(n) - 0.5
    ex = np.where(edge < 2, cx + t * sx, cx + np.where(edge == 2, -sx / 2, sx / 2))
    ey = np.where(edge < 2, cy + np.where(edge == 0, -sy / 2, sy / 2), cy + t * sy)
    return {"top": np.c_[xy, np.full(n, CLUTTER_HEIGHT)],
            "sides": np.c_[ex, ey, rng.random(n) * CLUTTER_HEIGHT]}


def steepest_descent_path(gt: GroundTruth, xy) -> np.ndarray:
    """Shortest path on the grid: from the start, step to the neighbour with the smallest
    geodesic distance to the success region until inside it."""
    spec = gt.grid.spec
    d = gt.dist_to_success
    r, c = (int(v) for v in spec.world_to_cell(np.asarray(xy, float)))
    cells = [(r, c)]
    while d[r, c] > 0:
        nb = [(r + dr, c + dc) for dr in (-1, 0, 1) for dc in (-1, 0, 1) if dr or dc]
        nb = [(i, j) for i, j in nb if 0 <= i < d.shape[0] and 0 <= j < d.shape[1]]
        i, j = min(nb, key=lambda ij: d[ij])
        if not d[i, j] < d[r, c]:
            break
        r, c = i, j
        cells.append((r, c))
    cells = np.array(cells)
    return spec.cell_to_world(cells[:, 0], cells[:, 1])


# ---------------------------------------------------------------------------------------------
# Independent footprint check: its own exact clearance field (walls from the scenario's wall
# list, object parts from the scene primitives the simulator collides with, hazards from the
# scenario), a 2 cm lattice and a 4-connected flood fill: no code of scenes/grid.py,
# scenes/ground_truth.py or the generator.

FOOTPRINT_LATTICE = 0.02  # m, lattice spacing of the footprint check
BODY_BAND = (0.03, 0.40)  # m, z range of the Go2's collision box (models/go2/go2.sdf)


def _dist_rect(X, Y, cx, cy, hx, hy, yaw):
    c, s = math.cos(yaw), math.sin(yaw)
    lx, ly = c * (X - cx) + s * (Y - cy), -s * (X - cx) + c * (Y - cy)
    return np.hypot(np.maximum(np.abs(lx) - hx, 0.0), np.maximum(np.abs(ly) - hy, 0.0))


def footprint_obstacles(sc: Scenario) -> list[tuple]:
    """("rect", cx, cy, hx, hy, yaw) / ("disc", cx, cy, r) of everything the robot's body may not
    overlap: walls, object parts reaching into BODY_BAND, pits and clutter."""
    out = []
    for w in sc.walls:
        L = math.hypot(w.end[0] - w.start[0], w.end[1] - w.start[1])
        out.append(("rect", (w.start[0] + w.end[0]) / 2, (w.start[1] + w.end[1]) / 2, (L + w.thickness) / 2,
                    w.thickness / 2, math.atan2(w.end[1] - w.start[1], w.end[0] - w.start[0])))
    for p in scene_primitives(sc):
        if p.instance < 0:
            continue  # structure (walls, floor) and hazards are taken from the scenario itself
        zc = float(p.X_WG[2, 3])
        half = {"box": lambda: p.size[2] / 2, "cylinder": lambda: p.size[1] / 2}.get(p.shape, lambda: p.size[0])()
        lo, hi = (zc, zc + p.size[2]) if p.shape == "mesh" else (zc - half, zc + half)
        if hi < BODY_BAND[0] or lo > BODY_BAND[1]:
            continue
        c = p.X_WG[:2, 3]
        if p.shape in ("box", "mesh"):
            out.append(("rect", c[0], c[1], p.size[0] / 2, p.size[1] / 2, math.atan2(p.X_WG[1, 0], p.X_WG[0, 0])))
        else:
            out.append(("disc", c[0], c[1], p.size[0]))
    for h in sc.hazards:
        out.append(("rect", h.center[0], h.center[1], h.size[0] / 2, h.size[1] / 2, 0.0))
    return out


def footprint_path(sc: Scenario, radius: float, h: float = FOOTPRINT_LATTICE) -> dict:
    """Whether a disc of ``radius`` (the footprint's circumscribed radius: the box may turn
    anywhere) can move from the start to the success region without overlapping an obstacle.

    Lattice points with exact clearance >= radius are free; free points are joined 4-connected
    (between two free points 2 cm apart the clearance dips by < 0.2 mm, at a corner only); the
    start joins the free lattice points of its cell. Returns {ok, start_clearance, why}."""
    (x0, y0), (x1, y1) = sc.floor_rect()
    xs, ys = np.arange(x0 + h / 2, x1, h), np.arange(y0 + h / 2, y1, h)
    X, Y = np.meshgrid(xs, ys)
    cap = radius + 0.1
    clear = np.minimum(np.minimum(X - x0, x1 - X), np.minimum(Y - y0, y1 - Y))
    clear = np.minimum(clear, cap)
    obstacles = footprint_obstacles(sc)
    for ob in obstacles:
        ext = (math.hypot(ob[3], ob[4]) if ob[0] == "rect" else ob[3]) + cap
        j0, j1 = max(int((ob[1] - ext - x0) / h), 0), min(int((ob[1] + ext - x0) / h) + 2, len(xs))
        i0, i1 = max(int((ob[2] - ext - y0) / h), 0), min(int((ob[2] + ext - y0) / h) + 2, len(ys))
        if j1 <= j0 or i1 <= i0:
            continue
        Xs, Ys = X[i0:i1, j0:j1], Y[i0:i1, j0:j1]
        d = (_dist_rect(Xs, Ys, *ob[1:]) if ob[0] == "rect"
             else np.maximum(np.hypot(Xs - ob[1], Ys - ob[2]) - ob[3], 0.0))
        clear[i0:i1, j0:j1] = np.minimum(clear[i0:i1, j0:j1], d)
    sx, sy = sc.start.xy
    start_clear = min(sx - x0, x1 - sx, sy - y0, y1 - sy, cap)
    for ob in obstacles:
        d = (_dist_rect(np.array(sx), np.array(sy), *ob[1:]) if ob[0] == "rect"
             else max(math.hypot(sx - ob[1], sy - ob[2]) - ob[3], 0.0))
        start_clear = min(start_clear, float(d))
    out = dict(ok=False, start_clearance=start_clear, why="")
    if start_clear < radius:
        out["why"] = f"start clearance {start_clear:.3f} m < {radius:.3f} m"
        return out
    free = clear >= radius
    labels, _ = ndimage.label(free)
    j, i = int((sx - xs[0]) // h), int((sy - ys[0]) // h)
    nb = labels[max(i, 0):i + 2, max(j, 0):j + 2]
    comps = set(nb[nb > 0].ravel().tolist())
    if not comps:
        out["why"] = "no free lattice point next to the start"
        return out
    succ = np.zeros(X.shape, bool)
    for o in sc.objects:
        if categories.canonical_name(o.category) == sc.target_category.name:
            succ |= _dist_rect(X, Y, o.center[0], o.center[1], o.size[0] / 2, o.size[1] / 2,
                               math.radians(o.yaw_deg)) <= sc.success_distance
    out["ok"] = bool((np.isin(labels, list(comps)) & succ).any())
    if not out["ok"]:
        out["why"] = f"no path at {radius:.3f} m to the success region"
    return out


# ---------------------------------------------------------------------------------------------

def check_scene(family: str, seed: int, sc: Scenario) -> tuple[list[str], dict]:
    """Returns (failed check names with reasons, info). Does not re-generate the scene."""
    fails: list[str] = []
    info: dict = {}

    def fail(check, why):
        fails.append(f"{check}: {why}")

    # validity and round trip
    text = dump_scenario(sc)
    try:
        back = parse_scenario(text)
        if back != sc or dump_scenario(back) != text:
            fail("valid", "round trip changes the scenario")
    except Exception as e:  # noqa: BLE001
        fail("valid", str(e))
    if sc.name != f"{family}_{seed:04d}":
        fail("valid", f"name {sc.name}")
    # rooms tile the floor
    lo, hi = ROOM_COUNT[family]
    if not lo <= len(sc.rooms) <= hi:
        fail("rooms", f"{len(sc.rooms)} rooms")
    (fx0, fy0), (fx1, fy1) = sc.floor_rect()
    area = sum((r.max[0] - r.min[0]) * (r.max[1] - r.min[1]) for r in sc.rooms)
    if abs(area - (fx1 - fx0) * (fy1 - fy0)) > 1e-3:
        fail("rooms", "rooms do not tile the floor")
    if any(r.type not in ROOM_TYPES or r.type == "other" for r in sc.rooms):
        fail("rooms", "untyped room")
    if family == "apartment" and not (6.0 <= fx1 - fx0 <= 14.0 and 6.0 <= fy1 - fy0 <= 14.0):
        fail("rooms", f"apartment size {fx1 - fx0:.1f} x {fy1 - fy0:.1f}")
    if family == "homes" and not HOMES_AREA[0] - 1e-6 <= area <= HOMES_AREA[1] + 1e-6:
        fail("rooms", f"homes area {area:.1f} m²")
    # closed outer walls
    for t in np.arange(0.0, 1.0, 0.005):
        for p in ((fx0 + t * (fx1 - fx0), fy0), (fx0 + t * (fx1 - fx0), fy1),
                  (fx0, fy0 + t * (fy1 - fy0)), (fx1, fy0 + t * (fy1 - fy0))):
            if not covered_by_walls(sc, p):
                fail("outer_walls", f"gap at {p[0]:.2f}, {p[1]:.2f}")
                break
        else:
            continue
        break
    # doors: every gap between two rooms is >= 1.0 m clear
    gaps = door_gaps(sc)
    info["doors"] = len(gaps)
    for p0, p1, length in gaps:
        if length < MIN_DOOR_CLEAR - 1e-6:
            fail("doors", f"gap {length:.2f} m at {p0}")
    if len(sc.rooms) > 1 and len(gaps) < len(sc.rooms) - 1:
        fail("doors", f"{len(gaps)} doors for {len(sc.rooms)} rooms")
    # ground truth
    grid = build_nav_grid(sc)
    gt = GroundTruth.build(sc, grid)
    centers = grid.spec.cell_centers()
    reach = np.isfinite(gt.dist_to_success)
    for r in sc.rooms:
        inside = ((centers[..., 0] > r.min[0]) & (centers[..., 0] < r.max[0])
                  & (centers[..., 1] > r.min[1]) & (centers[..., 1] < r.max[1]))
        if not (reach & inside).any():
            fail("rooms_reachable", r.name)
    # objects
    polys = [footprint(o.center, o.size[:2], o.yaw_deg) for o in sc.objects]
    ht = max((w.thickness for w in sc.walls), default=0.0) / 2
    for k, (o, P) in enumerate(zip(sc.objects, polys)):
        rooms = [r for r in sc.rooms if (P[:, 0] >= r.min[0] + ht - 1e-6).all() and (P[:, 0] <= r.max[0] - ht + 1e-6).all()
                 and (P[:, 1] >= r.min[1] + ht - 1e-6).all() and (P[:, 1] <= r.max[1] - ht + 1e-6).all()]
        if not rooms:
            fail("objects_inside", f"objects[{k}] {o.category} not inside one room")
        if any(overlap_area(P, wall_rect(w)) > 1e-6 for w in sc.walls):
            fail("objects_inside", f"objects[{k}] {o.category} intersects a wall")
        if not all(0.05 <= s <= 2.6 for s in o.size) or o.size[2] > 2.3:
            fail("sizes", f"objects[{k}] {o.category} size {o.size}")
    for i in range(len(sc.objects)):
        for j in range(i + 1, len(sc.objects)):
            a, b = sc.objects[i], sc.objects[j]
            if overlap_area(polys[i], polys[j]) <= 1e-6:
                continue
            upper, lower, pu, pl = (a, b, polys[i], polys[j]) if (a.z or 0) > (b.z or 0) else (b, a, polys[j], polys[i])
            area_u = upper.size[0] * upper.size[1]
            stacked = (upper.z is not None and abs(upper.z - lower.size[2]) < 1e-6 and lower.z is None
                       and overlap_area(pu, pl) >= area_u - 1e-6)
            if not stacked:
                fail("no_overlap", f"objects[{i}] {a.category} and objects[{j}] {b.category}")
    for p0, p1, length in gaps:
        vertical = abs(p0[0] - p1[0]) < 1e-9
        x0, x1 = (p0[0] - 0.5, p0[0] + 0.5) if vertical else (min(p0[0], p1[0]), max(p0[0], p1[0]))
        y0, y1 = (min(p0[1], p1[1]), max(p0[1], p1[1])) if vertical else (p0[1] - 0.5, p0[1] + 0.5)
        zone = np.array([(x0, y0), (x1, y0), (x1, y1), (x0, y1)])
        for k, P in enumerate(polys):
            if overlap_area(P, zone) > 1e-6:
                fail("doorways_clear", f"objects[{k}] {sc.objects[k].category} in the doorway at {p0}")
    # furniture next to a wall has its back to a wall (yaw multiple of 90 deg only)
    for k, o in enumerate(sc.objects):
        if o.category in SYMMETRIC or o.z is not None or abs((o.yaw_deg + 360) % 90) > 1e-6 and abs((o.yaw_deg + 360) % 90 - 90) > 1e-6:
            continue
        a = math.radians(o.yaw_deg)
        if o.category in BACK_X:
            back = np.array([-math.cos(a), -math.sin(a)]) * o.size[0] / 2
        else:
            back = np.array([math.sin(a), -math.cos(a)]) * o.size[1] / 2
        P = polys[k]
        sides = {}
        for n in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            ext = (P @ np.array(n)).max()
            probe = np.array(o.center) + np.array(n) * (abs(ext - np.dot(o.center, n)) + 0.06)
            sides[n] = covered_by_walls(sc, probe)
        if any(sides.values()):
            bn = tuple(int(round(x)) for x in back / np.linalg.norm(back))
            if not sides.get(bn, False):
                fail("backs_to_wall", f"objects[{k}] {o.category} touches a wall with a side other than its back")
    # target
    tgt = sc.target_objects()
    if sc.target not in categories.goal_names() or not tgt:
        fail("target", f"{sc.target} missing or not a goal category")
    if family != "apartment" and len(tgt) != 1:
        fail("target", f"{len(tgt)} instances of the target")
    # start and solvability
    xy = np.array(sc.start.xy)
    if not bool(grid.is_navigable(xy)):
        fail("start", "start cell not navigable")
    geo = gt.geodesic_to_success(xy)
    info["geodesic_m"] = geo
    if not math.isfinite(geo):
        fail("solvable", "success region unreachable")
    elif geo <= 0:
        fail("start", "start inside the success region")
    fp = footprint_path(sc, load_go2_params().footprint.circumscribed_radius)
    info["start_clearance_m"] = fp["start_clearance"]
    if not fp["ok"]:
        fail("footprint_path", fp["why"])
    rc = None
    if family != "apartment":
        if family != "homes" and not GEODESIC_RANGE[0] <= geo <= GEODESIC_RANGE[1]:
            fail("target_distance", f"geodesic {geo:.2f} m")
        rc = SceneRaycaster(scenario_mesh(sc))
        X_WC = camera_pose(sc)
        rng = np.random.default_rng(seed)
        prims = scene_primitives(sc)
        worst, exposed = 0.0, 0.0
        bare = dataclasses.replace(sc, objects=[o for o in sc.objects if o.category == sc.target])
        rc_bare = SceneRaycaster(scenario_mesh(bare))
        for k, o in enumerate(sc.objects):
            if o.category != sc.target:
                continue
            pts = sample_primitive_surfaces([p for p in prims if p.instance == k], SAMPLES, rng)
            worst = max(worst, visible(rc, X_WC, pts, lambda h: h.instance_id == k).mean())
            kb = [j for j, ob in enumerate(bare.objects) if ob is o][0]
            exposed = max(exposed, visible(rc_bare, X_WC, pts, lambda h: h.instance_id == kb).mean())
        info["target_visible"] = worst
        info["target_exposed"] = exposed
        if family == "homes":  # hidden (by anything) in most episodes, clearly in view in the others
            if VISIBLE_MAX < worst < IN_VIEW_MIN:
                fail("target_hidden", f"{100 * worst:.2f} % of the target visible: neither hidden nor in view")
            lo_g, hi_g = HOMES_GEODESIC_RANGE if worst <= VISIBLE_MAX else HOMES_GEODESIC_RANGE_IN_VIEW
            if not lo_g <= geo <= hi_g:
                fail("target_distance", f"geodesic {geo:.2f} m ({'hidden' if worst <= VISIBLE_MAX else 'in view'})")
        elif worst > VISIBLE_MAX:
            fail("target_hidden", f"{100 * worst:.2f} % of the target visible")
        if exposed <= 0.0 and family != "homes":
            fail("target_hidden", "target not in view even without furniture (hidden is not occlusion)")
    if family == "unknown_risk":
        if not sc.hazards:
            fail("hazard_hidden_near_path", "no hazard")
        else:
            free = dataclasses.replace(sc, hazards=[])
            gt0 = GroundTruth.build(free, build_nav_grid(free))
            path = steepest_descent_path(gt0, xy)
            rng = np.random.default_rng(seed + 1000)
            good = []
            for h in sc.hazards:
                s = hazard_samples(h, SAMPLES, rng)
                if h.kind == "pit":
                    vis = max(visible(rc, X_WC, s["bottom"], lambda hh: hh.category_id == categories.PIT).mean(),
                              visible(rc, X_WC, s["opening"]).mean())
                else:
                    vis = max(visible(rc, X_WC, s[f], lambda hh: hh.category_id == categories.CLUTTER).mean()
                              for f in ("top", "sides"))
                dist = float(np.min(np.linalg.norm(path - np.array(h.center), axis=1)))
                info.setdefault("hazards", []).append((h.kind, vis, dist))
                good.append(vis <= VISIBLE_MAX and dist <= HAZARD_PATH_MAX)
            if not any(good):
                fail("hazard_hidden_near_path", f"{info['hazards']}")
    return fails, info


def check_args(families_text: str, seeds_text: str) -> tuple[list[str], list[int]]:
    """(families, seeds) of the command line; UsageError / SuiteError name a bad value."""
    families = [f.strip() for f in families_text.split(",") if f.strip()]
    if not families:
        raise UsageError("--families: none given")
    for fam in families:
        check_known("scenario family", fam, FAMILIES)
    return families, parse_seeds(seeds_text)


def main(argv=None) -> int:
    ap = ArgumentParser(prog="check_scenes.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--families", default=",".join(FAMILIES))
    ap.add_argument("--seeds", default="0-49", help="e.g. 0-49 or 0,3,7-9")
    ap.add_argument("-v", "--verbose", action="store_true", help="one line per scene")
    args = ap.parse_args(argv)
    try:
        families, seeds = check_args(args.families, args.seeds)
    except (UsageError, SuiteError) as e:
        return fail("check_scenes.py", e)
    total_fail = 0
    rows = []
    for fam in families:
        gen_t, all_t, gen_cpu, fails_by_check = [], [], [], {c: 0 for c in CHECKS}
        attempts, fp_rejected, fp_rejected_seeds = 0, 0, 0
        prev_text = None
        n_bad = 0
        for seed in seeds:
            t0, c0 = time.perf_counter(), time.process_time()
            sc = generate(fam, seed)
            t1, c1 = time.perf_counter(), time.process_time()
            gen_cpu.append(c1 - c0)
            if sc.generator is not None:
                attempts += sc.generator.attempts
                k = sc.generator.rejected_for(FOOTPRINT_UNREACHABLE)
                fp_rejected += k
                fp_rejected_seeds += k > 0
            fails, info = check_scene(fam, seed, sc)
            t2 = time.perf_counter()
            gen_t.append(t1 - t0)
            all_t.append(t2 - t0)
            text = dump_scenario(sc)
            if dump_scenario(generate(fam, seed)) != text:
                fails.append("deterministic: a second generation differs")
            body = text.split("\n", 2)[2]  # without format and name
            if prev_text is not None and body == prev_text:
                fails.append("deterministic: identical to the previous seed")
            prev_text = body
            for f in fails:
                fails_by_check[f.split(":")[0]] += 1
                print(f"FAIL {sc.name}: {f}")
            n_bad += bool(fails)
            if args.verbose:
                extra = " ".join(f"{k}={v:.3f}" if isinstance(v, float) else f"{k}={v}" for k, v in info.items())
                print(f"  {sc.name}: rooms={len(sc.rooms)} objects={len(sc.objects)} target={sc.target} "
                      f"gen={t1 - t0:.2f}s check={t2 - t1:.2f}s {extra}")
        total_fail += n_bad
        rows.append((fam, len(seeds), n_bad, np.median(gen_t), np.percentile(gen_t, 90), max(gen_t),
                     np.median(all_t), np.percentile(all_t, 90), fails_by_check, np.median(gen_cpu),
                     attempts, fp_rejected, fp_rejected_seeds))
    print()
    print("wall-clock seconds per scene: generation alone, and generation + the checks above "
          "(the determinism re-run is not timed); cpu = process time of generation")
    print(f"{'family':<14}{'scenes':>7}{'failed':>7}{'gen med':>9}{'gen p90':>9}{'gen max':>9}"
          f"{'+chk med':>10}{'+chk p90':>10}{'cpu med':>9}{'attempts':>10}{'fp-rej':>8}{'(seeds)':>8}")
    for fam, n, bad, gm, g9, gx, am, a9, _, cm, att, fpr, fps in rows:
        print(f"{fam:<14}{n:>7}{bad:>7}{gm:>8.2f}s{g9:>8.2f}s{gx:>8.2f}s{am:>9.2f}s{a9:>9.2f}s{cm:>8.2f}s"
              f"{att:>10}{fpr:>8}{fps:>8}")
    print("attempts = candidate scenes drawn (accepted ones included); fp-rej = candidates the generator "
          f"rejected as unreachable at the footprint (radius {load_go2_params().footprint.circumscribed_radius:.3f} m), "
          "(seeds) = seeds with at least one")
    print()
    print("failures per check: " + ", ".join(
        f"{c}={sum(r[8][c] for r in rows)}" for c in CHECKS))
    print("RESULT:", "OK" if total_fail == 0 else f"{total_fail} scene(s) failed")
    return 1 if total_fail else 0


if __name__ == "__main__":
    sys.exit(main())
