"""The imagination stage's pure core (paper Section 3.1 and Appendix C, every equation).

For each camera trajectory τ^(v) of the ensemble (systems/imagination/occluder_sampler.py):

1. Request.  τ̂^(v) = T_ŴW τ^(v) (Ŵ = the current camera frame C_t, base.X_WhatC_from_world);
   Ĝ^(v) = Φ(I_t, D_t, q̂_t, τ̂^(v)) from any ``WorldModel`` (systems/imagination/world_models/base.py).
2. Scale alignment.  D̂^(v) = z-buffer splat of Ĝ^(v) at the current view (identity pose in Ŵ,
   intrinsics K rescaled to ``align_width``), Ω = {p : D(p) > 0, D̂(p) > 0}, outlier ratios
   removed (``outlier_rule``), s^(v) = median_{p∈Ω} D(p) / D̂(p).  overlap = |Ω| / |{p : D(p) > 0}|
   with Ω from the disc footprint; the ratios use D̂ = the mean depth of the primitive centres that
   the disc z-buffer shows in each pixel (``ratio_at = "centres"``: a disc writes one depth over its
   footprint, which biases slanted surfaces such as the floor ~2 % towards the camera).
   Rejected (with a reason): overlap < ``min_overlap``, |Ω| < ``min_overlap_pixels``, s
   non-finite or outside [``scale_min``, ``scale_max``].
   A metric backend (``ImaginedScene.is_metric``, e.g. ``learned``) is checked, not rescaled:
   s^(v) is still estimated and recorded (``scale``, ``scale_deviates`` beyond
   ``metric_scale_tolerance``), the transform uses s = 1 and c_align = 1, and a failed estimate
   does not reject the future (world_models/base.py, "Protocol growth").
3. Transform to W.  μ̃ = R_t (s μ̂) + t_t,  rad̃ = s rad̂  with (R_t, t_t) = X_WC.
4. Semantic transfer.  Every available labelled view m (the current observation; the virtual
   views a backend returns in ``ImaginedScene.info["views"]``), p_i^(m) = π(K T_{C_m←W} μ_i), a
   vote only if p_i is inside the image and |D_rend^(m) − D_obs^(m)(p_i)| < τ_d (D_rend = the
   primitive's own depth in view m); ℓ_i = argmax_c Σ_m w_i^(m) 1[Y^(m)(p_i) = c] with
   w_i^(m) = view weight × (1 − |ΔD| / τ_d).  No valid vote: the backend's label is kept.
5. Confidence.  c_i = c_backend · c_align with c_align = min(1, overlap / full_overlap)
   · inlier fraction: one confidence per primitive, the backend's own (``ImaginedScene``
   confidences; a FlashWorld PLY without one gets its opacity at the format boundary,
   world_models/flashworld_format.py), never multiplied by the opacity again.
6. Fusion.  G_img = ∪_v G̃^(v) merged in a voxel grid (``voxel``):
   μ_κ = Σ w_i μ_i / Σ w_i (also colour, radius, opacity), ℓ_κ = argmax_c Σ w_i 1[ℓ_i = c],
   w_i = c_i, traj id = weighted majority, c_κ = (Σ w_i c_i / Σ w_i) · label agreement
   (inconsistent labels across trajectories keep low confidence).
   G_fuse = Merge(G_obs ∪ G_img): an observed member makes a voxel observed.  With
   ``observed_voxels = "keep"`` (default) observed primitives pass through verbatim and
   imagined voxels that coincide with an observed voxel are absorbed by it; with "merge" the
   touched observed voxels are re-merged with their imagined members (observed weight ×
   ``obs_weight``, the mean clamped to its voxel, source obs).  Either way imagination never
   deletes an observed primitive's voxel nor relabels its source: it never frees an occupied cell.
   Only imagined primitives are joined against observed voxels (hash join on voxel keys after
   a bounding-box prefilter), so the cost does not grow with re-voxelising G_obs.

Where each step lives: the world-model protocol in systems/imagination/world_models/base.py (1),
alignment.py (2, 3; the renderer in rendering.py), transfer.py (4), fusion.py (6), the
configuration in config.py; this module runs the steps for an ensemble (:func:`imagine_futures`)
and records every future.

Failure handling (DESIGN.md §9): :func:`imagine_futures` never raises because of a backend or a
bad frame; every future carries ``accepted`` and a ``reason``.
"""

import dataclasses
import math
import time

import numpy as np

from scenes import categories
from systems.gaussians import SOURCE_IMG, Gaussians, gaussians_problems, select_gaussians
from systems.imagination.alignment import align_scale, alignment_view, to_world
from systems.imagination.config import ImaginationConfig, check_config
from systems.imagination.fusion import fuse
from systems.imagination.observed_map import build_observed_map
from systems.imagination.transfer import LabelledView, transfer_labels, virtual_views
from systems.imagination.world_models.base import ImaginationRequest, ImaginedScene, X_WhatC_from_world
from systems.types import RgbdFrame
from systems.voxels import small_codes


@dataclasses.dataclass(kw_only=True)
class FutureRecord:
    """One future of the ensemble, accepted or rejected (never silently dropped)."""

    kind: str = ""  # trajectory kind "L" | "R" | "U"
    traj_id: int = -1  # index of the trajectory in the ensemble (= Gaussians.traj_id)
    backend: str = ""  # ImaginedScene.backend
    is_oracle: bool = False
    accepted: bool = False
    reason: str = ""  # "ok" or why it was rejected
    scale: float = math.nan  # s^(v)
    overlap: float = 0.0
    inlier_fraction: float = 0.0
    alignment_confidence: float = 0.0
    num_gaussians: int = 0  # primitives of this future in W (before the cross-future voxel merge)
    labels: dict = dataclasses.field(default_factory=dict)  # category name -> count after semantic transfer
    num_transferred: int = 0  # primitives whose label came from a depth-consistent vote
    num_views: int = 0  # labelled views used for the transfer
    is_metric: bool = False  # the backend's scene is metric: the scale was checked, not applied (base.py)
    scale_applied: float = math.nan  # the scale used for the transform to W (s^(v), or 1 for a metric scene)
    scale_deviates: bool = False  # metric scene whose measured s is outside metric_scale_tolerance
    num_own_labels_kept: int = 0  # primitives that kept the backend's own label (no view voted; own_labels scenes)
    wall_time_s: float = 0.0  # backend + alignment + transfer
    backend_time_s: float = 0.0  # the backend's own wall time (ImaginedScene.wall_time_s)
    backend_info: dict = dataclasses.field(default_factory=dict)  # ImaginedScene.info without bulky arrays


@dataclasses.dataclass(kw_only=True)
class ImaginationResult:
    futures: list = dataclasses.field(default_factory=list)  # FutureRecord per trajectory (same order)
    aligned: list = dataclasses.field(default_factory=list)  # Gaussians in W per future (empty if rejected)
    g_img: Gaussians = dataclasses.field(default_factory=Gaussians)  # ∪ G̃^(v), voxel-merged, imagined only, W
    g_fuse: Gaussians = dataclasses.field(default_factory=Gaussians)  # Merge(G_obs ∪ G_img), W
    is_oracle: bool = False  # an oracle (simulation upper bound) produced (or was asked for) these futures
    backend: str = ""
    reason: str = ""
    timings_ms: dict = dataclasses.field(default_factory=dict)
    fusion_stats: dict = dataclasses.field(default_factory=dict)

    @property
    def num_accepted(self) -> int:
        return sum(1 for f in self.futures if f.accepted)


def _label_histogram(labels: np.ndarray) -> dict:
    out = {}
    labels = np.asarray(labels)
    if len(labels) == 0:
        return out
    u, code = small_codes(labels)
    c = np.bincount(code, minlength=len(u))
    for lab, cnt in zip(u, c):
        try:
            name = categories.by_id(int(lab)).name
        except KeyError:
            name = f"id_{int(lab)}"
        out[name] = int(cnt)
    return out


def _child_seed(seed: int, i: int) -> int:
    return int(np.random.SeedSequence([abs(int(seed)), i]).generate_state(1)[0] & 0x7FFFFFFF)


def _small_info(info) -> dict:
    if not isinstance(info, dict):
        return {}
    out = {}
    for k, val in info.items():
        if k == "views":
            continue
        if isinstance(val, (bool, int, float, str)) or val is None:
            out[k] = val
        elif isinstance(val, (list, tuple)) and len(val) <= 16 and all(isinstance(x, (int, float, str)) for x in val):
            out[k] = list(val)
    return out


def _structure_problems(g) -> list:
    """Cheap shape checks of the observed map (its values are the Mapper's responsibility; a full
    gaussians_problems pass over 200k primitives would cost more than the fusion)."""
    if not isinstance(g, Gaussians):
        return [f"not a Gaussians: {type(g).__name__}"]
    n = len(g)
    out = []
    for name in ("means", "colors", "radii", "opacities", "labels", "confidences", "source", "traj_id"):
        a = getattr(g, name)
        if not isinstance(a, np.ndarray) or a.shape[:1] != (n,) or (name in ("means", "colors") and a.shape != (n, 3)):
            out.append(f"{name}: shape {getattr(a, 'shape', None)} does not match {n} primitives")
    return out


def _frame_labels(frame):
    """The label image, or None when the frame has none (an empty array or None)."""
    lab = getattr(frame, "labels", None)
    return np.asarray(lab) if lab is not None and np.size(lab) else None


def _frame_problems(frame) -> list:
    if not isinstance(frame, RgbdFrame):
        return [f"frame is not an RgbdFrame ({type(frame).__name__})"]
    depth = np.asarray(frame.depth)
    rgb = np.asarray(frame.rgb)
    if rgb.size == 0 and depth.ndim == 2:
        rgb = np.zeros(depth.shape + (3,), np.uint8)
    labels = _frame_labels(frame)
    try:
        req = ImaginationRequest(rgb=rgb, depth=depth, labels=labels, K=np.asarray(frame.K, float),
                                 X_WC=np.asarray(frame.X_WC, float), kind="", X_WhatC=np.eye(4)[None])
        return req.problems()
    except Exception as e:  # noqa: BLE001 - malformed arrays
        return [f"malformed frame: {type(e).__name__}: {e}"]


def imagine_futures(frame: RgbdFrame, trajectories: list, world_model, g_obs: Gaussians | None,
                    config: ImaginationConfig | None = None, seed: int = 0, *,
                    text_prompt: str = "", occupancy=None) -> ImaginationResult:
    """Imagines, aligns, labels and fuses one future per trajectory (module doc).

    trajectories: CameraTrajectory list (poses X_WC in W); invalid ones are recorded as rejected.
    world_model: any object with ``imagine(ImaginationRequest) -> ImaginedScene`` and
    ``is_oracle``.  g_obs: the observed Gaussians (W); None = none.  occupancy: the navigator's
    OccupancyMap (None = none); with it, a backend that declares an ``observed_map_spec`` gets
    the request's ``observed_map`` (built once per call from occupancy + g_obs, base.py); other
    backends never see it.  Never raises because of the
    backend, the frame or the trajectories: each future is accepted or rejected with a reason.
    Raises ValueError only for an invalid ``config``.
    """
    config = ImaginationConfig() if config is None else config
    check_config(config)
    t_start = time.perf_counter()
    g_obs = Gaussians() if g_obs is None else g_obs
    trajectories = list(trajectories or [])
    wm_oracle = bool(getattr(world_model, "is_oracle", False))
    wm_name = str(getattr(world_model, "name", type(world_model).__name__))
    res = ImaginationResult(is_oracle=wm_oracle, backend=wm_name, g_fuse=g_obs)
    timings = {"backend": 0.0, "align": 0.0, "transfer": 0.0, "fusion": 0.0}
    obs_problems = _structure_problems(g_obs)
    problems = _frame_problems(frame)

    def reject_all(reason):
        for i, tr in enumerate(trajectories):
            res.futures.append(FutureRecord(kind=str(getattr(tr, "kind", "")), traj_id=i, reason=reason,
                                            is_oracle=wm_oracle))
            res.aligned.append(Gaussians())
        res.reason = reason
        res.timings_ms = {k: 1e3 * v for k, v in timings.items()}
        res.timings_ms["total"] = 1e3 * (time.perf_counter() - t_start)
        return res

    if obs_problems:
        return reject_all("bad observed map (left unchanged): " + "; ".join(obs_problems))
    if problems:
        return reject_all("bad frame: " + "; ".join(problems))
    if not callable(getattr(world_model, "imagine", None)):
        return reject_all(f"world model {wm_name!r} has no imagine()")
    depth = np.asarray(frame.depth)
    rgb = np.asarray(frame.rgb)
    if rgb.size == 0:
        rgb = np.zeros(depth.shape + (3,), np.uint8)
    labels = _frame_labels(frame)
    K = np.asarray(frame.K, float)
    X_WC = np.asarray(frame.X_WC, float)
    align_view = None
    cur_view = [LabelledView(K=K, X_WC=X_WC, depth=depth, labels=labels, weight=config.current_view_weight)] \
        if labels is not None else []
    obs_map = None
    map_spec = getattr(world_model, "observed_map_spec", None)
    if map_spec is not None and occupancy is not None:
        try:
            obs_map = build_observed_map(occupancy, g_obs, X_WC, map_spec)
        except Exception as e:  # noqa: BLE001 - a malformed map: the backend gets none (it may reject)
            obs_map = None
            res.reason = f"observed map not built: {type(e).__name__}: {e}"

    for i, tr in enumerate(trajectories):
        t0 = time.perf_counter()
        rec = FutureRecord(kind=str(getattr(tr, "kind", "")), traj_id=i, is_oracle=wm_oracle, backend=wm_name)
        res.futures.append(rec)
        res.aligned.append(Gaussians())
        if not getattr(tr, "valid", False):
            rec.reason = f"trajectory not valid ({getattr(tr, 'reason', '')})"
            continue
        try:
            poses = np.asarray(getattr(tr, "poses", np.zeros((0, 4, 4))), dtype=float)
        except (TypeError, ValueError) as e:
            rec.reason = f"trajectory poses are not an array: {e}"
            continue
        if poses.ndim != 3 or poses.shape[1:] != (4, 4) or len(poses) == 0:
            rec.reason = f"trajectory must have (N_pose >= 1, 4, 4) poses, got shape {poses.shape}"
            continue
        if not np.all(np.isfinite(poses)):
            rec.reason = "trajectory poses are not finite"
            continue
        req = ImaginationRequest(rgb=rgb, depth=depth, labels=labels, K=K, X_WC=X_WC, kind=rec.kind,
                                 X_WhatC=X_WhatC_from_world(X_WC, poses), traj_id=i, seed=_child_seed(seed, i),
                                 text_prompt=text_prompt, observed_map=obs_map)
        tb = time.perf_counter()
        try:
            scene = world_model.imagine(req)
        except Exception as e:  # noqa: BLE001 - any backend failure rejects this future only
            timings["backend"] += time.perf_counter() - tb
            rec.reason = f"backend raised {type(e).__name__}: {e}"
            rec.wall_time_s = time.perf_counter() - t0
            continue
        timings["backend"] += time.perf_counter() - tb
        if not isinstance(scene, ImaginedScene):
            rec.reason = f"backend returned {type(scene).__name__}, not an ImaginedScene"
            continue
        try:
            rec.backend = str(scene.backend)
            rec.is_oracle = bool(scene.is_oracle) or wm_oracle
            res.is_oracle |= rec.is_oracle
            rec.backend_time_s = float(scene.wall_time_s)
            rec.backend_info = _small_info(scene.info)
            rec.is_metric = bool(getattr(scene, "is_metric", False))
            own_labels = bool(getattr(scene, "own_labels", False))
        except (TypeError, ValueError) as e:
            rec.reason = f"malformed ImaginedScene: {e}"
            continue
        g = scene.gaussians
        gp = gaussians_problems(g)
        if gp:
            rec.reason = "backend returned invalid Gaussians: " + "; ".join(gp[:3])
            continue
        if len(g) == 0:
            rec.reason = f"backend {rec.backend!r} returned no Gaussians"
            continue
        if len(g) > config.max_gaussians:
            sel = np.sort(np.random.default_rng(req.seed).choice(len(g), config.max_gaussians, replace=False))
            g = select_gaussians(g, sel)
        # New provenance arrays; every other field is replaced (never written) below, so the
        # backend's arrays stay untouched without a full copy.
        g = dataclasses.replace(g, source=np.full(len(g), SOURCE_IMG, np.uint8), traj_id=np.full(len(g), i, np.int16))
        ta = time.perf_counter()
        if align_view is None:
            align_view = alignment_view(depth, K, config)
        est = align_scale(g, depth, K, config, view=align_view)
        rec.scale, rec.overlap, rec.inlier_fraction = est.scale, est.overlap, est.inlier_fraction
        rec.alignment_confidence = est.confidence
        if rec.is_metric:
            # A metric backend: the scale is checked, never applied (base.py); a failed estimate
            # (no overlap) leaves it unchecked instead of rejecting the future.
            c_align, scale = 1.0, 1.0
            rec.scale_deviates = bool(est.ok and abs(math.log(est.scale)) > math.log1p(config.metric_scale_tolerance))
            rec.backend_info["scale_check"] = "deviates" if rec.scale_deviates else ("ok" if est.ok else
                                                                                      "unchecked: " + est.reason)
        elif not est.ok:
            timings["align"] += time.perf_counter() - ta
            rec.reason = "alignment rejected: " + est.reason
            rec.wall_time_s = time.perf_counter() - t0
            continue
        else:
            c_align, scale = est.confidence, est.scale
        rec.scale_applied = scale
        gw = to_world(g, scale, X_WC)
        timings["align"] += time.perf_counter() - ta
        if not (np.all(np.isfinite(gw.means)) and np.all(np.isfinite(gw.radii))):
            rec.reason = "non-finite Gaussians after alignment"
            continue
        tt = time.perf_counter()
        vviews, n_bad = virtual_views(scene.info, scale, X_WC, config)
        views = cur_view + vviews
        if n_bad:
            rec.backend_info["bad_views"] = n_bad
        new_labels, voted = transfer_labels(gw.means, gw.labels, views, tau_d=config.tau_d,
                                            vote_unknown=config.vote_unknown)
        gw.labels = new_labels
        if own_labels:
            rec.num_own_labels_kept = int((~voted).sum())
        gw.confidences = np.clip(gw.confidences * np.float32(c_align), 0, 1).astype(np.float32)
        timings["transfer"] += time.perf_counter() - tt
        rec.num_transferred, rec.num_views = int(voted.sum()), len(views)
        rec.num_gaussians = len(gw)
        rec.labels = _label_histogram(gw.labels)
        rec.accepted, rec.reason = True, "ok"
        rec.wall_time_s = time.perf_counter() - t0
        res.aligned[i] = gw

    tf = time.perf_counter()
    res.g_img, res.g_fuse, res.fusion_stats = fuse(g_obs, [a for a, f in zip(res.aligned, res.futures) if f.accepted],
                                                   config)
    timings["fusion"] = time.perf_counter() - tf
    n_acc = res.num_accepted
    if not trajectories:
        res.reason = "no trajectories"
    elif n_acc:
        res.reason = f"ok: {n_acc}/{len(trajectories)} futures accepted"
    else:
        res.reason = "no future accepted: " + "; ".join(f"{f.kind}: {f.reason}" for f in res.futures)
    res.timings_ms = {k: 1e3 * v for k, v in timings.items()}
    res.timings_ms["total"] = 1e3 * (time.perf_counter() - t_start)
    return res
