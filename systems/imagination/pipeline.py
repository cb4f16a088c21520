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
3. Transform to W.  μ̃ = R_t (s μ̂) + t_t,  rad̃ = s rad̂  with (R_t, t_t) = X_WC.
4. Semantic transfer.  Every available labelled view m (the current observation; the virtual
   views a backend returns in ``ImaginedScene.info["views"]``), p_i^(m) = π(K T_{C_m←W} μ_i), a
   vote only if p_i is inside the image and |D_rend^(m) − D_obs^(m)(p_i)| < τ_d (D_rend = the
   primitive's own depth in view m); ℓ_i = argmax_c Σ_m w_i^(m) 1[Y^(m)(p_i) = c] with
   w_i^(m) = view weight × (1 − |ΔD| / τ_d).  No valid vote: the backend's label is kept.
5. Confidence.  c_i = c_backend · c_align · opa_i with c_align = min(1, overlap / full_overlap)
   · inlier fraction (weak alignment and low opacity keep low confidence).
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

Failure handling (DESIGN.md §9): :func:`imagine_futures` never raises because of a backend or a
bad frame; every future carries ``accepted`` and a ``reason``.
"""

import dataclasses
import math
import time

import numpy as np

from scenes import categories
from systems.gaussians import (SOURCE_IMG, SOURCE_OBS, Gaussians, concat_gaussians, field_names,
                               gaussians_problems, select_gaussians)
from systems.nputil import column_max, column_min
from systems.types import RgbdFrame
from systems.imagination.world_models.base import ImaginationRequest, ImaginedScene, X_WhatC_from_world

# ----------------------------------------------------------------------------------------------
# Configuration and result types
# ----------------------------------------------------------------------------------------------


@dataclasses.dataclass(kw_only=True)
class ImaginationConfig:
    # ---- scale alignment (App. C: s = median D / D̂ over Ω) ----
    align_width: int = 160  # px, width of the CPU depth render at the current view (height keeps the aspect)
    disc_min_px: float = 0.75  # px, smallest splat disc radius (every primitive covers its centre pixel)
    disc_max_px: float = 3.0  # px, largest splat disc radius (projected radius f·rad/z is clipped to this)
    min_render_opacity: float = 0.1  # primitives below this opacity do not write the alignment depth
    ratio_at: str = "centres"  # D̂ for the ratios: "centres" (mean depth of the visible primitive centres per pixel; unbiased) | "discs" (the disc z-buffer)
    centre_visibility_tol: float = 0.05  # a centre is visible if its z <= z-buffer · (1 + tol) (relative: the scale is unknown)
    outlier_rule: str = "iqr"  # log-ratio outliers: "iqr" (outside [Q1 − k·IQR, Q3 + k·IQR]) | "mad" (|x − med| > k·1.4826·MAD) | "none"
    outlier_k: float = 3.0  # k of the outlier rule
    outlier_min_spread: float = 0.01  # floor of IQR / MAD in log units (1 %): an exact future is not trimmed to round-off
    min_overlap: float = 0.05  # overlap |Ω| / |valid D| below this: the future is rejected
    min_overlap_pixels: int = 20  # |Ω| below this (at align_width): the future is rejected
    scale_min: float = 1e-2  # s below this is not sane: rejected
    scale_max: float = 1e2  # s above this is not sane: rejected
    full_overlap: float = 0.5  # overlap at which the alignment confidence saturates: c_align = min(1, overlap / full_overlap) · inlier fraction
    max_gaussians: int = 300_000  # per future; larger outputs are subsampled (deterministically, from the seed)
    # ---- semantic transfer (App. C) ----
    tau_d: float = 0.10  # τ_d, m: depth-consistency threshold of a vote
    transfer_virtual_views: int = 4  # backend virtual labelled views (info["views"]) used per future, evenly spaced; 0 = current view only
    current_view_weight: float = 1.0  # vote weight of the current observation
    virtual_view_weight: float = 1.0  # vote weight of a backend's virtual view
    vote_unknown: bool = False  # label 0 (unknown) pixels vote too
    # ---- confidence ----
    opacity_confidence: bool = True  # imagined confidence × opacity (low opacity keeps low confidence)
    label_agreement_confidence: bool = True  # fused imagined voxel confidence × winning-label weight fraction
    # ---- fusion (App. C Merge) ----
    voxel: float = 0.05  # m, fusion voxel edge
    observed_voxels: str = "keep"  # "keep": observed primitives verbatim, coinciding imagined voxels absorbed | "merge": re-merge touched observed voxels
    obs_weight: float = 10.0  # "merge": weight multiplier of observed members (observed primitives are more reliable)


def check_config(config: ImaginationConfig) -> None:
    """Raises ValueError for a config that cannot work (called by imagine_futures)."""
    if config.align_width < 8:
        raise ValueError(f"align_width must be >= 8, got {config.align_width}")
    if not (0 < config.disc_min_px <= config.disc_max_px <= 16):
        raise ValueError("need 0 < disc_min_px <= disc_max_px <= 16")
    if config.ratio_at not in ("centres", "discs"):
        raise ValueError(f"ratio_at must be 'centres' or 'discs', got {config.ratio_at!r}")
    if config.outlier_rule not in ("iqr", "mad", "none"):
        raise ValueError(f"outlier_rule must be 'iqr', 'mad' or 'none', got {config.outlier_rule!r}")
    if config.observed_voxels not in ("keep", "merge"):
        raise ValueError(f"observed_voxels must be 'keep' or 'merge', got {config.observed_voxels!r}")
    if not (config.voxel > 0 and config.tau_d > 0 and 0 < config.scale_min < config.scale_max):
        raise ValueError("voxel, tau_d must be > 0 and 0 < scale_min < scale_max")


@dataclasses.dataclass(kw_only=True)
class ScaleEstimate:
    ok: bool = False
    reason: str = ""
    scale: float = math.nan  # s^(v)
    overlap: float = 0.0  # |Ω| / |valid D|
    n_omega: int = 0  # |Ω|
    n_valid: int = 0  # |valid D| at the alignment resolution
    inlier_fraction: float = 0.0  # fraction of Ω kept by the outlier rule
    log_spread: float = math.nan  # MAD of the inlier log ratios (alignment quality, for the record)
    confidence: float = 0.0  # c_align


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


@dataclasses.dataclass(kw_only=True)
class LabelledView:
    """A view with a depth and a label image, posed in W (for semantic transfer)."""

    K: np.ndarray  # (3, 3)
    X_WC: np.ndarray  # (4, 4) camera pose in W, Drake camera axes
    depth: np.ndarray  # (H, W) metres, 0 / non-finite = invalid
    labels: np.ndarray  # (H, W) int category ids
    weight: float = 1.0


# ----------------------------------------------------------------------------------------------
# Voxel keys and voxel merge (shared by the oracle's de-duplication and the fusion)
# ----------------------------------------------------------------------------------------------

_KEY_OFF = 1 << 20  # 21 bits per axis (±2^20 voxels), the layout of systems/perception/mapping.py
_KEY_MASK = (1 << 21) - 1


VOXEL_OFFSET = 0.5  # the grid is shifted by half a voxel: voxel i spans [(i − ½) v, (i + ½) v)


def voxel_keys(p: np.ndarray, voxel: float) -> np.ndarray:
    """int64 keys of the voxels that contain the points (N, 3).

    The grid is shifted by half a voxel (``VOXEL_OFFSET``) so that the floor z = 0 and the
    scenes' axis-aligned faces (multiples of 5 cm) lie mid-voxel, not on a voxel face where
    round-off would split one surface into two voxel layers.
    """
    ijk = np.floor(np.asarray(p, np.float64) / voxel + VOXEL_OFFSET).astype(np.int64) + _KEY_OFF
    return (ijk[:, 0] << 42) | (ijk[:, 1] << 21) | ijk[:, 2]


def voxel_lower_corners(keys: np.ndarray, voxel: float) -> np.ndarray:
    keys = np.asarray(keys, np.int64)
    ijk = np.stack([(keys >> 42) & _KEY_MASK, (keys >> 21) & _KEY_MASK, keys & _KEY_MASK], 1) - _KEY_OFF
    return (ijk - VOXEL_OFFSET) * voxel


def _small_codes(values: np.ndarray):
    """(distinct values, code per element) for small-range integers without a sort."""
    values = np.asarray(values)
    lo, hi = int(values.min()), int(values.max())
    if hi - lo < 4096:
        present = np.bincount(values.astype(np.int64) - lo, minlength=hi - lo + 1) > 0
        uv = np.nonzero(present)[0] + lo
        lut = np.cumsum(present) - 1
        return uv.astype(values.dtype), lut[values.astype(np.int64) - lo]
    return np.unique(values, return_inverse=True)


def _weighted_vote(inv: np.ndarray, n_groups: int, values: np.ndarray, w: np.ndarray):
    """Per group argmax_c Σ w 1[value = c] (ties: the smaller value) and the winner's weight
    fraction (agreement), from one dense (groups, distinct values) bincount table."""
    uv, vi = _small_codes(values)
    if len(uv) == 1:
        return np.full(n_groups, uv[0], values.dtype), np.ones(n_groups)
    L = len(uv)
    if L <= 4:  # a few values (trajectory ids): one weighted bincount per value
        best_w = np.bincount(inv, np.where(vi == 0, w, 0.0), n_groups)
        tot = best_w.copy()
        best = np.zeros(n_groups, np.int64)
        for c in range(1, L):
            sc = np.bincount(inv, np.where(vi == c, w, 0.0), n_groups)
            tot += sc
            better = sc > best_w
            best_w[better] = sc[better]
            best[better] = c
    elif n_groups * L > 50_000_000:  # many distinct values: sparse (group, value) pairs
        uk, ki = np.unique(inv * L + vi, return_inverse=True)
        sc = np.bincount(ki, w)
        grp = uk // L
        order = np.lexsort((uk % L, -sc, grp))
        first = np.ones(len(order), bool)
        first[1:] = grp[order][1:] != grp[order][:-1]
        win = order[first]
        tot = np.bincount(grp, sc, n_groups)
        best = np.zeros(n_groups, np.int64)
        best_w = np.zeros(n_groups)
        best[grp[win]] = uk[win] % L
        best_w[grp[win]] = sc[win]
    else:
        table = np.bincount(inv * L + vi, weights=w, minlength=n_groups * L).reshape(n_groups, L)
        best = np.argmax(table, axis=1)
        tot = table.sum(1)
        best_w = table[np.arange(n_groups), best]
    agree = np.where(tot > 0, best_w / np.where(tot > 0, tot, 1.0), 1.0)
    return uv[best].astype(values.dtype), agree


def _unique_inverse(keys: np.ndarray):
    """np.unique(keys, return_inverse=True) from one argsort (faster for int64 keys)."""
    order = np.argsort(keys)
    sk = keys[order]
    new = np.empty(len(sk), bool)
    new[:1] = True
    np.not_equal(sk[1:], sk[:-1], out=new[1:])
    inv = np.empty(len(keys), np.int64)
    inv[order] = np.cumsum(new) - 1
    return sk[new], inv


def _vote_multi(inv, counts, values, w):
    """_weighted_vote that tabulates only the members of multi-member groups (most voxels hold one
    primitive, whose own value wins with agreement 1)."""
    m = len(counts)
    single = counts[inv] == 1
    out = np.empty(m, values.dtype)
    agree = np.ones(m)
    out[inv[single]] = values[single]
    multi = ~single
    if np.any(multi):
        groups = np.nonzero(counts > 1)[0]
        remap = np.full(m, -1, np.int64)
        remap[groups] = np.arange(len(groups))
        v, a = _weighted_vote(remap[inv[multi]], len(groups), values[multi], w[multi])
        out[groups] = v
        agree[groups] = a
    return out, agree


def voxel_merge(g: Gaussians, voxel: float, weights: np.ndarray | None = None, *, clamp: bool = False):
    """Merges primitives that share a voxel (App. C): weighted means of geometry, colour, radius and
    opacity, weighted label and trajectory votes, confidence = weighted mean confidence, source obs
    if any member is observed.  ``clamp`` clips each mean to its voxel (a convex combination stays
    in it up to rounding; the "merge" fusion of observed voxels needs it exactly).

    Returns (merged Gaussians sorted by voxel key, their unique keys, label agreement (M,),
    inverse index (N,) of each input primitive's voxel).
    """
    n = len(g)
    if n == 0:
        return Gaussians(), np.zeros(0, np.int64), np.zeros(0), np.zeros(0, np.int64)
    keys = voxel_keys(g.means, voxel)
    uk, inv = _unique_inverse(keys)
    m = len(uk)
    w = np.ones(n) if weights is None else np.maximum(np.asarray(weights, np.float64), 0.0)
    w = np.where(w > 0, w, 1e-9)  # all-zero voxels fall back to uniform means
    W = np.bincount(inv, w, m)
    counts = np.bincount(inv, None, m).astype(np.int64)

    def wmean(x):
        return np.bincount(inv, w * x, m) / W

    means = np.stack([wmean(g.means[:, k]) for k in range(3)], 1)
    if clamp:
        lo = voxel_lower_corners(uk, voxel)
        means = np.clip(means, lo, lo + voxel * (1 - 1e-9))
    colors = np.stack([wmean(g.colors[:, k]) for k in range(3)], 1)
    labels, agree = _vote_multi(inv, counts, g.labels, w)
    traj, _ = _vote_multi(inv, counts, g.traj_id, w)
    obs = g.source == SOURCE_OBS
    if not obs.any():
        source = np.full(m, SOURCE_IMG, np.uint8)
    elif obs.all():
        source = np.full(m, SOURCE_OBS, np.uint8)
    else:
        source = np.where(np.bincount(inv, obs, m) > 0, SOURCE_OBS, SOURCE_IMG).astype(np.uint8)
    out = Gaussians(means=means,
                    colors=np.clip(colors, 0, 1).astype(np.float32),
                    radii=wmean(g.radii).astype(np.float32),
                    opacities=np.clip(wmean(g.opacities), 0, 1).astype(np.float32),
                    labels=labels.astype(np.int32),
                    confidences=np.clip(wmean(g.confidences), 0, 1).astype(np.float32),
                    source=source,
                    traj_id=np.where(source == SOURCE_OBS, -1, traj).astype(np.int16))
    return out, uk, agree, inv


# ----------------------------------------------------------------------------------------------
# Back-projection and splatting
# ----------------------------------------------------------------------------------------------


def scaled_intrinsics(K: np.ndarray, width: int, height: int, new_width: int, new_height: int) -> np.ndarray:
    """K of the same camera at another resolution (pixel centres at j + 0.5 keep their place)."""
    K2 = np.array(K, float)
    sx, sy = new_width / width, new_height / height
    K2[0] *= sx
    K2[1] *= sy
    K2[2] = [0, 0, 1]
    return K2


def resample_nearest(img: np.ndarray, new_width: int, new_height: int) -> np.ndarray:
    """Nearest-pixel resampling at the new pixel centres (no mixing of depths across edges)."""
    H, W = img.shape[:2]
    rows = np.minimum(((np.arange(new_height) + 0.5) * H / new_height).astype(int), H - 1)
    cols = np.minimum(((np.arange(new_width) + 0.5) * W / new_width).astype(int), W - 1)
    return img[rows[:, None], cols[None, :]]


def depth_to_gaussians(depth: np.ndarray, K: np.ndarray, X_WC: np.ndarray, *, rgb=None, labels=None,
                       stride: int = 1, voxel: float = 0.0, min_radius: float = 0.0,
                       source: int = SOURCE_OBS, traj_id: int = -1) -> Gaussians:
    """Back-projects valid depth pixels x(p) = D(p) K⁻¹ [u, v, 1]ᵀ into Gaussians in W.

    Radius = the pixel footprint D(p) / f (at least ``min_radius``), opacity 1, confidence 1,
    colours from ``rgb`` (uint8), labels from ``labels``.  ``voxel`` > 0 de-duplicates in a voxel
    grid of that edge (mean position, majority label, radius max(mean footprint, voxel / 2)).
    """
    depth = np.asarray(depth, np.float64)
    s = max(1, int(stride))
    H, W = depth.shape
    sub = depth[::s, ::s]
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(sub) & (sub > 0)
    ii, jj = np.nonzero(ok)
    d = sub[ii, jj]
    u, v = jj * s + 0.5, ii * s + 0.5
    Kinv = np.linalg.inv(K)
    rays = np.stack([u, v, np.ones_like(u)], 1) @ Kinv.T
    p_C = rays * d[:, None]
    p_W = p_C @ X_WC[:3, :3].T + X_WC[:3, 3]
    f = 0.5 * (K[0, 0] + K[1, 1]) / s
    n = len(d)
    colors = (np.asarray(rgb)[::s, ::s][ii, jj].astype(np.float32) / 255.0 if rgb is not None and np.size(rgb)
              else np.full((n, 3), 0.5, np.float32))
    labs = (np.asarray(labels)[::s, ::s][ii, jj].astype(np.int32) if labels is not None and np.size(labels)
            else np.zeros(n, np.int32))
    g = Gaussians(means=p_W, colors=colors, radii=np.maximum(d / f, min_radius).astype(np.float32),
                  opacities=np.ones(n, np.float32), labels=labs, confidences=np.ones(n, np.float32),
                  source=np.full(n, source, np.uint8), traj_id=np.full(n, traj_id, np.int16))
    if voxel > 0 and n:
        g, _, _, _ = voxel_merge(g, voxel)
        g.radii = np.maximum(g.radii, np.float32(voxel / 2))
    return g


def _disc_offsets(R: int):
    """Pixel offsets (dy, dx) within radius R, sorted by squared distance."""
    dy, dx = np.mgrid[-R:R + 1, -R:R + 1]
    d2 = (dx * dx + dy * dy).ravel()
    order = np.argsort(d2, kind="stable")
    return dy.ravel()[order], dx.ravel()[order], d2[order]


def splat_depth(means_C: np.ndarray, radii: np.ndarray, K: np.ndarray, width: int, height: int, *,
                disc_min_px: float = 0.75, disc_max_px: float = 3.0, return_index: bool = False,
                near: float = 1e-6):
    """CPU z-buffer splat of discs: each primitive writes its centre depth z over the pixels within
    its projected radius clip(f·rad/z, disc_min_px, disc_max_px); the nearest wins (np.minimum.at).

    means_C: (N, 3) in the camera frame (Drake axes).  Returns depth (H, W) float32, 0 = empty, and
    with ``return_index`` also the (H, W) int64 index of the winning primitive (−1 = empty).
    Vectorised: primitives sorted by disc radius, so each pixel offset writes a prefix of them
    into a z-buffer padded by twice the largest radius (no per-offset masks or bounds checks).
    """
    means_C = np.asarray(means_C, np.float64).reshape(-1, 3)
    R = int(math.ceil(disc_max_px))
    P = 2 * R  # padding: centres within R outside the image plus discs of radius R
    Wp, Hp = width + 2 * P, height + 2 * P
    zbuf = np.full(Wp * Hp, np.inf, np.float32)
    z = means_C[:, 2]
    with np.errstate(invalid="ignore", divide="ignore"):
        u = K[0, 0] * means_C[:, 0] / z + K[0, 2]
        v = K[1, 1] * means_C[:, 1] / z + K[1, 2]
        ok = (z > near) & (u >= -R) & (u < width + R) & (v >= -R) & (v < height + R)
    idx = np.nonzero(ok)[0]
    zf = z[idx].astype(np.float32)
    r2 = np.clip(0.5 * (K[0, 0] + K[1, 1]) * np.asarray(radii, np.float64)[idx] / z[idx], disc_min_px, disc_max_px) ** 2
    dys, dxs, d2s = _disc_offsets(R)
    # Ring of each primitive = how many distinct offset distances its disc covers; a stable radix
    # sort by ring (descending) makes "primitives covering offset d" a prefix for every offset.
    rings = np.unique(d2s).astype(np.float64)
    ring = np.searchsorted(rings, r2, side="right").astype(np.int16)
    order = np.argsort(-ring, kind="stable")
    idx, zf, ring = idx[order], zf[order], ring[order]
    base = (np.floor(v[idx]).astype(np.int64) + P) * Wp + (np.floor(u[idx]).astype(np.int64) + P)
    ring_of_d2 = np.searchsorted(rings, d2s.astype(np.float64), side="left") + 1  # ring needed to reach d2
    counts = np.searchsorted(-ring, -ring_of_d2, side="right")  # prims with ring >= needed
    for dy, dx, n in zip(dys, dxs, counts):
        if n:
            np.minimum.at(zbuf, base[:n] + (dy * Wp + dx), zf[:n])
    zb = zbuf.reshape(Hp, Wp)[P:P + height, P:P + width]
    depth = np.where(np.isfinite(zb), zb, 0).astype(np.float32)
    if not return_index:
        return depth
    index = np.full(Wp * Hp, -1, np.int64)
    for dy, dx, n in zip(dys, dxs, counts):
        if n:
            f = base[:n] + (dy * Wp + dx)
            win = zf[:n] == zbuf[f]
            index[f[win]] = idx[:n][win]
    return depth, index.reshape(Hp, Wp)[P:P + height, P:P + width].copy()


def render_gaussians(g: Gaussians, K: np.ndarray, X_WC: np.ndarray, width: int, height: int, **kw):
    """Splat render of Gaussians in W from camera X_WC: (depth, rgb float (H, W, 3), labels)."""
    X_CW = np.linalg.inv(X_WC)
    p_C = g.means @ X_CW[:3, :3].T + X_CW[:3, 3]
    depth, index = splat_depth(p_C, g.radii, K, width, height, return_index=True, **kw)
    hit = index >= 0
    rgb = np.ones((height, width, 3), np.float32)
    labels = np.zeros((height, width), np.int32)
    if len(g):
        rgb[hit] = g.colors[index[hit]]
        labels[hit] = g.labels[index[hit]]
    return depth, rgb, labels


# ----------------------------------------------------------------------------------------------
# Scale alignment and transform to W
# ----------------------------------------------------------------------------------------------


def estimate_scale(depth_obs: np.ndarray, depth_rend: np.ndarray, config: ImaginationConfig,
                   coverage: np.ndarray | None = None) -> ScaleEstimate:
    """s = median_{p∈Ω} D(p) / D̂(p) with log-ratio outliers removed (images at one resolution).

    ``coverage``: the rendered image whose footprint defines the overlap |Ω| / |valid D| (default
    ``depth_rend``; align_scale passes the disc z-buffer while the ratios use the centre depths).
    """
    D = np.asarray(depth_obs, np.float64)
    Dh = np.asarray(depth_rend, np.float64)
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(D) & (D > 0)
        omega = valid & np.isfinite(Dh) & (Dh > 0)
        cover = omega if coverage is None else valid & (np.asarray(coverage) > 0)
    n_valid, n_omega, n_cover = int(valid.sum()), int(omega.sum()), int(cover.sum())
    est = ScaleEstimate(n_valid=n_valid, n_omega=n_omega, overlap=n_cover / n_valid if n_valid else 0.0)
    if n_valid == 0:
        est.reason = "no valid observed depth at the current view"
        return est
    if n_omega == 0 or n_cover == 0:
        est.reason = "no overlap: the future renders nothing where the observation has depth"
        return est
    if est.overlap < config.min_overlap or n_omega < config.min_overlap_pixels:
        est.reason = (f"overlap {est.overlap:.3f} ({n_omega} ratio px) below min_overlap {config.min_overlap} "
                      f"/ {config.min_overlap_pixels} px")
        return est
    lr = np.log(D[omega] / Dh[omega])
    keep = np.ones(len(lr), bool)
    if config.outlier_rule == "iqr":
        q1, q3 = np.percentile(lr, [25, 75])
        k = config.outlier_k * max(q3 - q1, config.outlier_min_spread)
        keep = (lr >= q1 - k) & (lr <= q3 + k)
    elif config.outlier_rule == "mad":
        med = np.median(lr)
        mad = max(1.4826 * np.median(np.abs(lr - med)), config.outlier_min_spread)
        keep = np.abs(lr - med) <= config.outlier_k * mad
    lr = lr[keep]
    est.inlier_fraction = float(keep.mean())
    if len(lr) == 0:
        est.reason = "no inlier depth ratio"
        return est
    med = float(np.median(lr))
    est.scale = float(np.exp(med))
    est.log_spread = float(np.median(np.abs(lr - med)))
    if not math.isfinite(est.scale):
        est.reason = "scale is not finite"
        return est
    if not (config.scale_min <= est.scale <= config.scale_max):
        est.reason = f"scale {est.scale:.3g} outside the sane range [{config.scale_min}, {config.scale_max}]"
        return est
    est.ok = True
    est.reason = "ok"
    est.confidence = float(min(1.0, est.overlap / config.full_overlap) * est.inlier_fraction)
    return est


def alignment_view(depth: np.ndarray, K: np.ndarray, config: ImaginationConfig):
    """(observed depth resampled to ``align_width``, its intrinsics): shared by all futures."""
    H, W = depth.shape
    w = min(int(config.align_width), W)
    h = max(1, int(round(H * w / W)))
    return resample_nearest(np.asarray(depth), w, h), scaled_intrinsics(K, W, H, w, h)


def align_scale(g_hat: Gaussians, depth: np.ndarray, K: np.ndarray, config: ImaginationConfig, *,
                view=None) -> ScaleEstimate:
    """Renders Ĝ (in Ŵ) at the current view (identity pose) and estimates the scale against D.

    ``view``: a precomputed alignment_view(depth, K, config) (else computed here)."""
    D, Ks = alignment_view(depth, K, config) if view is None else view
    h, w = D.shape
    sel = g_hat.opacities >= config.min_render_opacity
    means, radii = (g_hat.means, g_hat.radii) if sel.all() else (g_hat.means[sel], g_hat.radii[sel])
    Dh = splat_depth(means, radii, Ks, w, h,
                     disc_min_px=config.disc_min_px, disc_max_px=config.disc_max_px)
    if config.ratio_at == "discs":
        return estimate_scale(D, Dh, config)
    # Ratios at the visible centres (unbiased); overlap = the discs' footprint in the view.
    Dc = centre_depth(means, Ks, Dh, config.centre_visibility_tol)
    return estimate_scale(D, Dc, config, coverage=Dh)


def centre_depth(means_C: np.ndarray, K: np.ndarray, zbuf: np.ndarray, tol: float) -> np.ndarray:
    """Unbiased rendered depth: per pixel the mean centre depth z of the primitives whose centre
    falls in it and that the disc z-buffer ``zbuf`` shows (z <= zbuf · (1 + tol)); 0 elsewhere.

    (A disc writes its centre depth over its whole footprint, so on slanted surfaces the nearest
    overlapping disc wins and the disc image is biased towards the camera by about a disc radius
    times the slope; the centres are not.)
    """
    h, w = zbuf.shape
    z = means_C[:, 2]
    with np.errstate(invalid="ignore", divide="ignore"):
        u = K[0, 0] * means_C[:, 0] / z + K[0, 2]
        v = K[1, 1] * means_C[:, 1] / z + K[1, 2]
        ok = (z > 1e-6) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    i = np.nonzero(ok)[0]
    flat = v[i].astype(np.int64) * w + u[i].astype(np.int64)
    zb = zbuf.ravel()[flat]
    vis = (zb > 0) & (z[i] <= zb * (1.0 + tol))
    flat, zi = flat[vis], z[i][vis]
    s = np.bincount(flat, zi, w * h)
    c = np.bincount(flat, None, w * h)
    out = np.where(c > 0, s / np.maximum(c, 1), 0.0)
    return out.reshape(h, w).astype(np.float32)


def to_world(g_hat: Gaussians, scale: float, X_WC: np.ndarray) -> Gaussians:
    """μ̃ = R (s μ̂) + t,  rad̃ = s rad̂  with (R, t) = X_WC (Ŵ = the current camera frame)."""
    out = dataclasses.replace(g_hat)
    out.means = (scale * g_hat.means) @ X_WC[:3, :3].T + X_WC[:3, 3]
    out.radii = (scale * g_hat.radii).astype(np.float32)
    return out


# ----------------------------------------------------------------------------------------------
# Semantic transfer
# ----------------------------------------------------------------------------------------------


def transfer_labels(means_W: np.ndarray, labels: np.ndarray, views: list, *, tau_d: float = 0.10,
                    vote_unknown: bool = False):
    """Depth-consistent multi-view label voting (App. C).

    A primitive gets a vote from view m if its projection is inside the image, the view's depth
    there is valid and |z_i^(m) − D^(m)(p_i)| < τ_d, and (unless ``vote_unknown``) the label there
    is not 0.  Vote weight w = view.weight · (1 − |ΔD| / τ_d).  Returns (labels (N,) int32 — the
    backend's label where no vote — and the boolean mask of primitives that received a vote).
    """
    means_W = np.asarray(means_W, np.float64).reshape(-1, 3)
    n = len(means_W)
    labels = np.asarray(labels, np.int32).copy()
    ids, labs, ws = [], [], []
    for view in views:
        Y = np.asarray(view.labels)
        Dm = np.asarray(view.depth)
        Hh, Ww = Dm.shape
        X_CW = np.linalg.inv(view.X_WC)
        R, t = X_CW[:3, :3], X_CW[:3, 3]
        # Camera coordinates as three mat-vecs (contiguous outputs, no (N, 3) temporary), with
        # K folded in: u = (fx x + cx z) / z.
        K = view.K
        z = means_W @ R[2] + t[2]
        with np.errstate(invalid="ignore", divide="ignore"):
            inv_z = 1.0 / z
            u = (means_W @ (K[0, 0] * R[0] + K[0, 2] * R[2]) + (K[0, 0] * t[0] + K[0, 2] * t[2])) * inv_z
            v = (means_W @ (K[1, 1] * R[1] + K[1, 2] * R[2]) + (K[1, 1] * t[1] + K[1, 2] * t[2])) * inv_z
            inside = (z > 1e-6) & (u >= 0) & (u < Ww) & (v >= 0) & (v < Hh)
        i = np.nonzero(inside)[0]
        flat = v[i].astype(np.int64) * Ww + u[i].astype(np.int64)
        d_obs = Dm.ravel()[flat].astype(np.float64)
        with np.errstate(invalid="ignore"):
            dd = np.abs(z[i] - d_obs)
            ok = dd < tau_d  # NaN (invalid depth) compares False
            ok &= d_obs > 0
        y = Y.ravel()[flat]
        if not vote_unknown:
            ok &= y != 0
        ids.append(i[ok])
        labs.append(y[ok].astype(np.int64))
        ws.append(view.weight * (1.0 - dd[ok] / tau_d) + 1e-9)
    if not ids or n == 0:
        return labels, np.zeros(n, bool)
    ids, labs, ws = np.concatenate(ids), np.concatenate(labs), np.concatenate(ws)
    voted = np.zeros(n, bool)
    if len(ids) == 0:
        return labels, voted
    # Group the votes by primitive and take the weighted mode (singletons need no table).
    counts = np.bincount(ids, None, n).astype(np.int64)
    prim = np.nonzero(counts)[0]
    remap = np.full(n, -1, np.int64)
    remap[prim] = np.arange(len(prim))
    best, _ = _vote_multi(remap[ids], counts[prim], labs, ws)
    labels[prim] = best
    voted[prim] = True
    return labels, voted


def _virtual_views(info: dict, scale: float, X_WC: np.ndarray, config: ImaginationConfig):
    """The backend's labelled virtual views (backend frame Ŵ, backend scale) posed in W in metres."""
    raw = info.get("views") if isinstance(info, dict) else None
    if not raw or config.transfer_virtual_views <= 0:
        return [], 0
    raw = list(raw)
    pick = np.unique(np.round(np.linspace(0, len(raw) - 1, min(config.transfer_virtual_views, len(raw)))).astype(int))
    out, bad = [], 0
    for k in pick:
        try:
            vw = raw[k]
            K = np.asarray(vw["K"], float)
            X = np.array(vw["X_WhatC"], float)
            D = np.asarray(vw["depth"], np.float64)
            Y = np.asarray(vw["labels"])
            if (K.shape != (3, 3) or X.shape != (4, 4) or D.ndim != 2 or Y.shape != D.shape
                    or not np.all(np.isfinite(K)) or not np.all(np.isfinite(X))):
                bad += 1
                continue
            X[:3, 3] *= scale
            out.append(LabelledView(K=K, X_WC=X_WC @ X, depth=D * scale, labels=Y,
                                    weight=config.virtual_view_weight))
        except (KeyError, TypeError, ValueError, IndexError):
            bad += 1
    return out, bad


# ----------------------------------------------------------------------------------------------
# Fusion
# ----------------------------------------------------------------------------------------------


def _join_keys(keys: np.ndarray, probe: np.ndarray):
    """Hash join of ``probe`` keys against the sorted unique ``keys``: (probe rows, key positions)
    of the matches.  A dense lookup table over the keys' index box when it is small, else a
    binary search."""
    if len(keys) == 0 or len(probe) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)

    def split(k):
        return (k >> 42) & _KEY_MASK, (k >> 21) & _KEY_MASK, k & _KEY_MASK

    ki, kj, kk = split(keys)
    lo = np.array([ki.min(), kj.min(), kk.min()])
    ext = np.array([ki.max(), kj.max(), kk.max()]) - lo + 1
    if int(np.prod(ext)) <= 16_000_000:
        table = np.full(int(np.prod(ext)), -1, np.int32)
        table[((ki - lo[0]) * ext[1] + (kj - lo[1])) * ext[2] + (kk - lo[2])] = np.arange(len(keys), dtype=np.int32)
        pi, pj, pk = split(probe)
        pi, pj, pk = pi - lo[0], pj - lo[1], pk - lo[2]
        inb = (pi >= 0) & (pi < ext[0]) & (pj >= 0) & (pj < ext[1]) & (pk >= 0) & (pk < ext[2])
        rows = np.nonzero(inb)[0]
        pos = table[(pi[rows] * ext[1] + pj[rows]) * ext[2] + pk[rows]]
        hit = pos >= 0
        return rows[hit], pos[hit].astype(np.int64)
    pos = np.minimum(np.searchsorted(keys, probe), len(keys) - 1)
    hit = keys[pos] == probe
    return np.nonzero(hit)[0], pos[hit]


def fuse(g_obs: Gaussians, futures: list, config: ImaginationConfig):
    """Merge(G_obs ∪ G_img) in a voxel grid (module doc, step 6).

    ``futures``: aligned imagined Gaussians in W (one per accepted future).  Returns (g_img,
    g_fuse, stats).  Observed primitives are never deleted; in "keep" mode they are returned
    verbatim as the first len(g_obs) rows of g_fuse.
    """
    v = config.voxel
    imgs = [f for f in futures if f is not None and len(f)]
    g_all = concat_gaussians(imgs)
    stats = {"num_img_in": len(g_all), "num_obs": len(g_obs)}
    if len(g_all) == 0:
        stats.update(num_img=0, num_img_absorbed=0, num_obs_touched=0)
        return Gaussians(), g_obs, stats
    g_all.source[:] = SOURCE_IMG
    w = g_all.confidences.astype(np.float64)
    g_img, keys, agree, inv = voxel_merge(g_all, v, w)
    if config.label_agreement_confidence:
        g_img.confidences = (g_img.confidences * agree).astype(np.float32)
    # Hash join: which imagined voxels coincide with an observed voxel?  Only observed primitives
    # inside the imagined bounding box (± one voxel) are keyed.
    observed = np.zeros(len(keys), bool)
    obs_rows = np.zeros(0, np.int64)
    obs_pos = np.zeros(0, np.int64)
    if len(g_obs):
        # Horizontal bounding box of the imagined voxels (± one voxel).
        lo = column_min(g_img.means[:, :2]) - v
        hi = column_max(g_img.means[:, :2]) + v
        m = g_obs.means
        x, y = np.ascontiguousarray(m[:, 0]), np.ascontiguousarray(m[:, 1])  # contiguous columns compare fastest
        cand = np.nonzero((x >= lo[0]) & (x <= hi[0]) & (y >= lo[1]) & (y <= hi[1]))[0]
        if len(cand):
            obs_rows, obs_pos = _join_keys(keys, voxel_keys(m[cand], v))
            obs_rows = cand[obs_rows]
            observed[obs_pos] = True
    stats.update(num_img=len(g_img), num_img_absorbed=int(observed.sum()), num_obs_touched=len(obs_rows))
    free = ~observed
    if config.observed_voxels == "keep" or len(obs_rows) == 0:
        g_fuse = Gaussians(**{k: np.concatenate([getattr(g_obs, k), getattr(g_img, k)[free]]).astype(
            getattr(g_img, k).dtype, copy=False) for k in field_names()})
        return g_img, g_fuse, stats
    # "merge": re-merge each touched observed voxel with its imagined members.
    touched = np.zeros(len(g_obs), bool)
    touched[obs_rows] = True
    img_members = np.nonzero(observed[inv])[0]
    members = concat_gaussians([select_gaussians(g_obs, obs_rows), select_gaussians(g_all, img_members)])
    wm = np.concatenate([config.obs_weight * np.maximum(g_obs.confidences[obs_rows].astype(np.float64), 1e-6),
                         w[img_members]])
    merged, _, _, minv = voxel_merge(members, v, wm, clamp=True)
    # Observed voxels stay observed with the observed confidence (max over the observed members).
    c_obs = np.zeros(len(merged), np.float32)
    np.maximum.at(c_obs, minv[:len(obs_rows)], g_obs.confidences[obs_rows])
    merged.confidences = c_obs
    g_fuse = Gaussians(**{k: np.concatenate([getattr(g_obs, k)[~touched], getattr(merged, k), getattr(g_img, k)[free]])
                          .astype(getattr(g_img, k).dtype, copy=False) for k in field_names()})
    return g_img, g_fuse, stats


# ----------------------------------------------------------------------------------------------
# The pipeline
# ----------------------------------------------------------------------------------------------


def _label_histogram(labels: np.ndarray) -> dict:
    out = {}
    labels = np.asarray(labels)
    if len(labels) == 0:
        return out
    u, code = _small_codes(labels)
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
                    text_prompt: str = "") -> ImaginationResult:
    """Imagines, aligns, labels and fuses one future per trajectory (module doc).

    trajectories: CameraTrajectory list (poses X_WC in W); invalid ones are recorded as rejected.
    world_model: any object with ``imagine(ImaginationRequest) -> ImaginedScene`` and
    ``is_oracle``.  g_obs: the observed Gaussians (W); None = none.  Never raises because of the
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
                                 text_prompt=text_prompt)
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
        if not est.ok:
            timings["align"] += time.perf_counter() - ta
            rec.reason = "alignment rejected: " + est.reason
            rec.wall_time_s = time.perf_counter() - t0
            continue
        gw = to_world(g, est.scale, X_WC)
        timings["align"] += time.perf_counter() - ta
        if not (np.all(np.isfinite(gw.means)) and np.all(np.isfinite(gw.radii))):
            rec.reason = "non-finite Gaussians after alignment"
            continue
        tt = time.perf_counter()
        vviews, n_bad = _virtual_views(scene.info, est.scale, X_WC, config)
        views = cur_view + vviews
        if n_bad:
            rec.backend_info["bad_views"] = n_bad
        new_labels, voted = transfer_labels(gw.means, gw.labels, views, tau_d=config.tau_d,
                                            vote_unknown=config.vote_unknown)
        gw.labels = new_labels
        c = gw.confidences * np.float32(est.confidence)
        if config.opacity_confidence:
            c = c * gw.opacities
        gw.confidences = np.clip(c, 0, 1).astype(np.float32)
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


# ----------------------------------------------------------------------------------------------
# Benchmark
# ----------------------------------------------------------------------------------------------


class _ReplayWorldModel:
    """Bench helper: replays the scenes another world model produced (so only the pipeline is timed)."""

    def __init__(self, inner):
        self.inner = inner
        self.name = f"replay of {inner.name}"
        self.is_oracle = inner.is_oracle
        self.cache = {}

    def imagine(self, request):
        if request.traj_id not in self.cache:
            self.cache[request.traj_id] = self.inner.imagine(request)
        return self.cache[request.traj_id]


def bench_imagination(repeats: int = 15, num_obs: int = 200_000) -> list[dict]:
    """Times alignment + semantic transfer + fusion of the three oracle futures of the builtin
    cat_behind_sofa start view (640x480 frame) into a ``num_obs``-primitive observed map.

    The backend is replayed from a cache (its own cost is a separate row). Rows {name, median_s,
    p90_s, notes}; run on one core (callers set OMP/BLAS threads).
    """
    from pathlib import Path

    from scenes.mesh import SceneRaycaster, scenario_mesh
    from scenes.scenario import load_scenario
    from models.go2.params import load_go2_params
    from systems.imagination.occluder_sampler import SamplerParams, sample_trajectories
    from systems.imagination.world_models.oracle import OracleWorldModel

    root = Path(__file__).resolve().parent.parent
    sc = load_scenario(root / "scenes" / "builtin" / "cat_behind_sofa.yaml")
    cam = load_go2_params().camera
    W, H = cam.width, cam.height
    K = cam.intrinsics(W, H)
    yaw = math.radians(sc.start.yaw_deg)
    X_WB = np.eye(4)
    X_WB[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
    X_WB[:2, 3] = sc.start.xy
    X_WC = X_WB @ cam.X_BC()
    caster = SceneRaycaster(scenario_mesh(sc))
    depth, labels, rgb, _ = caster.render(K, X_WC, W, H, cam.depth_min, cam.depth_max)
    frame = RgbdFrame(rgb=rgb, depth=depth, labels=labels, K=K, X_WC=X_WC, timestamp=0.0, source="replay")
    sr = sample_trajectories(frame, X_WB, None, SamplerParams())
    trajs = sr.valid_trajectories
    g_frame = depth_to_gaussians(depth, K, X_WC, rgb=rgb, labels=labels, stride=2, voxel=0.05)
    rng = np.random.default_rng(0)
    n_fill = max(0, num_obs - len(g_frame))
    fill = Gaussians(means=np.column_stack([rng.uniform(-4, 12, n_fill), rng.uniform(-5, 11, n_fill),
                                            rng.uniform(0, 2, n_fill)]),
                     colors=rng.uniform(0, 1, (n_fill, 3)).astype(np.float32),
                     radii=np.full(n_fill, 0.025, np.float32), opacities=np.ones(n_fill, np.float32),
                     labels=rng.integers(0, 32, n_fill).astype(np.int32),
                     confidences=rng.uniform(0.3, 1, n_fill).astype(np.float32),
                     source=np.zeros(n_fill, np.uint8), traj_id=np.full(n_fill, -1, np.int16))
    g_obs = concat_gaussians([g_frame, fill])
    oracle = OracleWorldModel(caster)
    t0 = time.perf_counter()
    replay = _ReplayWorldModel(oracle)
    cfg = ImaginationConfig()
    res = imagine_futures(frame, trajs, replay, g_obs, cfg, seed=0)  # fills the cache
    t_backend = time.perf_counter() - t0
    n_img = [f.num_gaussians for f in res.futures]
    rows = []
    for mode in ("keep", "merge"):
        cfg = ImaginationConfig(observed_voxels=mode)
        ts, parts = [], {"align": [], "transfer": [], "fusion": []}
        for _ in range(repeats + 2):
            t = time.perf_counter()
            r = imagine_futures(frame, trajs, replay, g_obs, cfg, seed=0)
            ts.append(time.perf_counter() - t)
            for k in parts:
                parts[k].append(r.timings_ms[k] / 1e3)
        ts = ts[2:]
        rows.append(dict(
            name=f"imagine_futures align+transfer+fusion, {len(trajs)} oracle futures -> {len(g_obs) // 1000}k obs ({mode})",
            median_s=float(np.median(ts)), p90_s=float(np.percentile(ts, 90)), target_s=0.050,
            notes=(f"min {1e3 * min(ts):.1f} ms; futures {n_img} primitives, g_img {len(r.g_img)}, g_fuse {len(r.g_fuse)}; median align "
                   f"{1e3 * np.median(parts['align'][2:]):.1f} ms, transfer {1e3 * np.median(parts['transfer'][2:]):.1f} ms, "
                   f"fusion {1e3 * np.median(parts['fusion'][2:]):.1f} ms; backend replayed")))
    rows.append(dict(name=f"oracle backend, {len(trajs)} trajectories x 24 poses at 80x60 + current 160x120",
                     median_s=t_backend / max(1, len(trajs)), p90_s=t_backend / max(1, len(trajs)),
                     notes="per trajectory, one run (open3d ray casting); simulation-only upper bound"))
    return rows
