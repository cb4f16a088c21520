"""Fusion of the aligned futures with the observation in a voxel grid: G_fuse = Merge(G_obs ∪ G_img)
(step 6 of systems/imagination/pipeline.py).
"""

import numpy as np

from systems.gaussians import SOURCE_IMG, Gaussians, concat_gaussians, field_names, select_gaussians
from systems.imagination.config import ImaginationConfig
from systems.nputil import column_max, column_min
from systems.voxels import key_indices, shifted_voxel_keys, voxel_merge


def _join_keys(keys: np.ndarray, probe: np.ndarray):
    """Hash join of ``probe`` keys against the sorted unique ``keys``: (probe rows, key positions)
    of the matches.  A dense lookup table over the keys' index box when it is small, else a
    binary search."""
    if len(keys) == 0 or len(probe) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)

    ki, kj, kk = key_indices(keys)
    lo = np.array([ki.min(), kj.min(), kk.min()])
    ext = np.array([ki.max(), kj.max(), kk.max()]) - lo + 1
    if int(np.prod(ext)) <= 16_000_000:
        table = np.full(int(np.prod(ext)), -1, np.int32)
        table[((ki - lo[0]) * ext[1] + (kj - lo[1])) * ext[2] + (kk - lo[2])] = np.arange(len(keys), dtype=np.int32)
        pi, pj, pk = key_indices(probe)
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
            obs_rows, obs_pos = _join_keys(keys, shifted_voxel_keys(m[cand], v))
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
