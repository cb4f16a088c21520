"""Local planner look-ahead (``select_lookahead``): the point on the path handed to the tracker,
kept in known free space and clear of hazards (step 3 of ``systems.control.local_planner``'s tick).
"""


import dataclasses
import math

import numpy as np

from models.go2.params import Go2Params
from systems.control.grid_search import (MapView, clearance_margins, hazard_distance, hazard_squares, segment_clear,
                                         segment_samples)
from systems.control.planner_config import LocalPlannerConfig, passage_radius

# The clip ufunc np.clip ends in (np.clip's Python wrappers cost more than the clipping here).
_clip = getattr(getattr(np, "_core", None), "umath", np).clip


def _norms(d: np.ndarray) -> np.ndarray:
    """``np.linalg.norm(d, axis=1)`` of an (N, 2) array, bit for bit (sqrt of x*x + y*y)."""
    x, y = d[:, 0], d[:, 1]
    return np.sqrt(x * x + y * y)


@dataclasses.dataclass(kw_only=True)
class LookAhead:
    """Result of ``select_lookahead``."""

    point: np.ndarray | None = None  # world xy handed to the tracker; None: no admissible point
    final: bool = False  # the point is the end of the path (the planned goal)
    truncated: str = ""  # "" | "unknown" | "obstacle": why the point stops short
    heading: float | None = None  # desired world yaw; None: hold the current heading
    deviation: float = 0.0  # m, distance from the robot to the path


def _known(view: MapView, pts: np.ndarray, robot_xy: np.ndarray, free_radius: float) -> np.ndarray:
    """Known-free samples: a FREE cell, or within ``free_radius`` of the robot (the body stands
    there; OCCUPIED/NEGATIVE cells are excluded by the clearance test anyway)."""
    return _free(view, pts) | (_norms(pts - robot_xy) <= free_radius)


def _free(view: MapView, pts: np.ndarray) -> np.ndarray:
    rr, cc = view.cell_of(pts)
    H, W = view.shape
    inb = (rr >= 0) & (rr < H) & (cc >= 0) & (cc < W)
    if inb.all():
        return view.free[rr, cc]
    return view.free[_clip(rr, 0, H - 1), _clip(cc, 0, W - 1)] & inb


def path_arclength(path: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(_norms(np.diff(path, axis=0)))])


def _point_at(path: np.ndarray, s_cum: np.ndarray, s: np.ndarray) -> np.ndarray:
    s = _clip(s, 0.0, s_cum[-1])
    k = _clip(np.searchsorted(s_cum, s, side="right") - 1, 0, len(path) - 2)
    seg = np.maximum(s_cum[k + 1] - s_cum[k], 1e-12)
    t = ((s - s_cum[k]) / seg)[:, None]
    return path[k] + t * (path[k + 1] - path[k])


def _tangent_at(path: np.ndarray, s_cum: np.ndarray, s: float) -> float | None:
    k = min(max(int(np.searchsorted(s_cum, s, side="right")) - 1, 0), len(path) - 2)
    for kk in list(range(k, len(path) - 1)) + list(range(k - 1, -1, -1)):
        d = path[kk + 1] - path[kk]
        if np.hypot(*d) > 1e-9:
            return math.atan2(d[1], d[0])
    return None


def _boundary_crossings(strict: np.ndarray, under_body: np.ndarray) -> np.ndarray:
    """Indices where the path samples go from FREE to not FREE, except a gap of not-FREE samples
    that lies wholly under the body (within the footprint exemption) with a FREE sample after it:
    cells beside the base that the camera never sees are a hole in the map, not its boundary."""
    out = []
    n = len(strict)
    i = 0
    seen_free = False
    while i < n:
        if strict[i]:
            seen_free = True
            i += 1
            continue
        j = i
        while j < n and not strict[j]:
            j += 1
        if seen_free and not (j < n and under_body[i:j].all()):
            out.append(i)
        i = j
    return np.asarray(out, int)


def select_lookahead(view: MapView, path: np.ndarray, robot_xy, config: LocalPlannerConfig,
                     params: Go2Params) -> LookAhead:
    """Look-ahead point on ``path`` reachable by a known-free, inflation-clear straight segment.

    Path samples from the robot's projection on: each must be known free (cells within
    planning_radius + ``footprint_free_margin`` of the robot count as free; the point itself must be FREE) and
    have exact clearance >= r + m_look (or, for a robot already closer than that, no less than
    the robot's own clearance); the first failing sample ends the candidates. The chord
    robot -> candidate must pass the same test and, beyond that, keep at least
    min(r + path_clearance_margin, the path's own clearance up to the candidate, the robot's
    clearance) - 1 cm: it may cut a corner only where the path is roomy. The farthest such
    candidate wins.
    """
    p = np.asarray(robot_xy, float).reshape(2)
    path = np.asarray(path, float).reshape(-1, 2)
    if len(path) == 0:
        return LookAhead()
    if len(path) == 1:
        path = np.vstack([path, path])
    clear_min = passage_radius(config, params) + clearance_margins(view.resolution, config)[1]
    preferred = max(params.planning_radius + config.path_clearance_margin, clear_min)
    spacing = view.resolution / 2  # path samples (the planner guarantees the path in between)
    chord_spacing = view.resolution / 8  # see clearance_margins
    a, b = path[:-1], path[1:]
    ab = b - a
    L2 = np.maximum((ab ** 2).sum(axis=1), 1e-18)
    t = _clip(((p - a) * ab).sum(axis=1) / L2, 0.0, 1.0)
    q = a + t[:, None] * ab
    dq = _norms(q - p)
    k = int(np.argmin(dq))
    s_cum = path_arclength(path)
    s0 = s_cum[k] + t[k] * math.sqrt(L2[k])
    total = s_cum[-1]
    s_end = min(s0 + config.lookahead_distance, total)
    n = max(int(math.ceil((s_end - s0) / spacing)), 1)
    s_samples = np.linspace(s0, s_end, n + 1)
    samples = _point_at(path, s_cum, s_samples)
    pts = np.vstack([samples, p])
    squares = hazard_squares(view, pts, preferred)  # covers the chords too
    d_all = hazard_distance(view, pts, preferred, squares)  # per point: the samples', then the robot's
    clear0 = float(d_all[-1])
    floor = min(clear_min, clear0) - 1e-9  # hard floor (not deeper than now inside the inflation)
    fr = params.planning_radius + config.footprint_free_margin
    d_path = d_all[:-1]
    clear = d_path >= floor
    # The point itself must lie in a FREE cell (the footprint exemption only covers the way
    # there), short of where the path leaves known free space, so the robot never creeps out.
    strict = _free(view, samples)
    under_body = _norms(samples - p) <= fr
    ok = clear & (strict | under_body)  # _known(view, samples, p, fr)
    truncated = ""
    n_ok = len(ok) if ok.all() else int(np.argmin(ok))
    if n_ok < len(ok):
        truncated = "obstacle" if not clear[n_ok] else "unknown"
    last = n_ok
    # free -> not free along the path, beyond the footprint exemption: unknown cells under and
    # right beside the body (the camera never sees them) are no boundary; counting them stopped
    # a robot whose own surroundings were a patchwork of free and unseen cells forever
    # (blocked/unknown_ahead, issue 14).
    leaving = _boundary_crossings(strict, under_body)
    if len(leaving) and leaving[0] <= n_ok:
        last = int(np.searchsorted(s_samples, s_samples[leaving[0]] - config.boundary_stop_margin))
        truncated = truncated or "unknown"
    out = LookAhead(final=not truncated and s_end >= total - 1e-9, truncated=truncated,
                    deviation=float(dq[k]))
    heading_far = _tangent_at(path, s_cum, s_end)
    need = np.minimum(np.minimum.accumulate(d_path), min(preferred, clear0)) - 0.01
    need = np.maximum(need, floor)
    free_pt = np.nonzero(strict[:last])[0]
    step = max(1, len(free_pt) // 8)
    cand = list(free_pt[::-1][::step])
    if cand and cand[-1] != free_pt[0]:
        cand.append(free_pt[0])
    for i in cand:
        # (hazard_distance(view, seg, preferred, squares)[1:] >= need[i]).all(), need < preferred
        if (segment_clear(view, p, samples[i], chord_spacing, float(need[i]), squares)
                and _known(view, segment_samples(p, samples[i], chord_spacing), p, fr).all()):
            out.point = samples[i].copy()
            out.final = out.final and i == len(ok) - 1
            break
    if out.point is None:
        out.final = False
        out.heading = heading_far
        return out
    d = out.point - p
    if math.hypot(*d) > config.heading_min_distance:
        out.heading = math.atan2(d[1], d[0])
    elif not out.final:
        out.heading = heading_far
    return out
