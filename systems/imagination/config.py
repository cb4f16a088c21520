"""The imagination stage's configuration (paper Appendix C defaults and the choices it leaves open)."""

import dataclasses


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
    metric_scale_tolerance: float = 0.15  # a metric backend (ImaginedScene.is_metric): the measured s deviates when |log s| > log(1 + this); counted, never applied
    full_overlap: float = 0.5  # overlap at which the alignment confidence saturates: c_align = min(1, overlap / full_overlap) · inlier fraction
    max_gaussians: int = 300_000  # per future; larger outputs are subsampled (deterministically, from the seed)
    # ---- semantic transfer (App. C) ----
    tau_d: float = 0.10  # τ_d, m: depth-consistency threshold of a vote
    transfer_virtual_views: int = 4  # backend virtual labelled views (info["views"]) used per future, evenly spaced; 0 = current view only
    current_view_weight: float = 1.0  # vote weight of the current observation
    virtual_view_weight: float = 1.0  # vote weight of a backend's virtual view
    vote_unknown: bool = False  # label 0 (unknown) pixels vote too
    # ---- confidence ----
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
