"""Observed Gaussians G_obs in a bounded voxel hash: ``VoxelMap``, fusion, eviction, export.

Per voxel a confidence-weighted running mean of centre, colour and radius, top-K label votes, and
derived label, confidence and opacity (paper App. C: g_i plus confidence and provenance).
"""

import dataclasses

import numpy as np

from systems.gaussians import SOURCE_OBS, Gaussians
from systems.perception.mapper_config import MapperConfig, ro
from systems.perception.observation import FrameObservation
from systems.voxels import voxel_keys

# Columns of VoxelMap.attrs (float32); the last top_k columns are the vote weights.
_A_RGB, _A_RAD, _A_CONF, _A_OPA, _A_VW = slice(0, 3), 3, 4, 5, 6
# Columns of VoxelMap.accum (float32).
_C_W, _C_SEEN = 0, 1


def _empty_ro(shape, dtype):
    return ro(np.zeros(shape, dtype))


@dataclasses.dataclass(frozen=True, kw_only=True)
class VoxelMap:
    """Observed Gaussians in a voxel hash (compact arrays for cheap copy-on-write; read-only).

    Rows are in insertion order. Per row: ``means`` (3) float32 (the Gaussians port gives
    float64); ``attrs`` float32 [r, g, b, radius, confidence, opacity, vote weights (top_k,
    descending)]; ``accum`` float32 [weight, last_seen]; ``votes`` (top_k) int16 labels of the
    vote weights (-1 = empty slot). Use the properties (views). Compact dtypes because every
    update copies these arrays.

    Index (voxel key -> row, keys from ``voxel_keys``): ``sorted_keys``/``order`` (sorted keys
    and their rows) plus a small ``recent_keys``/``recent_order`` of the same form for keys
    inserted since the last merge, so an insertion rewrites only the small index.
    """

    voxel_size: float = 0.05
    top_k: int = 3
    means: np.ndarray = dataclasses.field(default_factory=lambda: _empty_ro((0, 3), np.float32))
    attrs: np.ndarray = dataclasses.field(default_factory=lambda: _empty_ro((0, _A_VW + 3), np.float32))
    accum: np.ndarray = dataclasses.field(default_factory=lambda: _empty_ro((0, 2), np.float32))
    votes: np.ndarray = dataclasses.field(default_factory=lambda: _empty_ro((0, 3), np.int16))
    sorted_keys: np.ndarray = dataclasses.field(default_factory=lambda: _empty_ro(0, np.int64))
    order: np.ndarray = dataclasses.field(default_factory=lambda: _empty_ro(0, np.int32))
    recent_keys: np.ndarray = dataclasses.field(default_factory=lambda: _empty_ro(0, np.int64))
    recent_order: np.ndarray = dataclasses.field(default_factory=lambda: _empty_ro(0, np.int32))

    def __len__(self) -> int:
        return int(self.means.shape[0])

    @property
    def colors(self) -> np.ndarray:
        return self.attrs[:, _A_RGB]

    @property
    def radii(self) -> np.ndarray:
        return self.attrs[:, _A_RAD]

    @property
    def confidences(self) -> np.ndarray:
        return self.attrs[:, _A_CONF]

    @property
    def opacities(self) -> np.ndarray:
        return self.attrs[:, _A_OPA]

    @property
    def vote_weights(self) -> np.ndarray:
        return self.attrs[:, _A_VW:]

    @property
    def weights(self) -> np.ndarray:
        return self.accum[:, _C_W]

    @property
    def last_seen(self) -> np.ndarray:
        return self.accum[:, _C_SEEN]

    @property
    def vote_labels(self) -> np.ndarray:
        return self.votes

    @property
    def labels(self) -> np.ndarray:
        """Winning label per voxel (0 where there is no vote): a new int32 array."""
        return np.where(self.attrs[:, _A_VW] > 0, self.votes[:, 0], 0).astype(np.int32)

    def lookup(self, keys: np.ndarray) -> np.ndarray:
        """Row of each (sorted or not) voxel key, -1 where absent."""
        rows = np.full(len(keys), -1, np.int64)
        for sk, so in ((self.sorted_keys, self.order), (self.recent_keys, self.recent_order)):
            if len(sk):
                pos = np.minimum(np.searchsorted(sk, keys), len(sk) - 1)
                hit = sk[pos] == keys
                rows[hit] = so[pos[hit]]
        return rows


def empty_voxel_map(voxel_size: float = 0.05, top_k: int = 3) -> VoxelMap:
    return VoxelMap(voxel_size=voxel_size, top_k=top_k, attrs=_empty_ro((0, _A_VW + top_k), np.float32),
                    votes=_empty_ro((0, top_k), np.int16))


def integrate_points(vm: VoxelMap, obs: FrameObservation, t: float, config: MapperConfig) -> VoxelMap:
    """Fuses one frame's points into the voxel map (returns a new map; ``vm`` is untouched).

    Per voxel: weight W = sum of point weights w = 1 / (1 + (depth / s)^2), the stored W capped
    at max_weight before adding (so old evidence fades); centre, colour and radius are W-weighted
    running means. Label votes: each point votes confidence * w for its label (unknown label 0:
    unknown_vote_weight * w); per voxel the votes are summed per label with the stored top-K and
    the top-K kept (a label pushed out loses its weight); the vote total is capped at max_weight.
    label = top vote; confidence = (top / total) * (1 - exp(-total / confidence_evidence_scale));
    opacity = 1 - exp(-W / opacity_evidence_scale).
    """
    c = config
    K = vm.top_k
    p = obs.points
    if len(p) == 0:
        return vm
    vs = vm.voxel_size
    w = 1.0 / (1.0 + (obs.depth / c.depth_weight_scale) ** 2)
    uk, inv = np.unique(voxel_keys(p, vs), return_inverse=True)
    U = len(uk)
    sw = np.bincount(inv, w, U)
    rad_pt = np.maximum(obs.footprint, 0.5 * vs)
    sums = np.empty((U, 7))
    for k in range(3):
        sums[:, k] = np.bincount(inv, w * p[:, k], U)
        sums[:, 3 + k] = np.bincount(inv, w * obs.colors[:, k], U)
    sums[:, 6] = np.bincount(inv, w * rad_pt, U)
    # This frame's votes as a dense (U, L) table over the L labels present in the frame.
    lab = np.maximum(obs.labels.astype(np.int64), 0)
    vote = np.where(lab != 0, obs.label_conf * w, c.unknown_vote_weight * w)
    present = np.flatnonzero(np.bincount(lab))
    L = len(present)
    lut = np.zeros(int(present[-1]) + 1, np.int64)
    lut[present] = np.arange(L)
    fv = np.bincount(inv * L + lut[lab], vote, U * L).reshape(U, L)

    n = len(vm)
    rows = vm.lookup(uk)
    jf = np.flatnonzero(rows >= 0)
    jn = np.flatnonzero(rows < 0)
    idx = rows[jf]
    old_attrs = vm.attrs[idx]
    old_accum = vm.accum[idx]

    # Geometry and colour: W-weighted running means (new voxels: this frame's means).
    w_old = np.zeros(U)
    w_old[jf] = np.minimum(old_accum[:, _C_W], c.max_weight)
    prev = np.zeros((U, 7))
    prev[jf, :3] = vm.means[idx]
    prev[jf, 3:6] = old_attrs[:, _A_RGB]
    prev[jf, 6] = old_attrs[:, _A_RAD]
    w_tot = w_old + sw
    mean = (prev * w_old[:, None] + sums) / w_tot[:, None]

    # Votes: stored top-K (U, K) + this frame's (U, L); same labels summed, top-K kept.
    sl = np.full((U, K), -1, np.int64)
    swt = np.zeros((U, K))
    sl[jf] = vm.votes[idx]
    swt[jf] = old_attrs[:, _A_VW:]
    col_of = np.full(max(int(present[-1]), int(sl.max(initial=0))) + 2, -1, np.int64)
    col_of[present] = np.arange(L)
    for k in range(K):  # a stored label present in this frame takes its votes (and they leave fv)
        col = col_of[sl[:, k]]  # sl = -1 indexes the trailing -1 entry
        hit = np.flatnonzero(col >= 0)
        swt[hit, k] += fv[hit, col[hit]]
        fv[hit, col[hit]] = 0.0
    cl = np.concatenate([sl, np.broadcast_to(present, (U, L))], 1)
    cw = np.concatenate([swt, fv], 1)
    top = np.argsort(-cw, axis=1, kind="stable")[:, :K]
    vl = np.take_along_axis(cl, top, 1)
    vw = np.take_along_axis(cw, top, 1)
    vl[vw <= 0] = -1
    vw[vw <= 0] = 0.0
    total = vw.sum(1)
    scale = np.where(total > c.max_weight, c.max_weight / np.maximum(total, 1e-12), 1.0)
    vw *= scale[:, None]
    total *= scale

    attrs = np.empty((U, _A_VW + K), np.float32)
    attrs[:, _A_RGB] = np.clip(mean[:, 3:6], 0.0, 1.0)
    attrs[:, _A_RAD] = mean[:, 6]
    attrs[:, _A_CONF] = np.where(total > 0, vw[:, 0] / np.maximum(total, 1e-12), 0.0) * (
        1.0 - np.exp(-total / c.confidence_evidence_scale))
    attrs[:, _A_OPA] = 1.0 - np.exp(-w_tot / c.opacity_evidence_scale)
    attrs[:, _A_VW:] = vw
    accum = np.empty((U, 2), np.float32)
    accum[:, _C_W] = w_tot
    accum[:, _C_SEEN] = t

    def merged(old, new):
        out = np.concatenate([old, new[jn].astype(old.dtype, copy=False)])
        out[idx] = new[jf]
        return ro(out)

    means = merged(vm.means, mean[:, :3])
    attrs = merged(vm.attrs, attrs)
    accum = merged(vm.accum, accum)
    votes = merged(vm.votes, vl.astype(np.int16))
    # New keys go to the small recent index; it is merged into the main one when it grows.
    new_keys = uk[jn]  # sorted (np.unique)
    new_rows = np.arange(n, n + len(jn), dtype=np.int32)
    rpos = np.searchsorted(vm.recent_keys, new_keys)
    recent_keys = np.insert(vm.recent_keys, rpos, new_keys)
    recent_order = np.insert(vm.recent_order, rpos, new_rows)
    sorted_keys, order = vm.sorted_keys, vm.order
    if len(recent_keys) > max(8192, len(sorted_keys) // 8):
        mpos = np.searchsorted(sorted_keys, recent_keys)
        sorted_keys = ro(np.insert(sorted_keys, mpos, recent_keys))
        order = ro(np.insert(order, mpos, recent_order))
        recent_keys, recent_order = np.zeros(0, np.int64), np.zeros(0, np.int32)
    return VoxelMap(voxel_size=vs, top_k=K, means=means, attrs=attrs, accum=accum, votes=votes,
                    sorted_keys=sorted_keys, order=order, recent_keys=ro(recent_keys), recent_order=ro(recent_order))


def evict_voxels(vm: VoxelMap, center_xy, t: float, config: MapperConfig) -> tuple[VoxelMap, int]:
    """Enforces ``max_primitives``: when over it, drops the voxels with the highest
    (xy distance to ``center_xy`` + evict_age_weight * age) down to evict_to_fraction * max."""
    n = len(vm)
    cap = int(config.max_primitives)
    if n <= cap:
        return vm, 0
    target = max(0, min(cap, int(cap * config.evict_to_fraction)))
    n_drop = n - target
    score = (np.hypot(vm.means[:, 0] - center_xy[0], vm.means[:, 1] - center_xy[1])
             + config.evict_age_weight * (t - vm.last_seen))
    keep = np.ones(n, bool)
    keep[np.argpartition(score, n - n_drop)[n - n_drop:] if n_drop < n else slice(None)] = False
    all_keys = np.concatenate([vm.sorted_keys, vm.recent_keys])
    all_rows = np.concatenate([vm.order, vm.recent_order])
    o = np.argsort(all_keys, kind="stable") if len(vm.recent_keys) else np.arange(len(all_keys))
    all_keys, all_rows = all_keys[o], all_rows[o]
    keep_sorted = keep[all_rows]
    new_index = (np.cumsum(keep) - 1).astype(np.int32)
    return VoxelMap(voxel_size=vm.voxel_size, top_k=vm.top_k, means=ro(vm.means[keep]), attrs=ro(vm.attrs[keep]),
                    accum=ro(vm.accum[keep]), votes=ro(vm.votes[keep]), sorted_keys=ro(all_keys[keep_sorted]),
                    order=ro(new_index[all_rows[keep_sorted]])), int(n_drop)


def gaussians_from_voxels(vm: VoxelMap) -> Gaussians:
    """G_obs as a Gaussians struct (source obs, traj_id -1). colors / radii / opacities /
    confidences are read-only (strided) views of the map's storage; the rest are new arrays."""
    n = len(vm)
    return Gaussians(means=vm.means.astype(np.float64), colors=vm.colors, radii=vm.radii,
                     opacities=vm.opacities, labels=vm.labels, confidences=vm.confidences,
                     source=np.full(n, SOURCE_OBS, np.uint8), traj_id=np.full(n, -1, np.int16))

