"""Future-Aware Value Map (paper Section 3.2 and Appendix D, every equation).

Over candidate waypoints p ∈ P_t (shared with the observation map) and the fused primitives
G_fuse (observed + imagined, each with confidence c_g and source σ_g ∈ {obs, img}):

    T_real = {g : ℓ_g = y*, σ_g = obs},   T_hyp = {g : ℓ_g = y*, σ_g = img}
    S̃(p) = Σ_{T_real} c_g e^{−‖p−μ_g‖²/2r_sem²} + λ_img Σ_{T_hyp} c_g e^{−‖p−μ_g‖²/2r_sem²}
    Ẽ(p) = Σ_{F_new} c_g 1[‖p−μ_g‖ ≤ r_vis] e^{−‖p−μ_g‖²/2r_exp²}
    R̃(p) = Σ_{H_img} c_g e^{−d_path(μ_g,p)²/2r_path²} + η_u Σ_{U_img} (1−c_g) e^{−d_path(μ_g,p)²/2r_path²}
    d_path(μ, p) = min_{z ∈ seg(x_t, p)} ‖μ − z‖
    S, E, R = N(S̃), N(Ẽ), N(R̃);   m_FA = N(α_sem S + α_exp E − α_risk R)
    C^(v) = N(α_sem S^(v) + α_exp E^(v) − α_risk R^(v))   (per-trajectory, for visualisation)

Choices the paper leaves open (FavmParams, BUILD_NOTES.md "FAVM"):
- distances are horizontal (waypoints are ground points; primitives are projected to z = 0);
- F_new = imagined *navigable* primitives (floor-height, not hazard) whose cell is unexplored in
  the observed occupancy map ("not covered by G_obs");
- H_img = imagined primitives that are occupied (between obstacle_min_z and the robot height),
  low-clearance (below the floor: a drop), or of a hazard category (pit, clutter);
  U_img = imagined primitives with c_g < low_confidence;
- N_r(p) (navigable fused primitives within r of p) is reported per candidate as the FAVM's
  support; candidates without support keep their scores (the paper does not zero them);
- primitives are aggregated into 2D bins of `bin_fraction`·σ before the kernel sums (cost bound);
  bin_fraction = 0 evaluates the sums exactly over every primitive.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from scenes import categories
from systems.decision.value_map import normalize, pairwise_sq_dist
from systems.nputil import column_max, column_min
from systems.types import UNKNOWN, OccupancyMap

SOURCE_OBS = 0
SOURCE_IMG = 1


@dataclasses.dataclass(kw_only=True)
class FavmParams:
    alpha_sem: float = 0.5  # α_sem (paper Table 4)
    alpha_exp: float = 0.5  # α_exp
    alpha_risk: float = 0.5  # α_risk
    lambda_img: float = 0.5  # λ_img: discount of imagined target cues
    r: float = 1.0  # m, N_r(p) support radius (DESIGN.md §7; open in the paper)
    r_sem: float = 1.0  # m, semantic kernel width (open in the paper)
    r_vis: float = 3.0  # m, reveal visibility radius (open in the paper)
    r_exp: float = 1.5  # m, reveal kernel width (open in the paper)
    r_path: float = 0.5  # m, risk kernel width around the path segment (open in the paper)
    eta_u: float = 0.5  # η_u: weight of low-confidence imagined primitives in R
    low_confidence: float = 0.3  # c_g below this: U_img
    floor_z_max: float = 0.06  # m, |z| below this: a floor-height (navigable) primitive
    obstacle_min_z: float = 0.06  # m, occupied band lower bound
    obstacle_max_z: float = 0.45  # m, occupied band upper bound (robot height + margin)
    drop_z: float = -0.10  # m, primitives below this are low-clearance (a drop / pit)
    hazard_categories: tuple = (categories.PIT, categories.CLUTTER)  # obstacle-risk semantic set
    # Primitives are aggregated into 2D bins of size bin_fraction·σ (σ = the term's kernel width)
    # before the kernel sums; 0 = exact sums over every primitive. Weighted-centroid binning keeps
    # the error second order, about bin_fraction²/12 ≈ 1.3 % at 0.4.
    bin_fraction: float = 0.4


@dataclasses.dataclass(kw_only=True)
class FusedPrimitives:
    """The subset of the Gaussian struct-of-arrays that the FAVM reads."""

    means: np.ndarray  # (N, 3) world
    labels: np.ndarray  # (N,) int category ids
    confidences: np.ndarray  # (N,) in [0, 1]
    source: np.ndarray  # (N,) 0 = obs, 1 = img
    traj_id: np.ndarray  # (N,) −1 for observed, else the trajectory index

    @classmethod
    def from_gaussians(cls, g) -> "FusedPrimitives":
        return cls(means=np.asarray(g.means, float), labels=np.asarray(g.labels, int),
                   confidences=np.asarray(g.confidences, float), source=np.asarray(g.source, int),
                   traj_id=np.asarray(g.traj_id, int))

    def __len__(self) -> int:
        return len(self.means)


@dataclasses.dataclass(kw_only=True)
class PrimitiveSets:
    target_real: np.ndarray  # bool (N,)
    target_hyp: np.ndarray
    navigable: np.ndarray  # G_nav (fused, either source)
    f_new: np.ndarray
    hazard_img: np.ndarray
    uncertain_img: np.ndarray


def classify(prims: FusedPrimitives, target_id: int, occ: OccupancyMap | None,
             params: FavmParams) -> PrimitiveSets:
    z = prims.means[:, 2] if len(prims) else np.zeros(0)
    img = prims.source == SOURCE_IMG
    obs = prims.source == SOURCE_OBS
    is_target = prims.labels == target_id
    hazard_cat = _category_mask(prims.labels, params.hazard_categories)
    navigable = (np.abs(z) <= params.floor_z_max) & ~hazard_cat
    occupied = (z > params.obstacle_min_z) & (z < params.obstacle_max_z)
    low_clear = z < params.drop_z
    if occ is not None and len(prims):
        r, c = occ.world_to_cell(prims.means[:, :2])
        inside = occ.in_bounds(r, c)
        unexplored = np.ones(len(prims), bool)
        cells = np.full(len(prims), UNKNOWN, np.uint8)
        cells[inside] = occ.cells[r[inside], c[inside]]
        unexplored[inside] = cells[inside] == UNKNOWN
    else:
        unexplored = np.ones(len(prims), bool)
    return PrimitiveSets(
        target_real=is_target & obs, target_hyp=is_target & img, navigable=navigable,
        f_new=img & navigable & unexplored,
        hazard_img=img & (occupied | low_clear | hazard_cat) & ~is_target,
        uncertain_img=img & (prims.confidences < params.low_confidence))


def _bin(xy: np.ndarray, w: np.ndarray, size: float) -> tuple[np.ndarray, np.ndarray]:
    """Aggregates weighted 2D points into bins (weighted centroid per bin, summed weight).

    Bins are indexed linearly over the points' bounding box (np.bincount, no sort) unless the
    box has more than 4M bins (then np.unique of the keys)."""
    if size <= 0 or len(xy) == 0:
        return xy, w
    key = np.floor(xy / size).astype(np.int64)
    lo = column_min(key)
    span = column_max(key) - lo + 1
    if int(span[0]) * int(span[1]) <= 4_000_000:
        inv = (key[:, 0] - lo[0]) * int(span[1]) + (key[:, 1] - lo[1])
        n = int(span[0]) * int(span[1])
    else:
        _, inv = np.unique(key[:, 0] * 2_000_003 + key[:, 1], return_inverse=True)
        inv = inv.ravel()
        n = int(inv.max()) + 1
    wsum = np.bincount(inv, weights=w, minlength=n)
    ok = wsum > 0  # empty bins and bins whose points all weigh 0 carry nothing: dropped
    cx = np.bincount(inv, weights=w * xy[:, 0], minlength=n)[ok]
    cy = np.bincount(inv, weights=w * xy[:, 1], minlength=n)[ok]
    wsum = wsum[ok]
    return np.stack([cx / wsum, cy / wsum], -1), wsum


def _category_mask(labels: np.ndarray, categories_) -> np.ndarray:
    """labels ∈ categories_ via a lookup table (np.isin sorts; this runs on the whole map)."""
    cats = np.asarray(categories_, int).reshape(-1)
    labels = np.asarray(labels)
    if len(cats) == 0 or len(labels) == 0:
        return np.zeros(len(labels), bool)
    top = int(max(cats.max(), labels.max())) + 1
    lut = np.zeros(top, bool)
    lut[cats[cats >= 0]] = True
    return lut[np.clip(labels, 0, top - 1)] & (labels >= 0)


def _kernel_sum(p: np.ndarray, q: np.ndarray, w: np.ndarray, sigma: float, cutoff: float | None = None) -> np.ndarray:
    if len(q) == 0 or len(p) == 0:
        return np.zeros(len(p))
    d2 = pairwise_sq_dist(p, q)
    k = np.exp(-d2 / (2 * sigma * sigma))
    if cutoff is not None:
        k = np.where(d2 <= cutoff * cutoff, k, 0.0)
    return k @ w


def segment_sq_distance(q: np.ndarray, a: np.ndarray, b: np.ndarray, dtype=np.float64) -> np.ndarray:
    """d_path²: squared distance from points q (M, 2) to the segments a → b[i] (P, 2); (P, M).

    With u = b − a, v = q − a and t = clip(u·v / |u|², 0, 1): d² = |v|² − 2t(u·v) + t²|u|²,
    computed with one matrix product and in-place updates (no (P, M, 2) temporaries; this is
    the FAVM's largest array)."""
    a = np.asarray(a, float)
    u = (np.asarray(b, float) - a).astype(dtype)  # (P, 2)
    v = (np.asarray(q, float) - a).astype(dtype)  # (M, 2)
    L2 = (u * u).sum(1)  # (P,)
    inv = np.where(L2 > 1e-12, 1.0 / np.maximum(L2, 1e-12), 0.0).astype(dtype)[:, None]  # degenerate: t = 0
    dot = u @ v.T  # (P, M)
    t = dot * inv
    np.clip(t, 0.0, 1.0, out=t)
    d2 = t * L2[:, None]
    dot *= 2.0
    d2 -= dot
    d2 *= t
    d2 += (v * v).sum(1)[None, :]
    return np.maximum(d2, 0.0, out=d2)


def segment_distance(q: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """d_path(μ, p) = min_{z ∈ seg(a, b)} ‖μ − z‖ for points q (M, 2) and segments a → b[i]; (P, M)."""
    return np.sqrt(segment_sq_distance(q, a, b))


def _path_kernel_sum(robot_xy, p: np.ndarray, q: np.ndarray, w: np.ndarray, sigma: float) -> np.ndarray:
    if len(q) == 0 or len(p) == 0:
        return np.zeros(len(p))
    # float32: the (P, M) pass is memory-bound and the kernel needs no more than ~1e-7 relative.
    d2 = segment_sq_distance(q, np.asarray(robot_xy, float), p, dtype=np.float32)
    d2 *= np.float32(-1.0 / (2 * sigma * sigma))
    return (np.exp(d2, out=d2) @ np.asarray(w, np.float32)).astype(float)


@dataclasses.dataclass(kw_only=True)
class FavmTerms:
    S_raw: np.ndarray
    E_raw: np.ndarray
    R_raw: np.ndarray
    S: np.ndarray
    E: np.ndarray
    R: np.ndarray
    m_fa: np.ndarray


def favm_terms(candidates_xy: np.ndarray, robot_xy, prims: FusedPrimitives, sets: PrimitiveSets,
               params: FavmParams, *, use_S=True, use_E=True, use_R=True,
               img_mask: np.ndarray | None = None) -> FavmTerms:
    """S, E, R and m_FA over the candidates. img_mask restricts the imagined primitives (per-trajectory
    contributions); use_* switch terms off for the paper's ablations (a disabled term is 0)."""
    p = np.asarray(candidates_xy, float).reshape(-1, 2)
    xy = prims.means[:, :2] if len(prims) else np.zeros((0, 2))
    c = np.clip(prims.confidences, 0.0, 1.0) if len(prims) else np.zeros(0)
    sel = (lambda m: m) if img_mask is None else (lambda m: m & (img_mask | (prims.source == SOURCE_OBS)))
    bf = params.bin_fraction
    zeros = np.zeros(len(p))
    # Kernel truncation: a primitive farther than (farthest candidate + 4σ) from the robot adds
    # less than e^-8 of its weight to any candidate; dropping it bounds the cost.
    r_xy = np.asarray(robot_xy, float)
    reach = float(np.sqrt(np.max(((p - r_xy) ** 2).sum(1)))) if len(p) else 0.0
    d2_r = ((xy - r_xy) ** 2).sum(1) if len(xy) else np.zeros(0)

    def near(mask, cutoff):
        return mask & (d2_r <= (reach + cutoff) ** 2)

    if use_S:
        cut = 4 * params.r_sem
        m_real, m_hyp = near(sets.target_real, cut), near(sel(sets.target_hyp), cut)
        qs, ws = _bin(np.concatenate([xy[m_real], xy[m_hyp]]),
                      np.concatenate([c[m_real], params.lambda_img * c[m_hyp]]), bf * params.r_sem)
        S_raw = _kernel_sum(p, qs, ws, params.r_sem)
    else:
        S_raw = zeros
    if use_E:
        m = near(sel(sets.f_new), params.r_vis)
        qe, we = _bin(xy[m], c[m], bf * params.r_exp)
        E_raw = _kernel_sum(p, qe, we, params.r_exp, cutoff=params.r_vis)
    else:
        E_raw = zeros
    if use_R:
        cut = 4 * params.r_path
        mh, mu = near(sel(sets.hazard_img), cut), near(sel(sets.uncertain_img), cut)
        qr, wr = _bin(np.concatenate([xy[mh], xy[mu]]),
                      np.concatenate([c[mh], params.eta_u * (1.0 - c[mu])]), bf * params.r_path)
        R_raw = _path_kernel_sum(robot_xy, p, qr, wr, params.r_path)
    else:
        R_raw = zeros
    S, E, R = normalize(S_raw), normalize(E_raw), normalize(R_raw)
    m_fa = normalize(params.alpha_sem * S + params.alpha_exp * E - params.alpha_risk * R)
    return FavmTerms(S_raw=S_raw, E_raw=E_raw, R_raw=R_raw, S=S, E=E, R=R, m_fa=m_fa)


def support_counts(candidates_xy: np.ndarray, prims: FusedPrimitives, sets: PrimitiveSets, r: float,
                   bin_size: float = 0.25) -> np.ndarray:
    """|N_r(p)|: navigable fused primitives within r of each candidate (counted on bin_size bins)."""
    p = np.asarray(candidates_xy, float).reshape(-1, 2)
    q = prims.means[sets.navigable, :2] if len(prims) else np.zeros((0, 2))
    if len(q) == 0 or len(p) == 0:
        return np.zeros(len(p), int)
    qb, nb = _bin(q, np.ones(len(q)), bin_size)
    # float32 on coordinates centred on the candidates (no cancellation at world offsets): the
    # (P, M) indicator is the cost here.
    o = p.mean(0)
    d2 = pairwise_sq_dist((p - o).astype(np.float32), (qb - o).astype(np.float32))
    inside = (d2 <= np.float32(r * r)).astype(np.float32)
    return np.rint(inside @ nb.astype(np.float32)).astype(int)


@dataclasses.dataclass(kw_only=True)
class FavmResult:
    terms: FavmTerms
    support: np.ndarray  # |N_r(p)|
    per_trajectory: dict  # traj id -> FavmTerms (C^(v) = terms.m_fa)
    num_img: int
    num_target_hyp: int
    num_f_new: int
    num_hazard_img: int


def compute_favm(candidates_xy: np.ndarray, robot_xy, prims: FusedPrimitives, target_id: int,
                 occ: OccupancyMap | None, params: FavmParams, *, use_S=True, use_E=True, use_R=True,
                 per_trajectory: bool = False) -> FavmResult:
    """The FAVM of one decision. Raises ValueError on non-finite primitives."""
    if len(prims) and not (np.all(np.isfinite(prims.means)) and np.all(np.isfinite(prims.confidences))):
        raise ValueError("fused primitives contain non-finite values")
    # Only imagined primitives and observed target primitives enter S, E and R; the (many)
    # other observed primitives matter only for the support |N_r(p)|. Selecting first keeps the
    # per-primitive work proportional to G_img, not to the whole map.
    z = prims.means[:, 2] if len(prims) else np.zeros(0)
    hazard_cat = _category_mask(prims.labels, params.hazard_categories)
    nav_all = (np.abs(z) <= params.floor_z_max) & ~hazard_cat
    keep = (prims.source == SOURCE_IMG) | (prims.labels == target_id)
    sub = FusedPrimitives(means=prims.means[keep], labels=prims.labels[keep], confidences=prims.confidences[keep],
                          source=prims.source[keep], traj_id=prims.traj_id[keep])
    sets = classify(sub, target_id, occ, params)
    terms = favm_terms(candidates_xy, robot_xy, sub, sets, params, use_S=use_S, use_E=use_E, use_R=use_R)
    per = {}
    if per_trajectory:
        for v in np.unique(sub.traj_id[sub.source == SOURCE_IMG]):
            per[int(v)] = favm_terms(candidates_xy, robot_xy, sub, sets, params, use_S=use_S, use_E=use_E,
                                     use_R=use_R, img_mask=sub.traj_id == v)
    nav_sets = PrimitiveSets(target_real=nav_all, target_hyp=nav_all, navigable=nav_all, f_new=nav_all,
                             hazard_img=nav_all, uncertain_img=nav_all)
    return FavmResult(terms=terms, support=support_counts(candidates_xy, prims, nav_sets, params.r),
                      per_trajectory=per, num_img=int((prims.source == SOURCE_IMG).sum()),
                      num_target_hyp=int(sets.target_hyp.sum()), num_f_new=int(sets.f_new.sum()),
                      num_hazard_img=int(sets.hazard_img.sum()))
