"""One RGB-D frame -> world points: back-projection, floor-plane fit and point classification.

``observe_frame`` turns an (already validated) frame into a ``FrameObservation``, which the voxel
map, the occupancy grid and the detections consume (see systems/perception/mapping.py).
"""

import dataclasses
import functools
import math

import numpy as np

from systems.perception.mapper_config import BELOW, FLOOR, OBST, OTHER, MapperConfig, ro

# ---------------------------------------------------------------------------------------------
# Geometry.

def _without_too_close(no_ret: np.ndarray, depth: np.ndarray, near: float) -> np.ndarray:
    """``no_ret`` without the no-return regions that border a return nearer than ``near``.

    A sensor reports 0 both for no return (a deep drop: the pit evidence of
    negative_from_invalid_rays) and for a surface closer than its minimum range. A region of
    missing depth next to returns just beyond that range is a surface too close to measure, not a
    hole: counting it put phantom pits on the floor behind every piece of furniture the camera
    came close to (issue 14: up to 1 m^2 of NEGATIVE cells on free floor per occlusion episode,
    inflated into no-go zones by the planner)."""
    if not no_ret.any():
        return no_ret
    valid = (depth > 0) & np.isfinite(depth)
    close = valid & (depth < near)
    if not close.any():
        return no_ret
    import cv2  # noqa: PLC0415 - only when both are present

    _, lab = cv2.connectedComponents(no_ret.astype(np.uint8), connectivity=8)
    touch = cv2.dilate(close.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    bad = np.unique(lab[touch & no_ret])
    return no_ret & ~np.isin(lab, bad[bad > 0])


def _touching_floor(no_ret: np.ndarray, floor: np.ndarray) -> np.ndarray:
    """``no_ret`` without the no-return regions that touch no floor pixel (8-connected).

    A deep drop is a hole in a floor the camera sees: its no-return region borders the floor
    returns in front of it. A region that borders none is a blinded view (a surface closer than
    the minimum range filling the image, issue 14 v7: calibration occlusion 5034, a camera 0.2 m
    from a bathroom fixture put 2.6 m^2 of pits into the next room, through the wall), not a pit."""
    if not no_ret.any():
        return no_ret
    if not floor.any():
        return np.zeros_like(no_ret)
    import cv2  # noqa: PLC0415 - only when both are present

    _, lab = cv2.connectedComponents(no_ret.astype(np.uint8), connectivity=8)
    touch = cv2.dilate(floor.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    good = np.unique(lab[touch & no_ret])
    return no_ret & np.isin(lab, good[good > 0])


def _floor_below(no_ret: np.ndarray, grid_class: np.ndarray) -> np.ndarray:
    """``no_ret`` only where the nearest valid return *below* the pixel in its (strided) image
    column is a floor return.

    A drop is a hole in the floor ahead: going down its column from a no-return pixel one meets
    the floor in front of the hole. A surface nearer than the minimum range (the camera beside a
    sofa's arm, a table leg in front of the lens) blanks whole columns down to the image's bottom
    edge, or lies in front of whatever is below it, and only touches the floor sideways; the
    8-connected contact of ``_touching_floor`` counted that sideways contact as a hole (issue 14:
    11 % of occlusion episodes, a family without a single pit, ended with NEGATIVE cells, up to
    900 of them, on free floor beside furniture the camera came close to)."""
    if not no_ret.any():
        return no_ret
    hh, ww = grid_class.shape
    valid = grid_class >= 0  # -1: no point in this pixel
    idx = np.where(valid, np.arange(hh)[:, None], hh)
    # First valid row at or below each row: strictly below for a no-return pixel (never valid).
    below = np.minimum.accumulate(idx[::-1], axis=0)[::-1]
    cls_below = grid_class[np.minimum(below, hh - 1), np.arange(ww)[None, :]]
    return no_ret & (below < hh) & (cls_below == FLOOR)


@functools.lru_cache(maxsize=8)
def _unit_depth_rays(K_bytes: bytes, height: int, width: int, stride: int, offset: float) -> np.ndarray:
    """K^-1 [u, v, 1] for the strided pixel grid (read-only, memoised: a pure function of its key).

    Also returns the largest ray length (range per metre of depth)."""
    Kinv = np.linalg.inv(np.frombuffer(K_bytes, np.float64).reshape(3, 3))
    u = np.arange(0, width, stride) + offset
    v = np.arange(0, height, stride) + offset
    # K^-1 [u, v, 1] = Kinv[:, 0] u + Kinv[:, 1] v + Kinv[:, 2].
    rays = (Kinv[:, 0][None, None, :] * u[None, :, None] + Kinv[:, 1][None, None, :] * v[:, None, None]
            + Kinv[:, 2][None, None, :])
    return ro(rays), float(np.sqrt(np.einsum("ijk,ijk->ij", rays, rays).max())) if rays.size else 0.0


def backproject_depth(depth: np.ndarray, K: np.ndarray, *, stride: int = 1, pixel_center_offset: float = 0.5,
                      depth_min: float = 0.0, depth_max: float = np.inf):
    """x = D(p) K^-1 [u, v, 1] for every ``stride``-th pixel (camera frame C, Drake axes).

    Pixel (row i, col j) has (u, v) = (j, i) + pixel_center_offset. Returns (p_C (h, w, 3)
    float64, valid (h, w) bool, rows (h,), cols (w,)) for the strided sizes h, w; invalid pixels
    (non-finite, <= 0 or outside [depth_min, depth_max]) hold zeros.
    """
    depth = np.asarray(depth)
    s = max(1, int(stride))
    rows = np.arange(0, depth.shape[0], s)
    cols = np.arange(0, depth.shape[1], s)
    d = depth[::s, ::s].astype(np.float64)
    with np.errstate(invalid="ignore"):
        valid = (d >= depth_min) & (d <= depth_max) & (d > 0)  # False for NaN and +-inf (depth_max finite)
    if not np.isfinite(depth_max):
        valid &= np.isfinite(d)
    d = np.where(valid, d, 0.0)
    rays, _ = _unit_depth_rays(np.ascontiguousarray(K, np.float64).tobytes(), depth.shape[0], depth.shape[1], s,
                               float(pixel_center_offset))
    return d[..., None] * rays, valid, rows, cols


def transform_points(X_AB: np.ndarray, p_B: np.ndarray) -> np.ndarray:
    """p_A = R_AB p_B + p_AB for points of shape (..., 3)."""
    X_AB = np.asarray(X_AB, np.float64)
    return p_B @ X_AB[:3, :3].T + X_AB[:3, 3]


def surface_normals(p: np.ndarray, valid: np.ndarray):
    """Unnormalised normals of an organised point image (h, w, 3) by central differences.

    Returns (n (h, w, 3), ok (h, w) bool); border pixels and pixels with an invalid 4-neighbour
    have ok = False. The normal is in the frame of ``p``.
    """
    h, w = valid.shape
    n = np.zeros((h, w, 3), p.dtype)
    ok = np.zeros((h, w), bool)
    if h < 3 or w < 3:
        return n, ok
    dx = p[1:-1, 2:] - p[1:-1, :-2]
    dy = p[2:, 1:-1] - p[:-2, 1:-1]
    n[1:-1, 1:-1, 0] = dx[..., 1] * dy[..., 2] - dx[..., 2] * dy[..., 1]
    n[1:-1, 1:-1, 1] = dx[..., 2] * dy[..., 0] - dx[..., 0] * dy[..., 2]
    n[1:-1, 1:-1, 2] = dx[..., 0] * dy[..., 1] - dx[..., 1] * dy[..., 0]
    ok[1:-1, 1:-1] = valid[1:-1, 1:-1] & valid[1:-1, 2:] & valid[1:-1, :-2] & valid[2:, 1:-1] & valid[:-2, 1:-1]
    return n, ok


def fit_floor_plane(points: np.ndarray, candidates: np.ndarray, center_xy, config: MapperConfig):
    """Fits z = a (x - cx) + b (y - cy) + c to ``points[candidates]``; one 2 cm trimming pass.

    Returns ((a, b, c, cx, cy), ok). ok = False (and the plane z = 0) when there are too few
    candidates or the fit is too tilted / offset.
    """
    cx, cy = float(center_xy[0]), float(center_xy[1])
    flat = (0.0, 0.0, 0.0, cx, cy)
    P = points[candidates]
    if P.shape[0] > 1500:  # plenty for 3 parameters; keeps the fit cheap
        P = P[np.linspace(0, P.shape[0] - 1, 1500).astype(np.int64)]
    if P.shape[0] < config.floor_fit_min_points:
        return flat, False
    A = np.column_stack([P[:, 0] - cx, P[:, 1] - cy, np.ones(len(P))])
    z = P[:, 2]
    sol = None
    keep = np.ones(len(P), bool)
    for _ in range(2):
        if keep.sum() < config.floor_fit_min_points:
            return flat, False
        Ak, zk = A[keep], z[keep]
        M = Ak.T @ Ak
        if abs(np.linalg.det(M)) < 1e-12 * max(1.0, float(np.trace(M))) ** 3:
            return flat, False
        sol = np.linalg.solve(M, Ak.T @ zk)
        keep = np.abs(A @ sol - z) < 0.02
    a, b, c = (float(x) for x in sol)
    if (math.degrees(math.atan(math.hypot(a, b))) > config.floor_fit_max_tilt_deg
            or abs(c) > config.floor_fit_max_offset):
        return flat, False
    return (a, b, c, cx, cy), True


def plane_height(plane, xy: np.ndarray) -> np.ndarray:
    a, b, c, cx, cy = plane
    return a * (xy[..., 0] - cx) + b * (xy[..., 1] - cy) + c


# ---------------------------------------------------------------------------------------------
# One frame's observation.

@dataclasses.dataclass(kw_only=True)
class FrameObservation:
    """One frame after back-projection, floor fit and classification (world frame).

    Flat arrays (M rows) hold the valid points; grid arrays (h, w) keep the strided image layout
    for neighbour-based occupancy filling.
    """

    points: np.ndarray  # (M, 3) p_W
    depth: np.ndarray  # (M,) m along the optical axis
    colors: np.ndarray  # (M, 3) float32 in [0, 1]
    labels: np.ndarray  # (M,) int32
    label_conf: np.ndarray  # (M,) float32
    height: np.ndarray  # (M,) m above the fitted floor plane
    klass: np.ndarray  # (M,) int8: 0 other, 1 floor, 2 obstacle band, 3 well below the floor
    footprint: np.ndarray  # (M,) m, half the strided pixel's footprint at its depth
    p_WC: np.ndarray  # (3,) camera position
    camera_height: float  # m above the floor plane
    plane: tuple  # (a, b, c, cx, cy), see fit_floor_plane
    floor_fit_ok: bool
    grid_class: np.ndarray  # (h, w) int8 class per strided pixel, -1 = invalid
    grid_xy: np.ndarray  # (h, w, 2) world xy per strided pixel; for class 3 the floor-plane crossing of its ray
    grid_height: np.ndarray  # (h, w) float32 height above the floor plane per strided pixel (invalid: 0)
    grid_up: np.ndarray  # (h, w) bool: the pixel has a valid normal within floor_max_normal_tilt_deg of vertical
    column_dir: np.ndarray  # (w, 2) unit world-xy direction of each strided column's central ray
    max_range: float  # m, bound on the xy distance of any point of this frame from the camera
    pixel_pitch: float  # rad, angle between neighbouring strided pixels (stride / focal length)
    noreturn_floor_xy: np.ndarray  # (Q, 2) floor-plane crossings of no-return rays (negative_from_invalid_rays)


def observe_frame(depth: np.ndarray, K: np.ndarray, X_WC: np.ndarray, config: MapperConfig, *,
                  rgb: np.ndarray | None = None, labels: np.ndarray | None = None,
                  label_conf: np.ndarray | None = None) -> FrameObservation:
    """Back-projects, transforms, fits the floor and classifies one (already validated) frame."""
    c = config
    s = max(1, int(c.pixel_stride))
    depth = np.asarray(depth)
    K = np.asarray(K, np.float64)
    X_WC = np.asarray(X_WC, np.float64)
    R, p_WC = X_WC[:3, :3], X_WC[:3, 3].copy()
    p_C, valid, _, _ = backproject_depth(depth, K, stride=s, pixel_center_offset=c.pixel_center_offset,
                                         depth_min=c.depth_min, depth_max=c.depth_max)
    hh, ww = valid.shape
    # Normals in C (differences are rotation-invariant); only their world-z component matters.
    n_C, n_ok = surface_normals(p_C.astype(np.float32), valid)
    up_C = R[2, :]  # world +z expressed in C
    with np.errstate(invalid="ignore", divide="ignore"):
        nz = np.abs(n_C @ up_C) / np.maximum(np.sqrt(np.einsum("ijk,ijk->ij", n_C, n_C)), 1e-12)
    cos_tilt = math.cos(math.radians(c.floor_max_normal_tilt_deg))
    up = nz >= cos_tilt
    p_W = transform_points(X_WC, p_C)
    flat = np.flatnonzero(valid)
    pts = p_W.reshape(-1, 3)[flat]
    d = p_C[..., 2].ravel()[flat]
    up_s = (up & n_ok).ravel()[flat]
    if c.fit_floor:
        cand = up_s & (np.abs(pts[:, 2]) < c.floor_fit_band)
        plane, ok = fit_floor_plane(pts, cand, p_WC[:2], c)
    else:
        plane, ok = (0.0, 0.0, 0.0, float(p_WC[0]), float(p_WC[1])), False
    h = pts[:, 2] - plane_height(plane, pts[:, :2])
    up_l = (up | ~n_ok).ravel()[flat]  # height-only where no normal is available
    klass = np.zeros(len(pts), np.int8)
    klass[(h >= c.obstacle_min_z) & (h <= c.obstacle_max_z)] = OBST
    klass[(np.abs(h) <= c.floor_tolerance) & up_l] = FLOOR
    # Well below the floor, or a steep surface (a pit's far wall) below the floor by more than the
    # floor tolerance: the ray went through the floor plane, so the floor is missing there.
    wall_below = (h < -c.floor_tolerance) & n_ok.ravel()[flat] & ~up.ravel()[flat]
    klass[(h < -c.negative_min_depth) | wall_below] = BELOW
    hc = float(p_WC[2] - plane_height(plane, p_WC[:2]))

    grid_class = np.full(hh * ww, -1, np.int8)
    grid_class[flat] = klass
    grid_height = np.zeros(hh * ww, np.float32)
    grid_height[flat] = h
    grid_xy = p_W[..., :2].reshape(-1, 2).copy()
    below = klass == BELOW
    if hc > 0 and np.any(below):
        fb = flat[below]
        tcross = hc / (hc - h[below])  # fraction of the camera->point segment where it crosses the floor
        grid_xy[fb] = p_WC[:2] + tcross[:, None] * (pts[below, :2] - p_WC[:2])
    elif np.any(below):
        grid_class[flat[below]] = OTHER

    def take(img, dtype, default, ch=None):
        if img is None or np.asarray(img).shape[:2] != depth.shape:
            return np.full((len(flat),) + ((ch,) if ch else ()), default, dtype)
        sub = np.asarray(img)[::s, ::s]
        sub = sub.reshape((-1, ch) if ch else (-1,))
        return sub[flat].astype(dtype)

    colors = take(rgb, np.float32, 127.5, 3) * np.float32(1.0 / 255.0)
    lab = take(labels, np.int32, 0)
    conf = take(label_conf, np.float32, 0.0)
    fmean = 0.5 * (abs(K[0, 0]) + abs(K[1, 1]))
    footprint = 0.5 * d * s / max(fmean, 1e-9)
    rays, ray_len = _unit_depth_rays(np.ascontiguousarray(K).tobytes(), depth.shape[0], depth.shape[1], s,
                                     float(c.pixel_center_offset))
    col_dir = (rays[hh // 2] @ R.T)[:, :2]
    col_dir /= np.maximum(np.linalg.norm(col_dir, axis=1, keepdims=True), 1e-12)
    max_range = c.depth_max * ray_len + 2 * c.grid_resolution

    noreturn = np.zeros((0, 2))
    if c.negative_from_invalid_rays and hc > 0:
        dd = depth[::s, ::s]
        no_ret = (dd == 0) | (dd == np.inf) if dd.dtype.kind == "f" else dd == 0
        no_ret = _without_too_close(no_ret, dd, c.depth_min + c.negative_noreturn_near_margin)
        if c.negative_noreturn_needs_floor and no_ret.shape == (hh, ww):
            no_ret = _touching_floor(no_ret, grid_class.reshape(hh, ww) == FLOOR)
        if c.negative_noreturn_floor_below and no_ret.shape == (hh, ww):
            no_ret = _floor_below(no_ret, grid_class.reshape(hh, ww))
        # Depth (along the optical axis; rays have z_C = 1) at which each ray meets the floor.
        ray_dz = rays @ R[2, :]
        with np.errstate(divide="ignore"):
            t_floor = hc / -ray_dz
        no_ret &= (ray_dz < 0) & (t_floor >= c.depth_min) & (t_floor <= min(c.negative_invalid_max_range, c.depth_max))
        idx = np.flatnonzero(no_ret)
        if idx.size:
            rays_xy = rays.reshape(-1, 3)[idx] @ R[:2, :].T
            noreturn = p_WC[:2] + t_floor.ravel()[idx, None] * rays_xy
    return FrameObservation(points=pts, depth=d, colors=colors, labels=lab, label_conf=conf, height=h,
                            klass=klass, footprint=footprint, p_WC=p_WC, camera_height=hc, plane=plane,
                            floor_fit_ok=ok, grid_class=grid_class.reshape(hh, ww),
                            grid_xy=grid_xy.reshape(hh, ww, 2), grid_height=grid_height.reshape(hh, ww),
                            grid_up=up & n_ok,
                            column_dir=col_dir, max_range=max_range,
                            pixel_pitch=s / max(fmean, 1e-9),
                            noreturn_floor_xy=noreturn)

