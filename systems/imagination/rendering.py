"""Back-projection and splatting: depth images to Gaussians and Gaussians to z-buffered depth / label views
(the renderer of the scale alignment's D̂ and of the virtual views).
"""

import math

import numpy as np

from systems.gaussians import SOURCE_OBS, Gaussians
from systems.voxels import voxel_merge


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
