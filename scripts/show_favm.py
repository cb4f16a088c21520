#!/usr/bin/env python3
"""Shows one FAVM decision at a scenario's start view (paper App. D, Fig. "Future-Aware Value Map construction").

    .venv/bin/python scripts/show_favm.py --scenario scenes/builtin/cat_behind_sofa.yaml \\
        --world-model oracle --out fig.png [--json out.json] [--beta 0.5] [--look-around] [--seed 0]

The decision the navigator would take at the start pose, computed with the navigator's own
functions (nothing here is used by the navigator):

1. The start frame is ray-cast as in scripts/show_imagination.py and integrated into a Mapper
   state (``integrate_frame``; ground-truth labels).  ``--look-around`` also integrates a 360°
   turn in place (``--look-frames`` views, the start view last), like the navigator's initial
   spin.  G_obs, the observed occupancy and the frontiers come from that state.
2. The occluder sampler proposes the L / R / U camera trajectories; their clearance is checked
   against the ground-truth map by default (``--clearance gt``, the simulation shortcut of
   scripts/show_imagination.py) or against the observed occupancy as in the navigator
   (``--clearance observed``).  The world model imagines one future per valid trajectory
   (``imagine_futures`` with the mapper's G_obs).
3. The observation value map m̄ over the candidates P_t (``compute_value_map``, language-prior
   landmark relevance ``landmark_relevance_by_label``, history = the start position), the FAVM
   over the same candidates from G_obs ∪ G_img with per-trajectory terms (``compute_favm``; the
   primitives are assembled exactly as ``navigator_system.favm_for_decision`` does), and
   m_aff = β m̄ + (1 − β) m_FA (``fuse_affordance``).

Figure: row 1 the current RGB view and the L / R / U imagined futures top-down (imagined
Gaussians coloured by label over the observed occupancy); rows 2–5 per trajectory (columns)
S^(v), E^(v), R^(v) (warm = high penalty) and the contribution C^(v), the last column the same
terms over all futures (and, for C, which future contributes most); last row m̄, m_FA, m_aff
with argmax m̄ (circle) and argmax m_aff (star), and an overview (whether the FAVM changed the
waypoint; the true target is drawn there as a simulation-only annotation).  The title says when
the world model is an oracle (a simulation-only upper bound).

``--json`` schema (world frame, metres):

    {"candidates": N, "argmax_obs": [x, y] | null, "argmax_aff": [x, y] | null, "changed": bool,
     "per_trajectory": {kind: {"S_max", "E_max", "R_max"}}, "world_model": name, "is_oracle": bool,
     ...extra diagnostic keys (beta, robot_xy, target_xy_gt, distances, counts, futures)}

S_max / E_max / R_max are the maxima of the *raw* (un-normalised) sums S̃^(v), Ẽ^(v), R̃^(v) over
the candidates: the normalised terms are 0 or 1 at their maximum by construction.
"""

import json
import math
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from evaluation.cli import ArgumentParser, UsageError, check_world_model, fail, load_scenario_arg  # noqa: E402

PROG = "show_favm.py"

NO_SIGNAL = {"S": "no target cues: S̃ = 0 everywhere", "E": "no new imagined free space: Ẽ = 0",
             "R": "no imagined hazards: R̃ = 0"}
OCC_GREYS = {"unknown": 1.0, "free": 0.86, "occupied": 0.45, "negative": 0.22}


# ----------------------------------------------------------------------------------------------
# The decision
# ----------------------------------------------------------------------------------------------


def occupancy_from_nav_grid(nav):
    """The GT nav grid as an OccupancyMap (blocked -> OCCUPIED, pit -> NEGATIVE), as in
    scripts/show_imagination.py: the sampler's clearance check with ``--clearance gt``."""
    from scenes import categories
    from systems.types import FREE, NEGATIVE, OCCUPIED, UNKNOWN, OccupancyMap

    cells = np.full(nav.blocked.shape, FREE, np.uint8)
    cells[~nav.floor] = UNKNOWN
    cells[nav.blocked > 0] = OCCUPIED
    cells[nav.hazard_kind == categories.PIT] = NEGATIVE
    return OccupancyMap(origin=tuple(nav.spec.origin), resolution=nav.spec.resolution, cells=cells,
                        explored=np.ones(cells.shape, bool), timestamp=0.0)


def yaw_pose(X_WB: np.ndarray, dyaw: float) -> np.ndarray:
    """X_WB turned in place by dyaw about the vertical axis."""
    c, s = math.cos(dyaw), math.sin(dyaw)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    X = X_WB.copy()
    X[:3, :3] = R @ X_WB[:3, :3]
    return X


def build_decision(scenario_path: str, world_model: str, *, beta: float = 0.5, look_around: bool = False,
                   look_frames: int = 8, seed: int = 0, width: int | None = None, clearance: str = "gt") -> dict:
    """Runs the pipeline (module doc) and returns everything the figure and the JSON need."""
    from pydrake.math import RigidTransform

    from scenes.scenario import load_scenario
    from systems.decision.favm import FavmParams, FusedPrimitives, compute_favm
    from systems.gaussians import Gaussians
    from models.go2.params import load_go2_params
    from systems.imagination.config import ImaginationConfig
    from systems.imagination.pipeline import imagine_futures
    from systems.imagination.imagination_viz import render_start_frame
    from systems.decision.instruction import parse_instruction
    from systems.decision.language_prior import LanguagePrior
    from systems.perception.frontiers import extract_frontiers
    from systems.perception.mapper_config import MapperConfig
    from systems.perception.mapping import empty_mapper_state, integrate_frame
    from systems.perception.occupancy import occupancy_map
    from systems.perception.voxel_map import gaussians_from_voxels
    from systems.decision.navigator_system import compute_value_map, landmark_relevance_by_label
    from systems.imagination.occluder_sampler import SamplerParams, sample_trajectories
    from systems.types import RgbdFrame
    from systems.decision.value_map import ValueMapParams
    from systems.decision.waypoint_selector import fuse_affordance
    from systems.imagination.world_models.registry import make_world_model

    sc = load_scenario(scenario_path)
    go2 = load_go2_params()
    cam = go2.camera
    w = cam.width if width is None else int(width)
    h = int(round(cam.height * w / cam.width))
    frame, X_WB, caster = render_start_frame(sc, camera=cam, width=w, height=h)
    task = parse_instruction(sc.target, sc.instruction)

    # 1) Mapper state: (look-around views, then) the start view.
    cfg = MapperConfig(target_category=task.target_name)
    state = empty_mapper_state(cfg)
    K = cam.intrinsics(w, h)
    views = []
    if look_around and look_frames > 1:
        for k in range(1, look_frames):
            X = yaw_pose(X_WB, 2 * math.pi * k / look_frames) @ cam.X_BC()
            d, lab, rgb, _ = caster.render(K, X, w, h, cam.depth_min, cam.depth_max)
            views.append(RgbdFrame(rgb=rgb, depth=d, labels=lab, K=K, X_WC=X, timestamp=0.0, source="replay"))
    views.append(frame)
    for i, f in enumerate(views):
        f.timestamp = 0.2 * (i + 1)
        state = integrate_frame(state, f, cfg, target_id=task.target_id)
    occ = occupancy_map(state.grid)
    frontiers = extract_frontiers(occ, cfg.frontier_min_cells, state.grid.bbox)
    g_obs = gaussians_from_voxels(state.voxels)

    # 2) Trajectories and imagined futures.
    if clearance == "gt":
        from scenes.grid import build_nav_grid
        occ_sampler = occupancy_from_nav_grid(build_nav_grid(sc))
    elif clearance == "observed":
        occ_sampler = occ
    else:
        raise ValueError(f"clearance must be 'gt' or 'observed', got {clearance!r}")
    sr = sample_trajectories(frame, X_WB, occ_sampler, SamplerParams())
    wm = make_world_model(world_model, None, scenario=caster)
    prompt = sc.instruction or f"find the {sc.target}"
    res = imagine_futures(frame, sr.trajectories, wm, g_obs, ImaginationConfig(), seed=seed, text_prompt=prompt)

    # 3) m̄ (language prior relevance), FAVM (per trajectory), m_aff.
    prior = LanguagePrior.load()
    landmarks = [hh.category_id for hh in task.landmark_hints if getattr(hh, "category_id", None) is not None]
    rel = landmark_relevance_by_label(prior, task.target_id, landmarks)
    robot_xy = np.asarray(X_WB[:2, 3], float)
    vm_params = ValueMapParams(robot_radius=go2.planning_radius)
    vmo = compute_value_map(occ=occ, X_WB=RigidTransform(X_WB), frontiers=frontiers, g_obs=g_obs,
                            history_xy=robot_xy[None], rel_by_label=rel, params=vm_params)
    if vmo.value_map is None:
        raise SystemExit(f"no observation value map: {vmo.reason}")
    cand = vmo.value_map.candidates
    m_bar = vmo.value_map.m_bar
    g_img = res.g_img
    parts = [FusedPrimitives.from_gaussians(g) for g in (g_obs, g_img) if len(g)]
    prims = FusedPrimitives(**{k: np.concatenate([getattr(p, k) for p in parts]) for k in
                               ("means", "labels", "confidences", "source", "traj_id")}) if parts else \
        FusedPrimitives.from_gaussians(Gaussians())
    favm = None
    m_fa = None
    if len(g_img) and len(cand.xy):
        favm = compute_favm(cand.xy, robot_xy, prims, task.target_id, occ, FavmParams(), per_trajectory=True)
        m_fa = favm.terms.m_fa
    m_aff = fuse_affordance(m_bar, m_fa, beta) if len(cand.xy) else np.zeros(0)
    i_obs = int(np.argmax(m_bar)) if len(cand.xy) else -1
    i_aff = int(np.argmax(m_aff)) if len(cand.xy) else -1
    return dict(scenario=sc, frame=frame, X_WB=X_WB, robot_xy=robot_xy, occ=occ, frontiers=frontiers, g_obs=g_obs,
                sampler=sr, imagination=res, world_model=wm, task=task, value_map=vmo, candidates=cand,
                m_bar=m_bar, favm=favm, m_fa=m_fa, m_aff=m_aff, i_obs=i_obs, i_aff=i_aff, beta=beta,
                look_around=bool(look_around and look_frames > 1), n_views=len(views), clearance=clearance)


def trajectory_columns(d: dict) -> list:
    """[(kind, traj index, FutureRecord | None, FavmTerms | None)] for L, R, U (sampler order)."""
    res = d["imagination"]
    per = d["favm"].per_trajectory if d["favm"] is not None else {}
    cols = []
    for i, t in enumerate(d["sampler"].trajectories):
        fut = res.futures[i] if i < len(res.futures) else None
        cols.append((str(t.kind), i, fut, per.get(i)))
    order = {"L": 0, "R": 1, "U": 2}
    cols.sort(key=lambda c: (order.get(c[0], 9), c[1]))
    return cols


def summary(d: dict) -> dict:
    cand = d["candidates"].xy
    ok = len(cand) > 0
    i_obs, i_aff = d["i_obs"], d["i_aff"]
    per = {}
    for kind, _, _, terms in trajectory_columns(d):
        if terms is None:
            continue
        per[kind] = {"S_max": float(np.max(terms.S_raw, initial=0.0)), "E_max": float(np.max(terms.E_raw, initial=0.0)),
                     "R_max": float(np.max(terms.R_raw, initial=0.0)),
                     "C_argmax": [float(v) for v in cand[int(np.argmax(terms.m_fa))]] if ok else None}
    sc = d["scenario"]
    targets = [np.asarray(o.center[:2], float) for o in sc.target_objects()]
    doc = {
        "candidates": int(len(cand)),
        "argmax_obs": [float(v) for v in cand[i_obs]] if ok else None,
        "argmax_aff": [float(v) for v in cand[i_aff]] if ok else None,
        "changed": bool(ok and d["m_fa"] is not None and i_obs != i_aff),
        "per_trajectory": per,
        "world_model": str(d["world_model"].name),
        "is_oracle": bool(d["imagination"].is_oracle),
        "beta": float(d["beta"]),
        "favm_valid": d["m_fa"] is not None,
        "robot_xy": [float(v) for v in d["robot_xy"]],
        "look_around": d["look_around"],
        "sampler_clearance": d["clearance"],
        "target_xy_gt": [float(v) for v in targets[0]] if targets else None,
        "futures": [{"kind": f.kind, "accepted": bool(f.accepted), "reason": f.reason, "num_gaussians": int(f.num_gaussians)}
                    for f in d["imagination"].futures],
    }
    if d["favm"] is not None:
        fr = d["favm"]
        doc.update(num_img=fr.num_img, num_target_hyp=fr.num_target_hyp, num_f_new=fr.num_f_new,
                   num_hazard_img=fr.num_hazard_img)
    if targets and ok:
        for key, i in (("obs", i_obs), ("aff", i_aff)):
            doc[f"dist_to_target_{key}"] = float(min(np.linalg.norm(cand[i] - t) for t in targets))
    return doc


# ----------------------------------------------------------------------------------------------
# The figure
# ----------------------------------------------------------------------------------------------


def window(d: dict, margin: float = 0.5, reach: float = 6.5):
    """A window around the robot: the robot, the candidates, the trajectories and the bulk (2–98 %)
    of the imagined primitives, plus a margin, at most ``reach`` from the robot."""
    c = d["robot_xy"]
    pts = [c[None]]
    if len(d["candidates"].xy):
        pts.append(d["candidates"].xy)
    for t in d["sampler"].trajectories:
        P = np.asarray(t.poses).reshape(-1, 4, 4)
        if len(P):
            pts.append(P[:, :2, 3])
    g = d["imagination"].g_img
    if len(g) > 10:
        pts.append(np.percentile(g.means[:, :2], [2, 98], axis=0))
    p = np.concatenate(pts)
    lo = np.maximum(p.min(0) - margin, c - reach)
    hi = np.minimum(p.max(0) + margin, c + reach)
    return lo[0], hi[0], lo[1], hi[1]


def _wrap(text: str, width: int) -> str:
    import textwrap
    return "\n".join(textwrap.wrap(str(text), width)[:4])


def occupancy_image(occ):
    from systems.types import FREE, NEGATIVE, OCCUPIED
    cells = np.asarray(occ.cells)
    img = np.full(cells.shape, OCCUPIED * 0 + OCC_GREYS["unknown"], float)
    img[cells == FREE] = OCC_GREYS["free"]
    img[cells == OCCUPIED] = OCC_GREYS["occupied"]
    img[cells == NEGATIVE] = OCC_GREYS["negative"]
    r = occ.resolution
    ext = (occ.origin[0], occ.origin[0] + cells.shape[1] * r, occ.origin[1], occ.origin[1] + cells.shape[0] * r)
    return img, ext


def draw_favm_figure(path, d: dict, *, title: str = "", max_points: int = 30000, dpi: int = 80) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    from scenes import categories
    from systems.gaussians import select_gaussians
    from systems.imagination.imagination_viz import _label_colors, traj_color

    sc = d["scenario"]
    cand = d["candidates"]
    xy = cand.xy
    win = window(d)
    occ_img, occ_ext = occupancy_image(d["occ"])
    cols = trajectory_columns(d)[:3]
    res = d["imagination"]
    g_img = res.g_img
    target_id = d["task"].target_id
    i_obs, i_aff = d["i_obs"], d["i_aff"]
    changed = d["m_fa"] is not None and i_obs != i_aff and i_obs >= 0
    spacing = 0.5
    cmap = plt.get_cmap("turbo")

    n_rows, n_cols = 6, 4
    fig, axes = plt.subplots(n_rows, n_cols, figsize=(4.3 * n_cols, 3.75 * n_rows))
    fig.suptitle(title, fontsize=13)
    sized = []  # (ax, PathCollection, size in m): marker sizes fixed after the layout

    def base_map(ax, t):
        ax.imshow(occ_img, origin="lower", extent=occ_ext, cmap="gray", vmin=0, vmax=1, zorder=0,
                  interpolation="nearest")
        ax.set_xlim(win[0], win[1])
        ax.set_ylim(win[2], win[3])
        ax.set_aspect("equal")
        ax.set_title(t, fontsize=9.5)
        ax.tick_params(labelsize=7)

    def draw_poses(ax, only=None, lw=1.0):
        for t in d["sampler"].trajectories:
            P = np.asarray(t.poses).reshape(-1, 4, 4)
            if len(P) == 0 or (only is not None and t.kind != only):
                continue
            col = traj_color(t.kind)
            ax.plot(P[:, 0, 3], P[:, 1, 3], "-" if t.valid else ":", color=col, lw=lw, zorder=5)
            ax.plot(P[:, 0, 3], P[:, 1, 3], ".", color=col, ms=3, zorder=5)
            ax.text(P[-1, 0, 3], P[-1, 1, 3], f" {t.kind}", color=col, fontsize=8, weight="bold", zorder=6)

    def draw_robot(ax):
        c = d["robot_xy"]
        f = d["X_WB"][:2, 0]
        ax.plot(c[0], c[1], "o", color="k", mec="w", ms=6, zorder=9)
        ax.annotate("", xy=(c[0] + 0.6 * f[0], c[1] + 0.6 * f[1]), xytext=(c[0], c[1]), zorder=9,
                    arrowprops=dict(arrowstyle="-|>", color="k", lw=1.6))

    def draw_argmax(ax, which=("obs", "aff")):
        if i_obs < 0:
            return
        if "obs" in which:
            ax.plot(*xy[i_obs], "o", ms=11, mfc="none", mec="k", mew=2.2, zorder=11)
            ax.plot(*xy[i_obs], "o", ms=11, mfc="none", mec="w", mew=0.9, zorder=11)
        if "aff" in which and d["m_fa"] is not None:
            ax.plot(*xy[i_aff], "*", ms=15, mfc="w", mec="k", mew=1.2, zorder=12)

    def heat(ax, values, t, *, vmin=0.0, vmax=1.0, cbar_label="", cm=cmap):
        v = np.asarray(values, float)
        lat = ~cand.is_frontier
        sq = ax.scatter(xy[lat, 0], xy[lat, 1], c=v[lat], cmap=cm, vmin=vmin, vmax=vmax, marker="s", s=10,
                        linewidths=0, zorder=2, alpha=0.92)
        sized.append((ax, sq, 0.47))
        if (~lat).any():
            fr = ax.scatter(xy[~lat, 0], xy[~lat, 1], c=v[~lat], cmap=cm, vmin=vmin, vmax=vmax, marker="D", s=10,
                            edgecolors="k", linewidths=0.6, zorder=3)
            sized.append((ax, fr, 0.33))
        cb = fig.colorbar(sq, ax=ax, fraction=0.046, pad=0.02)
        cb.ax.tick_params(labelsize=7)
        if cbar_label:
            cb.set_label(cbar_label, fontsize=7)

    def empty(ax, t, msg):
        base_map(ax, t)
        ax.text(0.5, 0.5, msg, ha="center", va="center", transform=ax.transAxes, fontsize=9,
                bbox=dict(fc="w", ec="0.5"))

    def note(ax, msg):
        ax.text(0.03, 0.97, msg, ha="left", va="top", transform=ax.transAxes, fontsize=7.5,
                bbox=dict(fc="w", ec="0.5", alpha=0.9), zorder=20)

    # Row 0: current view and the imagined futures top-down.
    ax = axes[0, 0]
    ax.imshow(d["frame"].rgb)
    ax.set_title(f"current observation (RGB)\n'{sc.instruction or sc.target}'", fontsize=9.5)
    ax.axis("off")
    rng = np.random.default_rng(0)
    for j in range(3):
        ax = axes[0, j + 1]
        if j >= len(cols):
            empty(ax, "imagined future", "no trajectory")
            continue
        kind, ti, fut, _ = cols[j]
        n_v = int((g_img.traj_id == ti).sum()) if len(g_img) else 0
        base_map(ax, f"{kind}: imagined future (by label)\n" + (
            "no future" if fut is None else (f"{n_v} primitives in G_img" if fut.accepted else "REJECTED")))
        if fut is not None and not fut.accepted:
            ax.text(0.5, 0.5, _wrap(fut.reason, 34), ha="center", va="center", transform=ax.transAxes, fontsize=8,
                    bbox=dict(fc="w", ec="0.5"), zorder=20)
        if len(g_img):
            idx = np.flatnonzero(g_img.traj_id == ti)
            if len(idx) > max_points:
                idx = np.sort(rng.choice(idx, max_points, replace=False))
            g = select_gaussians(g_img, idx)
            o = np.argsort(g.means[:, 2])
            ax.scatter(g.means[o, 0], g.means[o, 1], c=_label_colors(g.labels)[o], s=2.0, marker=".",
                       linewidths=0, zorder=2)
            m = g.labels == target_id
            if m.any():
                ax.scatter(g.means[m, 0], g.means[m, 1], s=10, c=[categories.by_id(target_id).color],
                           edgecolors="k", linewidths=0.3, zorder=4)
        draw_poses(ax, only=kind, lw=1.4)
        draw_robot(ax)
    present = set()
    if len(g_img):
        u, cnt = np.unique(g_img.labels, return_counts=True)
        present = {int(x) for x, c in zip(u, cnt) if c >= 0.003 * len(g_img) or x == target_id}
    known = {k.id for k in categories.all_categories()}
    handles = [Patch(color=categories.by_id(c).color, label=categories.by_id(c).name) for c in sorted(present)
               if c in known]
    if handles:
        axes[0, n_cols - 1].legend(handles=handles, fontsize=6.5, loc="lower right", ncol=2, framealpha=0.85)

    # Rows 1-4: per-trajectory S, E, R, C, and the same over all futures in the last column.
    rows = [("S", "semantic S", "target relevance (warm = high)"),
            ("E", "exploration E", "expected reveal (warm = high)"),
            ("R", "risk R", "traversal risk (warm = HIGH PENALTY)"),
            ("C", "contribution C", "α_sem S + α_exp E − α_risk R, normalised")]
    for r, (key, name, cbl) in enumerate(rows, start=1):
        for j in range(3):
            ax = axes[r, j]
            if j >= len(cols) or cols[j][3] is None:
                kind = cols[j][0] if j < len(cols) else "?"
                why = "no trajectory" if j >= len(cols) else (
                    "future rejected" if cols[j][2] is not None and not cols[j][2].accepted else "no imagined primitives")
                empty(ax, f"{kind}: {name}^({kind})", why)
                continue
            kind, _, _, terms = cols[j]
            vals = terms.m_fa if key == "C" else getattr(terms, key)
            raw = None if key == "C" else getattr(terms, f"{key}_raw")
            extra = "" if raw is None else f"  (raw max {np.max(raw, initial=0):.3g})"
            base_map(ax, f"{kind}: {name}^({kind}){extra}")
            heat(ax, vals, "", cbar_label=cbl)
            if raw is not None and np.max(raw, initial=0) <= 0:
                note(ax, NO_SIGNAL[key])
            draw_poses(ax, only=kind, lw=1.2)
            draw_robot(ax)
        ax = axes[r, 3]
        fr = d["favm"]
        if fr is None:
            empty(ax, f"all futures: {name}", "no valid future: m_FA undefined")
            continue
        if key != "C":
            raw = getattr(fr.terms, f"{key}_raw")
            base_map(ax, f"all futures: {name}  (raw max {np.max(raw, initial=0):.3g})")
            heat(ax, getattr(fr.terms, key), "", cbar_label=cbl)
            if np.max(raw, initial=0) <= 0:
                note(ax, NO_SIGNAL[key])
            draw_poses(ax)
        else:
            # Which future contributes most at each candidate (colour), and how much (alpha).
            base_map(ax, "dominant future per candidate\ncolour = argmax_v C^(v), opacity = its value")
            per = [(c[0], c[3]) for c in cols if c[3] is not None]
            C = np.stack([t.m_fa for _, t in per])
            k = np.argmax(C, 0)
            cmax = C.max(0)
            rgba = np.array([(*traj_color(per[i][0]), 0.15 + 0.85 * v) for i, v in zip(k, cmax)])
            sq = ax.scatter(xy[:, 0], xy[:, 1], c=rgba, marker="s", s=10, linewidths=0, zorder=2)
            sized.append((ax, sq, 0.47))
            ax.legend(handles=[Patch(color=traj_color(kd), label=f"C^({kd}) largest") for kd, _ in per],
                      fontsize=7, loc="lower right", framealpha=0.85)
            draw_poses(ax)
        draw_robot(ax)

    # Last row: m̄, m_FA, m_aff and the overview.
    beta = d["beta"]
    vm = d["value_map"].value_map
    ax = axes[5, 0]
    base_map(ax, f"observation map m̄  (○ argmax m̄)\nact + sem + traj + heu, d_t from {vm.heuristic_source}")
    heat(ax, d["m_bar"], "", cbar_label="m̄ (warm = high)")
    draw_argmax(ax, ("obs",))
    draw_robot(ax)
    ax = axes[5, 1]
    if d["m_fa"] is None:
        empty(ax, "FAVM m_FA", "no valid future: m_aff = m̄")
    else:
        base_map(ax, "FAVM m_FA = N(α_sem S + α_exp E − α_risk R)\n(✚ argmax m_FA)")
        heat(ax, d["m_fa"], "", cbar_label="m_FA (warm = high)")
        draw_poses(ax)
        ax.plot(*xy[int(np.argmax(d["m_fa"]))], "P", ms=10, mfc="w", mec="k", zorder=11)
    draw_robot(ax)
    ax = axes[5, 2]
    base_map(ax, f"affordance m_aff = {beta:g}·m̄ + {1 - beta:g}·m_FA\n(○ argmax m̄, ★ argmax m_aff)")
    heat(ax, d["m_aff"], "", vmin=float(np.min(d["m_aff"], initial=0)), vmax=float(np.max(d["m_aff"], initial=1)),
         cbar_label="m_aff (warm = high)")
    draw_argmax(ax)
    if changed:
        ax.annotate("", xy=xy[i_aff], xytext=xy[i_obs], zorder=10,
                    arrowprops=dict(arrowstyle="-|>", color="w", lw=2.2, shrinkA=6, shrinkB=8))
        ax.annotate("", xy=xy[i_aff], xytext=xy[i_obs], zorder=10,
                    arrowprops=dict(arrowstyle="-|>", color="k", lw=1.0, shrinkA=6, shrinkB=8))
    draw_robot(ax)
    # Overview: observed G_obs by label, frontiers, all trajectories, both waypoints, GT target.
    ax = axes[5, 3]
    base_map(ax, "overview: G_obs, frontiers, paths\nwaypoint " + ("MOVED by the FAVM" if changed else
                                                               ("unchanged" if d["m_fa"] is not None else "(no FAVM)")))
    g_obs = d["g_obs"]
    if len(g_obs):
        idx = np.arange(len(g_obs))
        if len(idx) > max_points:
            idx = np.sort(rng.choice(idx, max_points, replace=False))
        go = select_gaussians(g_obs, idx)
        ax.scatter(go.means[:, 0], go.means[:, 1], c=_label_colors(go.labels), s=1.5, marker=".", linewidths=0,
                   zorder=2)
    for f in d["frontiers"]:
        ax.plot(*f.anchor_xy, "^", color="tab:cyan", mec="k", mew=0.5, ms=6, zorder=4)
    draw_poses(ax)
    draw_argmax(ax)
    for obj in sc.target_objects():
        ax.plot(obj.center[0], obj.center[1], "*", ms=14, mfc="none", mec="tab:orange", mew=1.8, zorder=10)
    draw_robot(ax)
    ax.legend(handles=[
        Line2D([], [], marker="o", ls="", mfc="none", mec="k", mew=2, ms=9, label="argmax m̄ (observation only)"),
        Line2D([], [], marker="*", ls="", mfc="w", mec="k", ms=13, label="argmax m_aff (selected)"),
        Line2D([], [], marker="*", ls="", mfc="none", mec="tab:orange", mew=1.8, ms=12,
               label=f"true {sc.target} (sim GT, not known)"),
        Line2D([], [], marker="^", ls="", color="tab:cyan", mec="k", ms=6, label="frontier"),
        Patch(color=str(OCC_GREYS["occupied"]), label="observed occupied"),
        Patch(color=str(OCC_GREYS["negative"]), label="observed pit (negative)"),
        Patch(fc=str(OCC_GREYS["free"]), ec="0.6", label="observed free (white: unknown)"),
    ], fontsize=6, loc="upper right", framealpha=0.85)

    fig.tight_layout(rect=(0, 0, 1, 0.975))
    # Candidate markers sized in metres now that the axes have their final size.
    fig.canvas.draw()
    for ax, coll, size_m in sized:
        bb = ax.get_window_extent()
        x0, x1 = ax.get_xlim()
        pt_per_m = bb.width / (x1 - x0) * 72.0 / fig.dpi
        coll.set_sizes([(size_m * pt_per_m) ** 2])
    fig.savefig(path, dpi=dpi)
    plt.close(fig)


def make_title(d: dict) -> str:
    sc = d["scenario"]
    res = d["imagination"]
    wm = d["world_model"]
    n_acc = res.num_accepted
    oracle = "  [ORACLE world model: simulation-only UPPER BOUND]" if res.is_oracle else ""
    changed = d["m_fa"] is not None and d["i_obs"] != d["i_aff"]
    look = f", {d['n_views']} views (look-around)" if d["look_around"] else ", start view only"
    return (f"Future-Aware Value Map — {sc.name}: world model '{wm.name}'{oracle}\n"
            f"{n_acc}/{len(res.futures)} futures accepted{look}, {len(d['candidates'].xy)} candidates, β = {d['beta']:g}, "
            f"sampler clearance: {'GT map (sim shortcut)' if d['clearance'] == 'gt' else 'observed map'}; "
            + ("no valid FAVM: m_aff = m̄" if d["m_fa"] is None else
               f"waypoint {'CHANGED by the FAVM' if changed else 'unchanged'}"))


def main(argv=None) -> int:
    ap = ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", required=True, help="scenario YAML file")
    ap.add_argument("--world-model", default="oracle", help="layout | oracle | noisy_oracle (| none | remote)")
    ap.add_argument("--out", required=True, help="output PNG")
    ap.add_argument("--json", default=None, help="optional JSON summary")
    ap.add_argument("--beta", type=float, default=0.5, help="β of m_aff = β m̄ + (1 − β) m_FA (paper: 0.5)")
    ap.add_argument("--look-around", action="store_true", help="also integrate a 360° turn in place")
    ap.add_argument("--look-frames", type=int, default=8, help="views of the look-around turn (with the start view)")
    ap.add_argument("--clearance", choices=("gt", "observed"), default="gt",
                    help="occupancy the sampler checks the paths' clearance against: gt = the ground-truth map "
                         "(simulation shortcut, as scripts/show_imagination.py), observed = the mapper's (as the navigator)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--width", type=int, default=None, help="render width (default: go2.yaml camera)")
    args = ap.parse_args(argv)
    if not 0.0 <= args.beta <= 1.0:
        ap.error(f"--beta must be in [0, 1] (got {args.beta})")
    try:  # the arguments, before any work (evaluation/cli.py: one line, exit 2)
        check_world_model(args.world_model)
        load_scenario_arg(args.scenario)
    except UsageError as e:
        return fail(PROG, e)

    d = build_decision(args.scenario, args.world_model, beta=args.beta, look_around=args.look_around,
                       look_frames=args.look_frames, seed=args.seed, width=args.width,
                       clearance=args.clearance)
    draw_favm_figure(args.out, d, title=make_title(d))
    doc = summary(d)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(doc, f, indent=1)
    print(f"{doc['world_model']}{' (oracle)' if doc['is_oracle'] else ''}: {doc['candidates']} candidates, "
          f"argmax m̄ {doc['argmax_obs']} -> argmax m_aff {doc['argmax_aff']} "
          f"({'changed' if doc['changed'] else 'unchanged'})")
    for k, v in doc["per_trajectory"].items():
        print(f"  {k}: S_max {v['S_max']:.3g}  E_max {v['E_max']:.3g}  R_max {v['R_max']:.3g}  argmax C {v['C_argmax']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
