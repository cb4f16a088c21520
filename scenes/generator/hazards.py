"""Hazards of the unknown_risk family: a pit or clutter patch hidden behind furniture near every
hazard-free shortest path."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy import ndimage

from scenes import categories
from scenes.generator.checks import camera_pose, ground_truth, seen
from scenes.generator.constants import (EXPOSED_MIN_FRACTION, HAZARD_CUT_RADIUS, HAZARD_TRIES, HIDDEN_MAX_FRACTION,
                                        OBJECT_MARGIN, OCC_GEODESIC_RANGE, ROBOT_RADIUS, VIS_SAMPLES)
from scenes.generator.furnish import Furniture
from scenes.generator.geometry2d import corners, point_rect_distance, polys_overlap, q, rect_pts
from scenes.generator.layouts import Layout
from scenes.geometry import PIT_DEPTH
from scenes.ground_truth import GroundTruth, geodesic_field
from scenes.mesh import SceneRaycaster, scenario_mesh
from scenes.scenario import CLUTTER_HEIGHT, Hazard, Scenario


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


def place_hazard(rng, sc: Scenario, gt: GroundTruth, furn: Furniture, layout: Layout,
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
        seen_any |= seen(rc_full, X_WC, np.concatenate([xy, np.full((len(idx), 1), z)], 1))
    hidden = np.ones(spec.shape, bool)
    hidden.ravel()[idx] = ~seen_any
    bare = np.zeros(spec.shape, bool)
    bare.ravel()[idx] = seen(rc_bare, X_WC, np.concatenate([xy, np.zeros((len(idx), 1))], 1))
    shadow = np.flatnonzero((hidden & bare & (near <= HAZARD_CUT_RADIUS) & gt.grid.floor).ravel())
    if len(shadow) == 0:
        return None
    band, start_rc = _shortest_path_band(gt, sc.start.xy)
    success = gt.dist_to_success == 0
    walls = [corners((w.start[0] + w.end[0]) / 2, (w.start[1] + w.end[1]) / 2,
                      math.hypot(w.end[0] - w.start[0], w.end[1] - w.start[1]) + w.thickness, w.thickness,
                      math.degrees(math.atan2(w.end[1] - w.start[1], w.end[0] - w.start[0])))
             for w in sc.walls]
    door_core = []
    for x, y, clear, axis in layout.doors:
        dx, dy = (0.3, clear / 2) if axis == "x" else (clear / 2, 0.3)
        door_core.append(rect_pts(x - dx, y - dy, x + dx, y + dy))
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
        hz = Hazard(kind=kind, center=[q(p[0], 0.05), q(p[1], 0.05)],
                    size=[q(math.floor(rng.uniform(lo, top) / 0.05) * 0.05, 0.05),
                          q(math.floor(rng.uniform(lo, top) / 0.05) * 0.05, 0.05)])
        hx, hy = hz.size[0] / 2, hz.size[1] / 2
        poly = rect_pts(hz.center[0] - hx, hz.center[1] - hy, hz.center[0] + hx, hz.center[1] + hy)
        if not (0.1 <= poly[0][0] and poly[2][0] <= W - 0.1 and 0.1 <= poly[0][1] and poly[2][1] <= H - 0.1):
            continue
        r0, c0 = spec.world_to_cell(np.array(poly[0]))
        r1, c1 = spec.world_to_cell(np.array(poly[2]))
        if not hidden[max(0, r0 - 1):r1 + 2, max(0, c0 - 1):c1 + 2].all():
            continue
        if any(polys_overlap(poly, q, 0.05) for q in walls + door_core):
            continue
        if any(polys_overlap(poly, q, OBJECT_MARGIN) for q, st in zip(furn.polys, furn.stacked) if not st):
            continue
        if point_rect_distance(sc.start.xy, poly) < ROBOT_RADIUS + 0.3:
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
        if seen(rc_full, X_WC, pts).mean() > HIDDEN_MAX_FRACTION:
            continue
        if seen(rc_bare, X_WC, pts).mean() < EXPOSED_MIN_FRACTION:
            continue
        expensive += 1
        if expensive > 8:
            return None
        sc2 = dataclasses.replace(sc, hazards=[hz])
        gt2 = ground_truth(sc2)
        if not gt2.grid.is_navigable(np.array(sc2.start.xy)) or not gt2.solvable():
            continue
        if not OCC_GEODESIC_RANGE[0] <= gt2.geodesic_to_success(sc2.start.xy) <= OCC_GEODESIC_RANGE[1]:
            continue
        rc2 = SceneRaycaster(scenario_mesh(sc2))
        if not _hazard_hidden(rc2, X_WC, hz, samples):
            continue
        if seen(rc2, X_WC, t_pts, lambda h: h.instance_id == t_inst).mean() > HIDDEN_MAX_FRACTION:
            continue
        return sc2
    return None


def _hazard_hidden(rc: SceneRaycaster, X_WC, hz: Hazard, samples) -> bool:
    if hz.kind == "pit":
        bottom = seen(rc, X_WC, samples["bottom"], lambda h: h.category_id == categories.PIT)
        opening = seen(rc, X_WC, samples["opening"])
        return bottom.mean() <= HIDDEN_MAX_FRACTION and opening.mean() <= HIDDEN_MAX_FRACTION
    surf = seen(rc, X_WC, samples["surface"], lambda h: h.category_id == categories.CLUTTER)
    return surf.mean() <= HIDDEN_MAX_FRACTION
