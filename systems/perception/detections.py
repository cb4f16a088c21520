"""Target detections: per-frame xy clusters of target-labelled points, tracked across frames.

A track seen in >= ``MapperConfig.detection_min_frames`` distinct frames is verified.
"""

import dataclasses

import numpy as np
from scipy import ndimage

from systems.nputil import column_max, column_min
from systems.perception.mapper_config import MapperConfig
from systems.perception.observation import FrameObservation
from systems.voxels import voxel_keys


@dataclasses.dataclass(frozen=True, kw_only=True)
class Detection:
    """A tracked cluster of target-category points (world frame)."""

    track_id: int = -1
    category_id: int = 0
    centroid: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))  # (3,) m, mean of points
    points: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 3)))  # (M, 3) voxel-downsampled
    frames_seen: int = 0  # distinct frames that contributed
    first_seen: float = -1.0  # s
    last_seen: float = -1.0  # s
    last_frame: int = -1  # index of the last contributing integrated frame
    confidence: float = 0.0  # mean segmentation confidence of its points
    verified: bool = False  # frames_seen >= detection_min_frames


def cluster_points_xy(points: np.ndarray, cell: float, min_points: int) -> list[np.ndarray]:
    """Index arrays of 8-connected xy clusters (``cell`` m cells) with >= min_points points."""
    if len(points) == 0:
        return []
    ij = np.floor(points[:, :2] / cell).astype(np.int64)
    lo = column_min(ij)
    ij -= lo
    span = column_max(ij) + 1
    if span[0] * span[1] > 4_000_000:  # absurdly spread points: coarsen rather than allocate
        return cluster_points_xy(points, cell * 4, min_points)
    img = np.zeros(tuple(span), bool)
    img[ij[:, 0], ij[:, 1]] = True
    lab, n = ndimage.label(img, structure=np.ones((3, 3), bool))
    pl = lab[ij[:, 0], ij[:, 1]]
    order = np.argsort(pl, kind="stable")
    starts = np.searchsorted(pl[order], np.arange(1, n + 2))
    groups = [order[starts[k]:starts[k + 1]] for k in range(n)]
    return [g for g in groups if len(g) >= min_points]


def _downsample(points: np.ndarray, voxel: float, cap: int) -> np.ndarray:
    if len(points) == 0:
        return points
    _, first = np.unique(voxel_keys(points, voxel), return_index=True)
    pts = points[np.sort(first)]
    if len(pts) > cap:
        pts = pts[np.linspace(0, len(pts) - 1, cap).astype(np.int64)]
    return pts


def update_detections(tracks: tuple, obs: FrameObservation, target_id: int, t: float, frame_index: int,
                      next_id: int, config: MapperConfig) -> tuple[tuple, int]:
    """Clusters this frame's target-labelled points and merges them into the tracks."""
    c = config
    if target_id == 0:
        return tracks, next_id
    sel = obs.labels == target_id
    pts = obs.points[sel]
    conf = obs.label_conf[sel]
    tracks = list(tracks)
    for g in sorted(cluster_points_xy(pts, c.detection_cluster_cell, c.detection_min_points), key=len, reverse=True):
        P, C = pts[g], conf[g]
        cen = P.mean(0)
        best, best_d = -1, c.detection_assoc_radius
        for i, tr in enumerate(tracks):
            if tr.category_id != target_id:
                continue
            dist = float(np.hypot(*(tr.centroid[:2] - cen[:2])))
            if dist <= best_d:
                best, best_d = i, dist
        if best < 0:
            merged_pts = _downsample(P, c.voxel_size, c.detection_max_points)
            tracks.append(Detection(track_id=next_id, category_id=target_id, centroid=merged_pts.mean(0),
                                    points=merged_pts, frames_seen=1, first_seen=t, last_seen=t,
                                    last_frame=frame_index, confidence=float(C.mean()),
                                    verified=1 >= c.detection_min_frames))
            next_id += 1
        else:
            tr = tracks[best]
            merged_pts = _downsample(np.concatenate([tr.points, P]), c.voxel_size, c.detection_max_points)
            frames = tr.frames_seen + (1 if tr.last_frame != frame_index else 0)
            conf_new = (tr.confidence * tr.frames_seen + float(C.mean())) / (tr.frames_seen + 1)
            tracks[best] = dataclasses.replace(tr, centroid=merged_pts.mean(0), points=merged_pts,
                                               frames_seen=frames, last_seen=t, last_frame=frame_index,
                                               confidence=conf_new, verified=frames >= c.detection_min_frames)
    if len(tracks) > c.detection_max_tracks:
        tracks.sort(key=lambda d: (d.verified, d.last_seen), reverse=True)
        tracks = tracks[:c.detection_max_tracks]
        tracks.sort(key=lambda d: d.track_id)
    for tr in tracks:
        tr.points.flags.writeable = False
        tr.centroid.flags.writeable = False
    return tuple(tracks), next_id


def verified_detections(detections) -> list[Detection]:
    return [d for d in detections if d.verified]
