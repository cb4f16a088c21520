"""Voxel keys, votes and the voxel merge: the ground floor shared by mapping, the oracle and fusion.

Keys pack three voxel indices into one int64 (21 bits per axis, ±2^20 voxels: 52 km at 5 cm).
Two grids use the packing:

* ``voxel_keys`` -- the map grid of systems.perception: voxel i spans [i v, (i + 1) v);
* ``shifted_voxel_keys`` -- the imagination grid (oracle de-duplication, fusion), shifted by half a
  voxel (``VOXEL_OFFSET``): voxel i spans [(i − ½) v, (i + ½) v).
"""

import numpy as np

from systems.gaussians import SOURCE_IMG, SOURCE_OBS, Gaussians

_KEY_OFF = 1 << 20  # voxel index offset: ±2^20 voxels per axis
_KEY_MASK = (1 << 21) - 1


def key_indices(keys: np.ndarray):
    """The three (offset) voxel indices packed in int64 keys."""
    keys = np.asarray(keys, np.int64)
    return (keys >> 42) & _KEY_MASK, (keys >> 21) & _KEY_MASK, keys & _KEY_MASK


def voxel_keys(p: np.ndarray, voxel_size: float) -> np.ndarray:
    """int64 hash keys of the voxels containing points (N, 3) (21 bits per axis)."""
    ijk = np.floor(p / voxel_size).astype(np.int64) + _KEY_OFF
    np.clip(ijk, 0, (1 << 21) - 1, out=ijk)
    return (ijk[:, 0] << 42) | (ijk[:, 1] << 21) | ijk[:, 2]


def voxel_key_centers(keys: np.ndarray, voxel_size: float) -> np.ndarray:
    ijk = np.stack(key_indices(keys), axis=1) - _KEY_OFF
    return (ijk + 0.5) * voxel_size


VOXEL_OFFSET = 0.5  # the grid is shifted by half a voxel: voxel i spans [(i − ½) v, (i + ½) v)


def shifted_voxel_keys(p: np.ndarray, voxel: float) -> np.ndarray:
    """int64 keys of the voxels that contain the points (N, 3).

    The grid is shifted by half a voxel (``VOXEL_OFFSET``) so that the floor z = 0 and the
    scenes' axis-aligned faces (multiples of 5 cm) lie mid-voxel, not on a voxel face where
    round-off would split one surface into two voxel layers.
    """
    ijk = np.floor(np.asarray(p, np.float64) / voxel + VOXEL_OFFSET).astype(np.int64) + _KEY_OFF
    return (ijk[:, 0] << 42) | (ijk[:, 1] << 21) | ijk[:, 2]


def shifted_voxel_lower_corners(keys: np.ndarray, voxel: float) -> np.ndarray:
    ijk = np.stack(key_indices(keys), 1) - _KEY_OFF
    return (ijk - VOXEL_OFFSET) * voxel


def small_codes(values: np.ndarray):
    """(distinct values, code per element) for small-range integers without a sort."""
    values = np.asarray(values)
    lo, hi = int(values.min()), int(values.max())
    if hi - lo < 4096:
        present = np.bincount(values.astype(np.int64) - lo, minlength=hi - lo + 1) > 0
        uv = np.nonzero(present)[0] + lo
        lut = np.cumsum(present) - 1
        return uv.astype(values.dtype), lut[values.astype(np.int64) - lo]
    return np.unique(values, return_inverse=True)


def weighted_vote(inv: np.ndarray, n_groups: int, values: np.ndarray, w: np.ndarray):
    """Per group argmax_c Σ w 1[value = c] (ties: the smaller value) and the winner's weight
    fraction (agreement), from one dense (groups, distinct values) bincount table."""
    uv, vi = small_codes(values)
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


def unique_inverse(keys: np.ndarray):
    """np.unique(keys, return_inverse=True) from one argsort (faster for int64 keys)."""
    order = np.argsort(keys)
    sk = keys[order]
    new = np.empty(len(sk), bool)
    new[:1] = True
    np.not_equal(sk[1:], sk[:-1], out=new[1:])
    inv = np.empty(len(keys), np.int64)
    inv[order] = np.cumsum(new) - 1
    return sk[new], inv


def vote_multi(inv, counts, values, w):
    """weighted_vote that tabulates only the members of multi-member groups (most voxels hold one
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
        v, a = weighted_vote(remap[inv[multi]], len(groups), values[multi], w[multi])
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
    keys = shifted_voxel_keys(g.means, voxel)
    uk, inv = unique_inverse(keys)
    m = len(uk)
    w = np.ones(n) if weights is None else np.maximum(np.asarray(weights, np.float64), 0.0)
    w = np.where(w > 0, w, 1e-9)  # all-zero voxels fall back to uniform means
    W = np.bincount(inv, w, m)
    counts = np.bincount(inv, None, m).astype(np.int64)

    def wmean(x):
        return np.bincount(inv, w * x, m) / W

    means = np.stack([wmean(g.means[:, k]) for k in range(3)], 1)
    if clamp:
        lo = shifted_voxel_lower_corners(uk, voxel)
        means = np.clip(means, lo, lo + voxel * (1 - 1e-9))
    colors = np.stack([wmean(g.colors[:, k]) for k in range(3)], 1)
    labels, agree = vote_multi(inv, counts, g.labels, w)
    traj, _ = vote_multi(inv, counts, g.traj_id, w)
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
