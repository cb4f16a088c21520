"""Scale alignment (paper Eq. 2) and the transform of an imagined scene from Ŵ to the world frame W
(steps 2 and 3 of systems/imagination/pipeline.py).
"""

import dataclasses
import math

import numpy as np

from systems.gaussians import Gaussians
from systems.imagination.config import ImaginationConfig
from systems.imagination.rendering import resample_nearest, scaled_intrinsics, splat_depth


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
