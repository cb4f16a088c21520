"""Showing one imagination decision: the scenario's start frame, a JSON summary, a matplotlib
figure in the spirit of the paper's "3DGS generation and fusion" figure, and Meshcat drawing.

Nothing here is used by the navigator; scripts/show_imagination.py is the command line.
"""

import dataclasses
import math

import numpy as np

from scenes import categories
from systems.gaussians import SOURCE_OBS, Gaussians, select_gaussians
from systems.imagination.pipeline import ImaginationResult
from systems.imagination.rendering import render_gaussians, scaled_intrinsics
from systems.types import RgbdFrame

# Trajectory colours (RGB in [0, 1]) used everywhere: L blue, R red, U green.
TRAJ_COLORS = {"L": (0.12, 0.47, 0.85), "R": (0.86, 0.20, 0.18), "U": (0.15, 0.65, 0.25)}
_OTHER = (0.6, 0.3, 0.8)


def traj_color(kind: str):
    return TRAJ_COLORS.get(kind, _OTHER)


def start_pose(scenario) -> np.ndarray:
    """X_WB of the scenario's start: B on the floor under the base centre, x forward, yaw from start."""
    yaw = math.radians(scenario.start.yaw_deg)
    X_WB = np.eye(4)
    X_WB[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
    X_WB[:2, 3] = scenario.start.xy
    return X_WB


def render_start_frame(scenario, *, caster=None, camera=None, width: int | None = None,
                       height: int | None = None):
    """The start view of a scenario, ray-cast (SceneRaycaster) with the go2.yaml camera mount.

    Returns (RgbdFrame with ground-truth labels, X_WB, caster).
    """
    from models.go2.params import load_go2_params
    from scenes.mesh import SceneRaycaster, scenario_mesh

    cam = load_go2_params().camera if camera is None else camera
    w = cam.width if width is None else int(width)
    h = cam.height if height is None else int(height)
    K = cam.intrinsics(w, h)
    X_WB = start_pose(scenario)
    X_WC = X_WB @ cam.X_BC()
    caster = SceneRaycaster(scenario_mesh(scenario)) if caster is None else caster
    depth, labels, rgb, _ = caster.render(K, X_WC, w, h, cam.depth_min, cam.depth_max)
    frame = RgbdFrame(rgb=rgb, depth=depth, labels=labels, K=K, X_WC=X_WC, timestamp=0.0, source="replay")
    return frame, X_WB, caster


def _cat_name(cat_id) -> str:
    try:
        return categories.by_id(int(cat_id)).name
    except KeyError:
        return f"id_{int(cat_id)}"


def _finite(x) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def pose_summary(X_WC: np.ndarray) -> dict:
    """{p_W, yaw, pitch} of a camera pose: yaw = heading of the optical axis (z_C) in W,
    pitch = its angle below the horizon (positive looks down), radians."""
    d = X_WC[:3, 2]
    return {"p_W": [float(v) for v in X_WC[:3, 3]],
            "yaw": float(math.atan2(d[1], d[0])),
            "pitch": float(math.atan2(-d[2], math.hypot(d[0], d[1]))) + 0.0}


def imagination_summary(sampler_result, result: ImaginationResult) -> dict:
    """The JSON document of scripts/show_imagination.py (schema in that script's doc)."""
    occ = getattr(sampler_result, "occluder", None)
    occ_doc = None
    if occ is not None:
        occ_doc = {"category": _cat_name(occ.category), "center_xy": [float(v) for v in occ.center],
                   "radius": float(occ.radius), "d_c": float(occ.d_c),
                   "theta_min": float(occ.theta_min), "theta_max": float(occ.theta_max)}
    trajs = [{"kind": str(t.kind), "valid": bool(t.valid), "reason": str(t.reason),
              "poses": [pose_summary(X) for X in np.asarray(t.poses).reshape(-1, 4, 4)]}
             for t in getattr(sampler_result, "trajectories", [])]
    futures = [{"kind": f.kind, "scale": _finite(f.scale), "overlap": float(f.overlap), "accepted": bool(f.accepted),
                "reason": f.reason, "num_gaussians": int(f.num_gaussians), "labels": dict(f.labels)}
               for f in result.futures]
    return {"occluder": occ_doc, "trajectories": trajs, "futures": futures}


# ----------------------------------------------------------------------------------------------
# Matplotlib figure
# ----------------------------------------------------------------------------------------------


def _label_colors(labels: np.ndarray) -> np.ndarray:
    out = np.empty((len(labels), 3))
    for lab in np.unique(labels):
        try:
            c = categories.by_id(int(lab)).color
        except KeyError:
            c = (0.5, 0.5, 0.5)
        out[labels == lab] = c
    return out


def _subsample(g: Gaussians, n: int, seed: int = 0) -> Gaussians:
    if len(g) <= n:
        return g
    return select_gaussians(g, np.sort(np.random.default_rng(seed).choice(len(g), n, replace=False)))


def _topdown(ax, g: Gaussians, colors, *, s=1.0, zorder=2, order_by_z=True, alpha=1.0):
    if len(g) == 0:
        return
    o = np.argsort(g.means[:, 2]) if order_by_z else np.arange(len(g))  # higher points drawn on top
    ax.scatter(g.means[o, 0], g.means[o, 1], c=np.asarray(colors)[o], s=s, marker=".", linewidths=0,
               zorder=zorder, alpha=alpha)


def draw_imagination_figure(path, scenario, frame: RgbdFrame, sampler_result, result: ImaginationResult,
                            g_obs: Gaussians, *, title: str = "", nav_grid=None, max_points: int = 40000):
    """Writes a PNG: current view, per trajectory L/R/U the imagined Gaussians top-down (coloured
    by label) and one virtual view splatted from the future, the merged future, and the poses
    drawn top-down over the ground-truth map."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Patch

    (x0, y0), (x1, y1) = scenario.floor_rect()
    ext = (x0 - 0.3, x1 + 0.3, y0 - 0.3, y1 + 0.3)
    trajs = list(getattr(sampler_result, "trajectories", []))
    n_col = max(3, len(trajs)) + 1
    fig, axes = plt.subplots(3, n_col, figsize=(4.3 * n_col, 11.5))
    fig.suptitle(title or "trajectory-conditioned imagination", fontsize=13)

    def setup_map(ax, t):
        ax.set_xlim(ext[0], ext[1])
        ax.set_ylim(ext[2], ext[3])
        ax.set_aspect("equal")
        ax.set_title(t, fontsize=10)
        ax.tick_params(labelsize=7)
        if nav_grid is not None:
            sp = nav_grid.spec
            img = np.ones(nav_grid.blocked.shape + (3,))
            img[nav_grid.blocked > 0] = (0.55, 0.55, 0.55)
            img[nav_grid.hazard > 0] = (0.95, 0.8, 0.4)
            img[~nav_grid.floor] = (0.25, 0.25, 0.25)
            ax.imshow(img, origin="lower", extent=(sp.origin[0], sp.origin[0] + sp.shape[1] * sp.resolution,
                                                   sp.origin[1], sp.origin[1] + sp.shape[0] * sp.resolution),
                      alpha=0.35, zorder=0, interpolation="nearest")

    def draw_robot(ax):
        c = frame.X_WC[:3, 3]
        d = frame.X_WC[:3, 2]
        ax.plot(c[0], c[1], "ko", ms=4, zorder=6)
        ax.annotate("", xy=(c[0] + 0.6 * d[0], c[1] + 0.6 * d[1]), xytext=(c[0], c[1]), zorder=6,
                    arrowprops=dict(arrowstyle="-|>", color="k", lw=1.5))

    target_id = scenario.target_category.id

    def draw_targets(ax, g):
        """Target-category primitives drawn large on top (the hidden cat must be visible)."""
        if len(g) == 0:
            return
        m = g.labels == target_id
        if np.any(m):
            ax.scatter(g.means[m, 0], g.means[m, 1], s=9, c=[categories.by_id(target_id).color],
                       edgecolors="k", linewidths=0.3, zorder=8)

    # Row 0: current view, its labels, the GT map with trajectories, the merged future.
    ax = axes[0, 0]
    ax.imshow(frame.rgb)
    ax.set_title("current view (RGB)", fontsize=10)
    ax.axis("off")
    ax = axes[0, 1]
    lab = np.asarray(frame.labels)
    if lab.size:
        ax.imshow(_label_colors(lab.ravel()).reshape(lab.shape + (3,)))
    ax.set_title("current view (labels)", fontsize=10)
    ax.axis("off")
    ax = axes[0, 2]
    setup_map(ax, "GT map, observed G_obs, occluder and trajectories")
    _topdown(ax, _subsample(g_obs, max_points), _label_colors(_subsample(g_obs, max_points).labels), s=1.5)
    occ = getattr(sampler_result, "occluder", None)
    if occ is not None:
        ax.add_patch(Circle(occ.center, occ.d_c, fill=False, ls="--", color="k", lw=0.8, zorder=3))
        if len(occ.boundary):
            b = np.vstack([occ.boundary, occ.boundary[:1]])
            ax.plot(b[:, 0], b[:, 1], "k-", lw=1.2, zorder=3)
    for t in trajs:
        P = np.asarray(t.poses).reshape(-1, 4, 4)
        if len(P) == 0:
            continue
        col = traj_color(t.kind)
        ax.plot(P[:, 0, 3], P[:, 1, 3], color=col, lw=1.2, zorder=4, ls="-" if t.valid else ":")
        step = max(1, len(P) // 8)
        ax.quiver(P[::step, 0, 3], P[::step, 1, 3], P[::step, 0, 2], P[::step, 1, 2], color=col,
                  scale=18, width=0.004, zorder=5)
        ax.text(P[-1, 0, 3], P[-1, 1, 3], f" {t.kind}", color=col, fontsize=9, weight="bold", zorder=6)
    draw_robot(ax)
    for obj in scenario.target_objects():
        ax.plot(obj.center[0], obj.center[1], "*", color="none", mec="k", ms=13, zorder=7)
    ax = axes[0, 3]
    setup_map(ax, "merged future G_fuse (grey obs, colour = trajectory)")
    gf = _subsample(result.g_fuse, 2 * max_points)
    kinds = {f.traj_id: f.kind for f in result.futures}
    cols = np.array([(0.7, 0.7, 0.7) if s == SOURCE_OBS else traj_color(kinds.get(int(t), ""))
                     for s, t in zip(gf.source, gf.traj_id)]) if len(gf) else np.zeros((0, 3))
    _topdown(ax, gf, cols, s=1.5)
    draw_robot(ax)
    for c in range(4, n_col):
        axes[0, c].axis("off")

    # Rows 1-2: per trajectory the imagined Gaussians (labels) and a virtual view.
    H, W = frame.depth.shape
    vw = 240
    vh = max(1, int(round(H * vw / W)))
    Kv = scaled_intrinsics(frame.K, W, H, vw, vh)
    for i in range(n_col - 1):
        ax1, ax2 = axes[1, i], axes[2, i]
        if i >= len(trajs):
            ax1.axis("off")
            ax2.axis("off")
            continue
        t = trajs[i]
        f = result.futures[i] if i < len(result.futures) else None
        g = result.aligned[i] if i < len(result.aligned) else Gaussians()
        status = "no future" if f is None else (
            f"s={f.scale:.3g}, overlap={f.overlap:.2f}, n={f.num_gaussians}" if f.accepted else f"rejected: {f.reason[:48]}")
        setup_map(ax1, f"{t.kind}: imagined G̃ ({status})")
        gs = _subsample(g, max_points)
        _topdown(ax1, gs, _label_colors(gs.labels), s=1.5)
        draw_targets(ax1, g)
        P = np.asarray(t.poses).reshape(-1, 4, 4)
        if len(P):
            ax1.plot(P[:, 0, 3], P[:, 1, 3], "-", color=traj_color(t.kind), lw=1.0, zorder=4)
        draw_robot(ax1)
        if len(g) and len(P):
            gv = dataclasses.replace(g, radii=1.6 * g.radii)  # discs overlap: no see-through gaps in the picture
            _, rgb, _ = render_gaussians(gv, Kv, P[-1], vw, vh, disc_min_px=1.0, disc_max_px=12.0)
            ax2.imshow(np.clip(rgb, 0, 1))
            ax2.set_title(f"{t.kind}: virtual view (splat, last pose)", fontsize=10)
        else:
            ax2.text(0.5, 0.5, "no imagined Gaussians", ha="center", va="center", transform=ax2.transAxes)
            ax2.set_title(f"{t.kind}: virtual view", fontsize=10)
        ax2.set_xticks([])
        ax2.set_yticks([])
    # Last column rows 1-2: merged labels and the per-future table.
    ax = axes[1, n_col - 1]
    setup_map(ax, f"merged future, coloured by label (large: {scenario.target_category.name})")
    _topdown(ax, gf, _label_colors(gf.labels) if len(gf) else np.zeros((0, 3)), s=1.5)
    draw_targets(ax, result.g_fuse)
    draw_robot(ax)
    present = []
    if len(gf):
        u, cnt = np.unique(gf.labels, return_counts=True)
        present = sorted(int(x) for x, c in zip(u, cnt) if c >= 0.002 * len(gf) or x == target_id)[:14]
    handles = [Patch(color=categories.by_id(c).color, label=_cat_name(c)) for c in present
               if c in {k.id for k in categories.all_categories()}]
    ax.legend(handles=handles, fontsize=7, loc="upper left", ncol=2, framealpha=0.8)
    ax = axes[2, n_col - 1]
    ax.axis("off")
    lines = [f"backend: {result.backend}{'  [ORACLE: simulation upper bound]' if result.is_oracle else ''}",
             result.reason[:80], ""]
    for f in result.futures:
        top = sorted(((v, k) for k, v in f.labels.items() if k not in ("wall", "floor", "unknown")), reverse=True)[:3]
        lines.append(f"{f.kind}: {'accepted' if f.accepted else 'REJECTED'}  s={f.scale:.3g}  overlap={f.overlap:.2f}")
        lines.append(f"    n={f.num_gaussians}  top: " + ", ".join(f"{k} {v}" for v, k in top))
        if not f.accepted:
            lines.append(f"    {f.reason[:60]}")
    lines.append("")
    lines.append(f"G_img {len(result.g_img)}  G_fuse {len(result.g_fuse)}")
    ax.text(0.0, 1.0, "\n".join(lines), va="top", ha="left", family="monospace", fontsize=8, transform=ax.transAxes)
    fig.tight_layout(rect=(0, 0, 1, 0.97))
    fig.savefig(path, dpi=90)
    plt.close(fig)


# ----------------------------------------------------------------------------------------------
# Meshcat
# ----------------------------------------------------------------------------------------------


def _frustum_segments(K: np.ndarray, X_WC: np.ndarray, width: int, height: int, depth: float):
    """Start and end points (3, 8) of the frustum edges of a camera to ``depth``."""
    corners = np.array([[0, 0], [width, 0], [width, height], [0, height]], float)
    rays = np.column_stack([(corners[:, 0] - K[0, 2]) / K[0, 0], (corners[:, 1] - K[1, 2]) / K[1, 1], np.ones(4)])
    p_C = rays * depth
    p_W = p_C @ X_WC[:3, :3].T + X_WC[:3, 3]
    o = np.repeat(X_WC[:3, 3][None], 4, 0)
    start = np.vstack([o, p_W])
    end = np.vstack([p_W, np.roll(p_W, -1, 0)])
    return np.asfortranarray(start.T), np.asfortranarray(end.T)


def draw_imagination_meshcat(meshcat, frame: RgbdFrame, sampler_result, imagination_result: ImaginationResult,
                             prefix: str = "imagination", *, frustum_depth: float = 0.6, pose_frustum_depth: float = 0.15,
                             point_size: float = 0.03, max_points: int = 60000) -> None:
    """Draws one decision in Meshcat: the current view frustum (white), each trajectory's poses as
    small frusta and its path (L blue, R red, U green; dotted grey if invalid), and each accepted
    future's imagined Gaussians as a point cloud in its trajectory's colour.  Replaces ``prefix``."""
    from pydrake.geometry import Rgba
    from pydrake.perception import BaseField, Fields, PointCloud

    meshcat.Delete(prefix)
    H, W = frame.depth.shape if np.ndim(frame.depth) == 2 else (480, 640)
    K = np.asarray(frame.K, float)
    if np.all(np.isfinite(frame.X_WC)):
        s, e = _frustum_segments(K, np.asarray(frame.X_WC, float), W, H, frustum_depth)
        meshcat.SetLineSegments(f"{prefix}/current_view", s, e, 3.0, Rgba(1, 1, 1, 1))
    for i, t in enumerate(getattr(sampler_result, "trajectories", [])):
        P = np.asarray(t.poses, float).reshape(-1, 4, 4)
        if len(P) == 0 or not np.all(np.isfinite(P)):
            continue
        c = traj_color(t.kind) if t.valid else (0.5, 0.5, 0.5)
        rgba = Rgba(c[0], c[1], c[2], 1.0)
        name = f"{prefix}/trajectories/{i}_{t.kind}"
        meshcat.SetLine(f"{name}/path", np.asfortranarray(P[:, :3, 3].T), 2.0, rgba)
        starts, ends = zip(*(_frustum_segments(K, X, W, H, pose_frustum_depth) for X in P))
        meshcat.SetLineSegments(f"{name}/poses", np.asfortranarray(np.hstack(starts)),
                                np.asfortranarray(np.hstack(ends)), 1.0, rgba)
    futures = imagination_result.futures if imagination_result is not None else []
    for i, f in enumerate(futures):
        g = imagination_result.aligned[i] if i < len(imagination_result.aligned) else Gaussians()
        if not f.accepted or len(g) == 0:
            continue
        g = _subsample(g, max_points, seed=i)
        cloud = PointCloud(len(g), Fields(BaseField.kXYZs | BaseField.kRGBs))
        cloud.mutable_xyzs()[:] = g.means.T.astype(np.float32)
        c = np.asarray(traj_color(f.kind))
        cloud.mutable_rgbs()[:] = np.repeat((255 * c).astype(np.uint8)[:, None], len(g), 1)
        meshcat.SetObject(f"{prefix}/futures/{i}_{f.kind}", cloud, point_size, Rgba(1, 1, 1, 1))
