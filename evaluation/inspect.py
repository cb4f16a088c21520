"""Episode inspector (issue 14 item 2): one top-down figure of what happened in an episode.

    fig = inspect_figure(scenario, load_trace(path), result_line, "out/fig.png")   # 1600 x 1200 px
    found = find_results(results_dir, "occlusion_0007/full/layout")                # key or substring
    sc = scenario_of_result(results_dir, result_line)                               # from manifest.json

The figure (matplotlib, Agg canvas, no pyplot state) has three panels:

* **top-down map** (left): the ground-truth navigability grid (navigable white, too close to
  geometry light grey, blocked grey, pits dark, clutter yellow), walls, furniture footprints in
  their category colours (target instances outlined red with a star), the success region's
  contour (green, dashed), the imagined cells of each published future (translucent, one colour
  per trigger, labelled "F<k> @<trigger step>"; consecutive futures covering nearly the same cells,
  :data:`SAME_FUTURE_JACCARD`, share one colour and label "F3–F14 @49…280"; with more than
  :data:`FEW_FUTURE_GROUPS` groups a faint fill without outlines), the path coloured by time (a
  colour bar in s and steps), the decision goals (hollow circles: exploration goals, coloured by
  the time they were set; magenta diamonds: target goals), dashed lines from the robot to each new
  goal (at most :data:`MAX_GOAL_LINES`, thinned evenly), the goal held at the end (red ring, joined
  to the end point, with the trailing steps the goal stayed within :data:`HELD_GOAL_M` of it),
  target sightings (red x; where the robot stood at the first one: red ring, dotted line, "saw
  target @k"), triggers (blue triangles), holds
  (purple squares), contact onsets (orange X), the start pose (green arrow) and the end (STOP /
  TIMEOUT / HAZARD / ERROR, with the final heading as a red arrow);
* **observed map at the end** (top right): the mapper's final occupancy from the trace
  (``EpisodeTrace.final_occupancy``, unknown / free / occupied / negative), with the path and the
  true target footprints for reference; "not recorded" for traces written before it existed;
* **timeline** (bottom right): the geodesic distance to the success region per step, and an event
  raster (goal kind, target sighting, trigger / new future, hold, spinning, contact, planner
  without a path (blocked / unreachable / fault), planner at its goal) under the planner's three
  most frequent status/detail pairs (e.g. "reached/goal_snapped ×246").

The title gives the key, outcome, failure class (``result["failure_class"]`` or
``evaluation.failures.classify``), SPL, steps, DTG, path / shortest path, collisions, triggers and
the first sighting. Everything here reads ground truth: evaluation code only.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np

from evaluation.failures import classify
from evaluation.runner import EpisodeSpec, apply_episode, latest_results, load_spec_scenario, read_results
from evaluation.suites import SuiteError, load_manifest
from evaluation.trace import IMAGINED_CELL_M, EpisodeTrace, TraceError, load_trace, result_trace_path
from scenes import categories
from scenes.geometry import scene_primitives
from scenes.grid import NavGrid, build_nav_grid, primitive_footprint_corners
from scenes.ground_truth import in_success_region
from scenes.scenario import Scenario
from systems.types import FREE, NEGATIVE, OCCUPIED, UNKNOWN

SIZE_PX = (1600, 1200)
DPI = 100
HELD_GOAL_M = 0.3  # m: goals this close to the final one count as the same held goal
MAX_GOAL_LINES = 25  # dashed robot -> goal lines drawn at most (thinned evenly over the new goals)
MAX_FUTURE_GROUPS = 10  # groups of imagined futures drawn in their own colour (more: grey)
MAX_FUTURE_LEGEND = 6  # of those, listed in the legend
FEW_FUTURE_GROUPS = 3  # up to this many groups: stronger fill and outlines; more: a faint fill only
SAME_FUTURE_JACCARD = 0.6  # consecutive futures overlapping this much (cells, Jaccard) share a colour
# one colour per group of imagined futures (no green: the success region; no red / magenta: target marks)
FUTURE_COLOURS = ("#1f77b4", "#ff7f0e", "#9467bd", "#17becf", "#8c564b", "#bcbd22", "#e377c2", "#4b0082",
                  "#7f7f7f", "#b8860b")
END_LABEL = {"success": "STOP", "false_stop": "STOP", "timeout": "TIMEOUT", "hazard": "HAZARD", "error": "ERROR"}
RESULTS_FILE = "results.jsonl"
MANIFEST_FILE = "manifest.json"


class InspectError(ValueError):
    """An inspector input is missing or inconsistent; the message says which (one line)."""


# ---------------------------------------------------------------------------------------------
# Inputs: results folders, keys, scenarios.

# Goal kinds that head for a seen target (waypoint_selector: target, approach points, closest point).
TARGET_GOAL_KINDS = ("target", "approach", "closest")


def load_results(results_dir) -> list[dict]:
    """The latest result line per key of ``DIR/results.jsonl``; InspectError if there is none."""
    d = Path(results_dir)
    if not d.is_dir():
        raise InspectError(f"results folder {d}: no such directory")
    path = d / RESULTS_FILE
    if not path.is_file():
        raise InspectError(f"results folder {d}: no {RESULTS_FILE}")
    results = [r for r in latest_results(read_results(path)) if isinstance(r.get("key"), str)]
    if not results:
        raise InspectError(f"{path}: no result lines")
    return results


def find_results(results, key: str) -> list[dict]:
    """The results whose key is ``key`` exactly, else those containing it (a substring)."""
    exact = [r for r in results if r.get("key") == key]
    return exact or [r for r in results if key in str(r.get("key", ""))]


def failure_class_of(result: dict, trace: EpisodeTrace | None) -> str:
    fc = result.get("failure_class") if result else None
    return str(fc) if fc else classify(result or dict(trace.meta if trace is not None else {}), trace)


def load_result_trace(results_dir, result: dict) -> EpisodeTrace:
    path = result_trace_path(result, results_dir)
    if path is None:
        raise InspectError(f"{result.get('key')}: the result line has no trace "
                           f"({result.get('trace_error') or 'a run from before issue 13, or a crashed episode'})")
    try:
        return load_trace(path)
    except TraceError as e:
        raise InspectError(f"{result.get('key')}: {e}") from None


def scenario_of_result(results_dir, result: dict, manifest=None):
    """The episode's world as the run saw it: the manifest entry of ``result["episode_id"]``
    (scenario spec, start, target) applied and its scene hash checked (evaluation.runner)."""
    d = Path(results_dir)
    if manifest is None:
        try:
            manifest = load_manifest(d / MANIFEST_FILE)
        except SuiteError as e:
            raise InspectError(str(e)) from None
    eps = {e.episode_id: e for e in manifest.episodes}
    ep = eps.get(result.get("episode_id"))
    if ep is None:
        raise InspectError(f"{result.get('key')}: episode {result.get('episode_id')!r} is not in {d / MANIFEST_FILE}")
    spec = EpisodeSpec(suite=manifest.suite, episode_id=ep.episode_id, scenario=ep.scenario,
                       variant=str(result.get("variant", "")), start_xy=tuple(ep.start_xy),
                       start_yaw_deg=ep.start_yaw_deg, target=ep.target, instruction=ep.instruction,
                       scene_sha=ep.scene_sha)
    try:
        return apply_episode(load_spec_scenario(spec), spec)
    except Exception as e:  # noqa: BLE001 - generator / loader / hash errors: one line for the user
        raise InspectError(f"{result.get('key')}: cannot rebuild scenario {ep.scenario}: "
                           f"{type(e).__name__}: {e}") from None


def figure_file_name(key: str) -> str:
    """A PNG file name for a result key."""
    safe = re.sub(r"[^A-Za-z0-9._=-]+", "_", key.replace("/", "."))[:150].strip("._") or "episode"
    return f"{safe}.png"


# ---------------------------------------------------------------------------------------------
# The figure.

def _world(scene) -> tuple[Scenario, NavGrid, list]:
    """(scenario, ground-truth grid, primitives) of a Scenario or an scenes.hm3d.Hm3dEpisode."""
    if isinstance(scene, Scenario):
        return scene, build_nav_grid(scene), scene_primitives(scene)
    grid = scene.nav_grid()  # Hm3dEpisode: the mesh-derived grid; objects = the goal footprints
    return scene.scenario, grid, scene_primitives(scene.scenario)


def _fmt(x, fmt="{:.2f}", none="–") -> str:
    if isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x):
        return fmt.format(x)
    return none if x is None or isinstance(x, (int, float)) else str(x)


def _rect_corners(center, size_xy, yaw_deg) -> np.ndarray:
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    hx, hy = size_xy[0] / 2, size_xy[1] / 2
    local = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
    return local @ np.array([[c, s], [-s, c]]) + np.asarray(center[:2], float)


def _grid_rgba(grid: NavGrid) -> np.ndarray:
    img = np.empty(grid.navigable.shape + (4,), float)
    img[...] = (0.80, 0.82, 0.85, 1.0)  # off the floor
    img[grid.floor] = (0.87, 0.87, 0.87, 1.0)  # floor the base centre may not reach (clearance)
    img[grid.navigable] = (1.0, 1.0, 1.0, 1.0)
    img[grid.blocked] = (0.58, 0.58, 0.58, 1.0)
    img[grid.hazard_kind == categories.CLUTTER] = (0.97, 0.85, 0.25, 1.0)
    img[grid.hazard_kind == categories.PIT] = (0.12, 0.12, 0.12, 1.0)
    return img


def _extent(spec) -> list[float]:
    ox, oy = spec.origin
    rows, cols = spec.shape
    return [ox, ox + cols * spec.resolution, oy, oy + rows * spec.resolution]


def _onsets(flags: np.ndarray) -> np.ndarray:
    f = np.asarray(flags, bool)
    return np.flatnonzero(f & ~np.concatenate([[False], f[:-1]]))


def _new_goal_rows(trace: EpisodeTrace) -> np.ndarray:
    """Rows whose goal differs from the previous row's (moved by > 1 mm, or changed kind)."""
    g = np.stack([trace.goal_x, trace.goal_y], 1)
    ok = np.all(np.isfinite(g), 1)
    prev = np.vstack([[np.nan, np.nan], g[:-1]])
    kind = np.asarray(trace.goal_kind)
    changed = (~np.all(np.isfinite(prev), 1) | (np.linalg.norm(g - np.nan_to_num(prev), axis=1) > 1e-3)
               | (kind != np.concatenate([[-1], kind[:-1]])))
    return np.flatnonzero(ok & changed)


def held_goal_steps(trace: EpisodeTrace, radius: float = HELD_GOAL_M) -> int:
    """Trailing steps whose goal stayed within ``radius`` of the final goal (rows without a goal, e.g.
    while holding for imagination, do not break the stretch); 0 without a final goal."""
    g = np.stack([trace.goal_x, trace.goal_y], 1)
    if not len(g) or not np.all(np.isfinite(g[-1])):
        return 0
    far = np.all(np.isfinite(g), 1) & (np.linalg.norm(np.nan_to_num(g - g[-1]), axis=1) > radius)
    idx = np.flatnonzero(far)
    return int(len(g) - (idx[-1] + 1 if len(idx) else 0))


def _futures(trace: EpisodeTrace) -> list[tuple[int, int, np.ndarray]]:
    """(trigger row, publish row, (K, 2) cell centres) of every published future."""
    trig = np.flatnonzero(np.asarray(trace.trigger, bool))
    out = []
    for row in sorted(set(int(r) for r in np.unique(trace.imagined_cells_row))):
        before = trig[trig <= row]
        out.append((int(before[-1]) if len(before) else -1, row, trace.imagined_cells_of_row(row)))
    return out


def future_groups(futures, same: float = SAME_FUTURE_JACCARD) -> list[list[int]]:
    """Consecutive futures whose cells overlap the group's first future's by at least ``same``
    (Jaccard) form one group (drawn in one colour: a robot holding in front of the same occluder
    re-imagines nearly the same cells), as lists of indices into ``futures``."""
    groups: list[list[int]] = []
    first = None
    for k, (_, _, xy) in enumerate(futures):
        cells = {tuple(c) for c in np.round(np.asarray(xy) * 1000).astype(np.int64)}
        if groups and first is not None:
            union = len(cells | first)
            if union and len(cells & first) / union >= same:
                groups[-1].append(k)
                continue
        groups.append([k])
        first = cells
    return groups


def _cells_rgba(xy: np.ndarray, cell: float, extent, colour, alpha: float) -> tuple[np.ndarray, list]:
    from matplotlib.colors import to_rgba

    x0, x1, y0, y1 = extent
    cols, rows = int(math.ceil((x1 - x0) / cell)), int(math.ceil((y1 - y0) / cell))
    img = np.zeros((rows, cols, 4))
    j = np.floor((xy[:, 0] - x0) / cell).astype(int)
    i = np.floor((xy[:, 1] - y0) / cell).astype(int)
    ok = (i >= 0) & (i < rows) & (j >= 0) & (j < cols)
    img[i[ok], j[ok]] = to_rgba(colour, alpha)
    return img, [x0, x0 + cols * cell, y0, y0 + rows * cell]


def _label_side(sc: Scenario, x: float, dx: float = 10.0) -> dict:
    """annotate() keywords that put a label on the side of ``x`` facing the floor's centre (labels
    near the right edge would run into the colour bar)."""
    (x0, _), (x1, _) = sc.floor_rect()
    right = x > 0.5 * (x0 + x1)
    return dict(xytext=(-dx if right else dx, 0), ha="right" if right else "left")


def _new_figure():
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # Agg: no display, no pyplot state
    from matplotlib.figure import Figure

    fig = Figure(figsize=(SIZE_PX[0] / DPI, SIZE_PX[1] / DPI), dpi=DPI)
    FigureCanvasAgg(fig)
    return fig


def inspect_figure(scenario, trace: EpisodeTrace, result: dict | None = None, out_png=None, *,
                   key: str | None = None):
    """Draws the inspector figure of one episode (see the module doc) and writes it to ``out_png``
    (1600 x 1200 px) if given; returns the matplotlib Figure. ``scenario``: the episode's Scenario
    (start and target applied) or an ``scenes.hm3d.Hm3dEpisode``; ``result``: its result line
    (None: the trace's meta stands in)."""
    from matplotlib.collections import LineCollection
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch, Polygon

    sc, grid, prims = _world(scenario)
    meta = dict(trace.meta)
    res = dict(meta)
    res.update(result or {})
    key = key or res.get("key") or "/".join(str(meta.get(k, d)) for k, d in
                                            (("scenario", sc.name), ("variant", "?"), ("world_model", "-")))
    outcome = str(res.get("outcome", "?"))
    fclass = failure_class_of(result or dict(meta), trace)
    n = len(trace)
    step_s = float(meta.get("step_s", 0.5))
    x, y = np.asarray(trace.x, float), np.asarray(trace.y, float)
    start = np.asarray(meta.get("start_xy", sc.start.xy), float)
    start_yaw = float(meta.get("start_yaw", math.radians(sc.start.yaw_deg)))

    fig = _new_figure()
    fig.set_facecolor("white")
    ax = fig.add_axes([0.035, 0.20, 0.55, 0.68])
    cax = fig.add_axes([0.618, 0.24, 0.010, 0.60])
    ax_obs = fig.add_axes([0.675, 0.49, 0.31, 0.39])
    ax_dtg = fig.add_axes([0.725, 0.255, 0.26, 0.18])
    ax_ev = fig.add_axes([0.725, 0.055, 0.26, 0.145], sharex=ax_dtg)

    # -- ground truth --------------------------------------------------------------------------
    ext = _extent(grid.spec)
    ax.imshow(_grid_rgba(grid), origin="lower", extent=ext, interpolation="nearest", zorder=0)
    centres = grid.spec.cell_centers()
    targets = sc.target_objects() if sc.target else []
    if targets:
        succ = in_success_region(sc, centres).astype(float)
        ax.contourf(centres[..., 0], centres[..., 1], succ, levels=[0.5, 1.5], colors=["#2ca02c"], alpha=0.10, zorder=1)
        ax.contour(centres[..., 0], centres[..., 1], succ, levels=[0.5], colors=["#1a7a1a"], linewidths=1.6,
                   linestyles="--", zorder=1)
    for p in prims:  # walls (objects are drawn per object below)
        if p.category_id == categories.WALL:
            ax.add_patch(Polygon(primitive_footprint_corners(p), closed=True, facecolor="#3b3b3b", edgecolor="none",
                                 zorder=2))
    for h in sc.hazards:
        corners = _rect_corners(h.center, h.size, 0.0)
        ax.add_patch(Polygon(corners, closed=True, fill=False, edgecolor="#222222" if h.kind == "pit" else "#a08000",
                             hatch="xx", linewidth=1.0, zorder=2))
    target_name = sc.target_category.name if sc.target else ""
    for o in sc.objects:
        try:
            cat = categories.by_name(categories.canonical_name(o.category) or o.category)
            colour, name = cat.color, cat.name
        except (KeyError, ValueError):
            colour, name = (0.5, 0.5, 0.5), o.category
        corners = _rect_corners(o.center, o.size, o.yaw_deg)
        is_target = name == target_name
        ax.add_patch(Polygon(corners, closed=True, facecolor=(*colour, 0.45), zorder=3,
                             edgecolor="#d00000" if is_target else tuple(0.6 * c for c in colour),
                             linewidth=3.0 if is_target else 1.2))
        if is_target:  # above the footprint: the sightings and goals cluster on it
            top = float(np.max(corners[:, 1]))
            ax.text(o.center[0], top + 0.08, "TARGET " + name, fontsize=11, fontweight="bold", ha="center",
                    va="bottom", zorder=16, color="#900000",
                    bbox=dict(boxstyle="round,pad=0.15", facecolor="white", edgecolor="#d00000", alpha=0.85))
        else:
            ax.text(o.center[0], o.center[1], name, fontsize=9, ha="center", va="center", zorder=9, color="#303030")
        if is_target:
            ax.plot([o.center[0]], [o.center[1]], marker="*", markersize=22, color="#ff2020",
                    markeredgecolor="#600000", zorder=8, linestyle="none")

    # -- imagined futures ----------------------------------------------------------------------
    handles = []
    futures = _futures(trace)
    cell = float(meta.get("imagined_cell_m", IMAGINED_CELL_M))
    groups = future_groups(futures)
    for g, members in enumerate(groups):
        xy = np.unique(np.concatenate([futures[k][2] for k in members]).reshape(-1, 2), axis=0)
        if not len(xy):
            continue
        colour = FUTURE_COLOURS[g % len(FUTURE_COLOURS)] if g < MAX_FUTURE_GROUPS else "#999999"
        few = len(groups) <= FEW_FUTURE_GROUPS
        img, e = _cells_rgba(xy, cell, ext, colour, 0.28 if few else 0.13)
        ax.imshow(img, origin="lower", extent=e, interpolation="nearest", zorder=4)
        if few:  # outlines only while they stay readable
            ccx = e[0] + (np.arange(img.shape[1]) + 0.5) * cell
            ccy = e[2] + (np.arange(img.shape[0]) + 0.5) * cell
            ax.contour(ccx, ccy, (img[..., 3] > 0).astype(float), levels=[0.5], colors=[colour], linewidths=1.0,
                       zorder=4)
        trows = [futures[k][0] for k in members]
        frows = [futures[k][1] for k in members]
        name = f"F{members[0] + 1}" + (f"\u2013F{members[-1] + 1}" if len(members) > 1 else "")
        when = f"@{trows[0] if trows[0] >= 0 else frows[0]}" + (f"\u2026{trows[-1]}" if len(members) > 1 else "")
        # label at the group's cell nearest its median (the median itself may lie outside it), on the floor
        (fx0, fy0), (fx1, fy1) = sc.floor_rect()
        on_floor = xy[(xy[:, 0] > fx0 + 0.3) & (xy[:, 0] < fx1 - 0.3) & (xy[:, 1] > fy0 + 0.2) & (xy[:, 1] < fy1 - 0.2)]
        cand = on_floor if len(on_floor) else xy
        c = cand[np.argmin(np.linalg.norm(cand - np.median(cand, axis=0), axis=1))]
        ax.text(c[0], c[1], f"{name} {when}", fontsize=10, color=colour, fontweight="bold", ha="center",
                va="center", zorder=10, clip_on=True,
                bbox=dict(boxstyle="round,pad=0.15", facecolor="white", edgecolor=colour, alpha=0.85))
        if g < MAX_FUTURE_LEGEND:
            what = (f"trigger @{trows[0]} \u2192 future @{frows[0]}" if len(members) == 1 else
                    f"{len(members)} futures, triggers @{trows[0]}\u2026{trows[-1]}")
            handles.append(Patch(facecolor=colour, alpha=0.45, edgecolor=colour,
                                 label=f"imagined {name}: {what} ({len(xy)} cells)"))
        elif g == MAX_FUTURE_LEGEND:
            more = len(groups) - g
            grey = f"; grey after the {MAX_FUTURE_GROUPS}th" if len(groups) > MAX_FUTURE_GROUPS else ""
            handles.append(Patch(facecolor="#bbbbbb", alpha=0.45,
                                 label=f"imagined: {more} more group{'s' * (more > 1)} (labelled on the map{grey})"))

    # -- path, goals, events -------------------------------------------------------------------
    import matplotlib as mpl

    cmap = mpl.colormaps["viridis"]
    t_end = max(float(trace.t[-1]) if n else step_s, step_s)
    norm = mpl.colors.Normalize(0.0, t_end)
    if n:
        pts = np.vstack([start, np.stack([x, y], 1)])
        segs = np.stack([pts[:-1], pts[1:]], 1)
        lc = LineCollection(segs, cmap=cmap, norm=norm, linewidths=3.0, zorder=6, capstyle="round")
        lc.set_array(np.asarray(trace.t, float))
        ax.add_collection(lc)
    sm = mpl.cm.ScalarMappable(norm=norm, cmap=cmap)
    cb = fig.colorbar(sm, cax=cax)
    cb.set_label("time (s)", fontsize=11)
    cb.ax.tick_params(labelsize=10)
    secondary = cax.secondary_yaxis("left", functions=(lambda t: t / step_s, lambda s: s * step_s))
    secondary.set_ylabel(f"step ({step_s:g} s)", fontsize=10)
    secondary.tick_params(labelsize=9)

    goal_rows = _new_goal_rows(trace)
    kinds = np.array(trace.goal_kind_str()) if n else np.array([], str)
    targetish = np.isin(kinds, TARGET_GOAL_KINDS)
    exp_rows = goal_rows[~targetish[goal_rows]] if len(goal_rows) else goal_rows
    tgt_rows = goal_rows[targetish[goal_rows]] if len(goal_rows) else goal_rows
    if len(goal_rows):
        pick = np.linspace(0, len(goal_rows) - 1, min(MAX_GOAL_LINES, len(goal_rows))).astype(int)
        line_rows = goal_rows[np.unique(pick)]
        for r in line_rows:
            ax.plot([x[r], trace.goal_x[r]], [y[r], trace.goal_y[r]], color="#555555", linestyle=(0, (3, 3)),
                    linewidth=0.9, alpha=0.6, zorder=5)
    if n and np.isfinite(trace.goal_x[-1]) and np.isfinite(trace.goal_y[-1]):  # the goal held at the end
        gx, gy = float(trace.goal_x[-1]), float(trace.goal_y[-1])
        held = held_goal_steps(trace)
        ax.plot([x[-1], gx], [y[-1], gy], color="#c00000", linewidth=1.6, alpha=0.8, zorder=7)
        ax.plot([gx], [gy], marker="o", markersize=16, markerfacecolor="none", markeredgecolor="#c00000",
                markeredgewidth=2.0, zorder=7)
        side = _label_side(sc, gx, 12)
        ax.annotate(f"final goal ({kinds[-1]}, held {held} steps)", (gx, gy), xytext=(side["xytext"][0], 10),
                    ha=side["ha"], textcoords="offset points", fontsize=10, color="#c00000", zorder=15,
                    bbox=dict(boxstyle="round,pad=0.15", facecolor="white", edgecolor="none", alpha=0.75))
    if len(exp_rows):
        ax.scatter(trace.goal_x[exp_rows], trace.goal_y[exp_rows], s=70, facecolors="none",
                   edgecolors=cmap(norm(trace.t[exp_rows])), linewidths=2.0, zorder=7)
    if len(tgt_rows):
        ax.scatter(trace.goal_x[tgt_rows], trace.goal_y[tgt_rows], s=80, marker="D", c="#e000e0",
                   edgecolors="black", linewidths=0.8, zorder=7)
    handles += [Line2D([], [], marker="o", linestyle="none", markerfacecolor="none", markeredgecolor="#3b528b",
                       markeredgewidth=2, markersize=9, label=f"exploration goal ({len(exp_rows)} set, colour = time)"),
                Line2D([], [], marker="D", linestyle="none", color="#e000e0", markeredgecolor="black", markersize=8,
                       label=f"target goal ({len(tgt_rows)} set)"),
                Line2D([], [], color="#555555", linestyle=(0, (3, 3)), label="robot \u2192 new goal")]

    seen = np.flatnonzero(np.asarray(trace.target_seen, bool) & np.isfinite(trace.target_x))
    if len(seen):
        ax.scatter(trace.target_x[seen], trace.target_y[seen], s=55, marker="x", c="#e00000", linewidths=2.0, zorder=11)
        f = int(seen[0])  # the first sighting: a dotted line from where the robot stood, labelled there
        ax.plot([x[f], trace.target_x[f]], [y[f], trace.target_y[f]], color="#e00000", linestyle=":", linewidth=1.5,
                zorder=11)
        ax.plot([x[f]], [y[f]], marker="o", markersize=8, markerfacecolor="none", markeredgecolor="#e00000",
                markeredgewidth=2, zorder=12)
        side = _label_side(sc, x[f])
        ax.annotate(f"saw target @{f}", (x[f], y[f]), xytext=(side["xytext"][0], 26), textcoords="offset points",
                    ha=side["ha"],
                    fontsize=10, color="#b00000", fontweight="bold", zorder=12,
                    bbox=dict(boxstyle="round,pad=0.15", facecolor="white", edgecolor="none", alpha=0.75))
    handles.append(Line2D([], [], marker="x", linestyle="none", color="#e00000", markeredgewidth=2, markersize=8,
                          label=f"target sighting ({len(seen)} steps, last @{int(seen[-1]) if len(seen) else '–'})"))
    trig = np.flatnonzero(np.asarray(trace.trigger, bool))
    if len(trig):
        ax.scatter(x[trig], y[trig], s=90, marker="^", c="#1f5fd0", edgecolors="white", linewidths=0.8, zorder=12)
    handles.append(Line2D([], [], marker="^", linestyle="none", color="#1f5fd0", markersize=9,
                          label=f"imagination trigger ({len(trig)})"))
    holds = np.flatnonzero(np.asarray(trace.hold, bool))
    if len(holds):
        ax.scatter(x[holds], y[holds], s=110, marker="s", facecolors="none", edgecolors="#8000a0", linewidths=1.5,
                   zorder=12)
    handles.append(Line2D([], [], marker="s", linestyle="none", markerfacecolor="none", markeredgecolor="#8000a0",
                          markersize=9, label=f"hold for imagination ({len(holds)} steps)"))
    contacts = _onsets(trace.in_contact)
    if len(contacts):
        ax.scatter(x[contacts], y[contacts], s=150, marker="X", c="#ff7f00", edgecolors="black", linewidths=0.8,
                   zorder=13)
    handles.append(Line2D([], [], marker="X", linestyle="none", color="#ff7f00", markeredgecolor="black", markersize=10,
                          label=f"contact onset ({len(contacts)}; {int(np.sum(trace.in_contact))} steps in contact)"))

    arrow = dict(arrowstyle="-|>,head_width=0.5,head_length=0.9", linewidth=3.0)
    ax.annotate("", xy=start + 0.7 * np.array([math.cos(start_yaw), math.sin(start_yaw)]), xytext=start,
                arrowprops=dict(arrow, color="#00a000"), zorder=14)
    ax.plot(*start, marker="o", markersize=10, color="#00a000", zorder=14)
    ax.annotate("START", start, xytext=(-12, 10), textcoords="offset points", fontsize=11, fontweight="bold",
                color="#006000", zorder=14, ha="right")
    if n:
        end = np.array([x[-1], y[-1]])
        end_label = END_LABEL.get(outcome, outcome.upper())
        if np.any(trace.stop) and outcome not in ("success", "false_stop"):
            end_label += " (STOP)"
        ax.annotate("", xy=end + 0.6 * np.array([math.cos(trace.yaw[-1]), math.sin(trace.yaw[-1])]), xytext=end,
                    arrowprops=dict(arrow, color="#c00000"), zorder=14)
        ax.plot(*end, marker="8" if end_label.startswith("STOP") else "X", markersize=18,
                color="#c00000" if end_label.startswith("STOP") else "black", markeredgecolor="white", zorder=15)
        side = _label_side(sc, end[0], 12)
        ax.annotate(f"{end_label} @{n}", end, xytext=(side["xytext"][0], -18), ha=side["ha"],
                    textcoords="offset points", fontsize=12,
                    fontweight="bold", color="#c00000" if end_label.startswith("STOP") else "black", zorder=15,
                    bbox=dict(boxstyle="round,pad=0.2", facecolor="white", edgecolor="none", alpha=0.8))
    handles += [Line2D([], [], marker=r"$\rightarrow$", linestyle="none", color="#00a000", markersize=14,
                       label="start pose"),
                Line2D([], [], marker=r"$\rightarrow$", linestyle="none", color="#c00000", markersize=14,
                       label="end pose: STOP / TIMEOUT"),
                Patch(facecolor="#2ca02c", alpha=0.25, edgecolor="#1a7a1a", linestyle="--",
                      label=f"success region ({_fmt(sc.success_distance, '{:g}')} m of a target)"),
                Patch(facecolor="white", edgecolor="#999999", label="navigable (GT grid)"),
                Patch(facecolor=(0.87, 0.87, 0.87), edgecolor="#999999", label="floor, no clearance"),
                Patch(facecolor=(0.58, 0.58, 0.58), label="blocked"),
                Patch(facecolor=(0.97, 0.85, 0.25), label="hazard: clutter"),
                Patch(facecolor=(0.12, 0.12, 0.12), label="hazard: pit")]

    (fx0, fy0), (fx1, fy1) = sc.floor_rect()
    xs = np.concatenate([[fx0, fx1], x, start[:1]])
    ys = np.concatenate([[fy0, fy1], y, start[1:]])
    pad = 0.35
    ax.set_xlim(np.nanmin(xs) - pad, np.nanmax(xs) + pad)
    ax.set_ylim(np.nanmin(ys) - pad, np.nanmax(ys) + pad)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x (m)", fontsize=11)
    ax.set_ylabel("y (m)", fontsize=11)
    ax.tick_params(labelsize=10)
    ax.grid(True, color="#bbbbbb", linewidth=0.4, alpha=0.5, zorder=0.5)
    ax.set_title("ground truth, path and decisions (top-down)", fontsize=12)
    fig.legend(handles=handles, loc="lower left", bbox_to_anchor=(0.02, 0.005), ncol=3, fontsize=9.2,
               frameon=False, handlelength=1.6, columnspacing=1.0, handletextpad=0.5)

    _observed_panel(ax_obs, trace, sc, prims, targets, start, ax.get_xlim(), ax.get_ylim())
    _timeline(ax_dtg, ax_ev, trace, step_s)

    # -- title ---------------------------------------------------------------------------------
    dtg = res.get("dtg_m")
    unreachable = " (unreachable)" if dtg is None or (isinstance(dtg, float) and math.isinf(dtg)) else ""
    first = res.get("first_target_sighting_step", -1)
    first = first if isinstance(first, int) and first >= 0 else "–"
    line1 = f"{key}"
    line2 = (f"outcome {outcome}  |  failure class {fclass}  |  SPL {_fmt(res.get('spl'), '{:.3f}')}  |  "
             f"steps {res.get('steps', n)}  |  DTG {_fmt(dtg)} m{unreachable}  |  "
             f"path {_fmt(res.get('path_length_m'))} m / shortest {_fmt(res.get('shortest_path_m'))} m")
    line3 = (f"target {meta.get('target', sc.target)}  |  variant {res.get('variant', '?')}, world model "
             f"{res.get('world_model', '-')}  |  collisions {res.get('collisions', '–')}  |  triggers "
             f"{res.get('triggers', len(trig))}  |  first verified sighting @{first}"
             f"  |  scenario {meta.get('scenario', sc.name)}")
    fig.text(0.5, 0.985, line1, ha="center", va="top", fontsize=15, fontweight="bold")
    fig.text(0.5, 0.955, line2, ha="center", va="top", fontsize=12)
    fig.text(0.5, 0.932, line3, ha="center", va="top", fontsize=11, color="#333333")
    if out_png is not None:
        out_png = Path(out_png)
        out_png.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out_png, dpi=DPI)
    return fig


def _observed_panel(ax, trace: EpisodeTrace, sc: Scenario, prims, targets, start, xlim, ylim) -> None:
    from matplotlib.patches import Polygon

    occ = np.asarray(trace.final_occupancy)
    ax.set_title("observed map at the end (mapper occupancy)", fontsize=12)
    if occ.size:
        x0, y0, res = (float(v) for v in trace.final_occupancy_frame)
        img = np.empty(occ.shape + (3,))
        img[...] = (0.62, 0.62, 0.66)  # unknown
        img[occ == FREE] = (1.0, 1.0, 1.0)
        img[occ == OCCUPIED] = (0.1, 0.1, 0.1)
        img[occ == NEGATIVE] = (0.75, 0.1, 0.1)
        ax.set_facecolor((0.62, 0.62, 0.66))
        ax.imshow(img, origin="lower", extent=[x0, x0 + occ.shape[1] * res, y0, y0 + occ.shape[0] * res],
                  interpolation="nearest", zorder=0)
        ax.set_xlabel(f"white free, black occupied, red drop, grey unknown; true walls / objects: thin "
                      f"outlines; {int(np.sum(occ != UNKNOWN) * res * res)} m\u00b2 explored", fontsize=9)
        for p in prims:  # the ground truth's outlines, to spot phantom or missed obstacles
            if p.category_id == categories.WALL:
                ax.add_patch(Polygon(primitive_footprint_corners(p), closed=True, fill=False, edgecolor="#00a0a0",
                                     linewidth=0.7, zorder=1))
        for o in sc.objects:
            ax.add_patch(Polygon(_rect_corners(o.center, o.size, o.yaw_deg), closed=True, fill=False,
                                 edgecolor="#d08000", linewidth=0.7, zorder=1))
    else:
        ax.set_facecolor("#eeeeee")
        ax.text(0.5, 0.5, "observed map: not recorded in this trace\n(written before traces kept the\n"
                "final occupancy snapshot)", transform=ax.transAxes, ha="center", va="center", fontsize=12,
                color="#555555")
    if len(trace):
        ax.plot(np.concatenate([[start[0]], trace.x]), np.concatenate([[start[1]], trace.y]), color="#00a0ff",
                linewidth=1.4, zorder=2)
        ax.plot([trace.x[-1]], [trace.y[-1]], marker="X", color="#00a0ff", markersize=10, markeredgecolor="black",
                zorder=3)
    for o in targets:
        ax.add_patch(Polygon(_rect_corners(o.center, o.size, o.yaw_deg), closed=True, fill=False, edgecolor="#ff2020",
                             linewidth=2.0, zorder=3))
    ax.set_xlim(*xlim)
    ax.set_ylim(*ylim)
    ax.set_aspect("equal", adjustable="box")
    ax.tick_params(labelsize=9)


def _timeline(ax, ax_ev, trace: EpisodeTrace, step_s: float) -> None:
    n = len(trace)
    steps = np.arange(1, n + 1)
    d = np.asarray(trace.dist_to_success, float)
    finite = np.where(np.isfinite(d), d, np.nan)
    ax.plot(steps, finite, color="#1f4f9f", linewidth=1.8)
    if np.any(~np.isfinite(d)):
        top = np.nanmax(finite) if np.any(np.isfinite(finite)) else 1.0
        bad = steps[~np.isfinite(d)]
        ax.scatter(bad, np.full(len(bad), top), marker="|", color="#c00000", s=30, label="DTG inf (off the grid)")
        ax.legend(fontsize=8.5, loc="upper right")
    ax.axhline(0.0, color="#1a7a1a", linewidth=1.0, linestyle="--")
    ax.set_ylabel("DTG (m)", fontsize=11)
    ax.set_title("geodesic distance to the success region per step", fontsize=12)
    ax.grid(True, alpha=0.4)
    ax.tick_params(labelsize=9, labelbottom=False)
    ax.set_xlim(0, max(n, 1) + 1)

    kinds = np.array(trace.goal_kind_str()) if n else np.array([], str)
    status = np.array(trace.planner_status_str()) if n else np.array([], str)
    rows = [("goal: explore", kinds == "explore", "#7f7f7f"),
            ("goal: target", np.isin(kinds, TARGET_GOAL_KINDS), "#e000e0"),
            ("recovery (monitor)", kinds == "recovery", "#d62728"),
            ("target seen", np.asarray(trace.target_seen, bool), "#e00000"),
            ("trigger", np.asarray(trace.trigger, bool), "#1f5fd0"),
            ("future new", np.asarray(trace.future_new, bool), "#17becf"),
            ("hold", np.asarray(trace.hold, bool), "#8000a0"),
            ("spinning", np.asarray(trace.spinning, bool), "#bcbd22"),
            ("in contact", np.asarray(trace.in_contact, bool), "#ff7f00"),
            ("planner: no path", np.isin(status, ("blocked", "unreachable", "fault")), "#000000"),
            ("planner: reached", status == "reached", "#2ca02c")]
    for k, (label, flags, colour) in enumerate(rows):
        yk = len(rows) - 1 - k
        idx = steps[np.asarray(flags, bool)] if n else []
        ax_ev.broken_barh([(s - 0.5, 1.0) for s in idx], (yk - 0.4, 0.8), facecolors=colour)
    if n:  # what the planner said most (status/detail), the reason behind "no path" / "reached"
        from collections import Counter

        common = Counter(f"{a}/{b}" if b else a for a, b in zip(status, trace.planner_detail_str())).most_common(3)
        parts = [f"{k} \u00d7{v}" for k, v in common]
        text = "planner: " + ", ".join(parts[:2]) + ("\n" + ", ".join(parts[2:]) if len(parts) > 2 else "")
        ax_ev.set_title(text, fontsize=9, loc="left")
    ax_ev.set_yticks(range(len(rows)))
    ax_ev.set_yticklabels([r[0] for r in rows][::-1], fontsize=8.5)
    ax_ev.set_ylim(-0.6, len(rows) - 0.4)
    ax_ev.set_xlabel(f"step ({step_s:g} s each)", fontsize=11)
    ax_ev.tick_params(axis="x", labelsize=9)
    ax_ev.grid(True, axis="x", alpha=0.4)


# ---------------------------------------------------------------------------------------------
# One call for a result line of a results folder.

def inspect_result(results_dir, result: dict, out_png, manifest=None):
    """The figure of one result line of ``results_dir`` (its trace and the manifest's scenario)."""
    trace = load_result_trace(results_dir, result)
    scenario = scenario_of_result(results_dir, result, manifest)
    return inspect_figure(scenario, trace, result, out_png, key=result.get("key"))


def describe_trace(trace: EpisodeTrace) -> dict:
    """A few numbers of a trace that the figure shows (for summaries and tests)."""
    seen = np.flatnonzero(np.asarray(trace.target_seen, bool))
    return dict(steps=len(trace), goals=int(len(_new_goal_rows(trace))), futures=len(_futures(trace)),
                sightings=int(len(seen)), first_seen=int(seen[0]) if len(seen) else -1,
                last_seen=int(seen[-1]) if len(seen) else -1, contacts=int(len(_onsets(trace.in_contact))),
                holds=int(np.sum(trace.hold)), observed_map=bool(np.size(trace.final_occupancy)),
                final_goal_held=held_goal_steps(trace))


