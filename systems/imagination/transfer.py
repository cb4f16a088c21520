"""Semantic transfer (paper Appendix C): depth-consistent projection of imagined primitives into labelled
views and multi-view voting (step 4 of systems/imagination/pipeline.py).
"""

import dataclasses

import numpy as np

from systems.imagination.config import ImaginationConfig
from systems.voxels import vote_multi


@dataclasses.dataclass(kw_only=True)
class LabelledView:
    """A view with a depth and a label image, posed in W (for semantic transfer)."""

    K: np.ndarray  # (3, 3)
    X_WC: np.ndarray  # (4, 4) camera pose in W, Drake camera axes
    depth: np.ndarray  # (H, W) metres, 0 / non-finite = invalid
    labels: np.ndarray  # (H, W) int category ids
    weight: float = 1.0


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
    best, _ = vote_multi(remap[ids], counts[prim], labs, ws)
    labels[prim] = best
    voted[prim] = True
    return labels, voted


def virtual_views(info: dict, scale: float, X_WC: np.ndarray, config: ImaginationConfig):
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
