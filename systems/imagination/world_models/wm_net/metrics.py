"""Offline metrics of map completion on hidden cells, and the two baselines (issue 16, item 4).

Every method gives, per sample (crop), P(occupied) and P(target category) for each cell; the
metrics count HIDDEN cells only (cells the partial map did not observe):

- occupancy IoU: predicted occupied (the method's binary prediction: argmax class an obstacle
  class for the learned model and the prior; imagined obstacle cells for layout) vs true occupied
  (wall, furniture or a goal object);
- target recall / precision: predicted target cells (P(target) ≥ ``target_threshold``, the learned
  backend's own a-priori threshold; layout: its hypothesis cells) vs the true cells of the scene's
  target category;
- target AUC: the probability that a hidden target cell scores above a hidden non-target cell
  (threshold-free; ties count one half; the probe's "percentile rank");
- ECE of P(occupied) (10 equal-width bins), for the methods that output probabilities.

Baselines:

- ``PriorBaseline``: per-class frequencies of hidden cells given the observed context — the
  observed class of the nearest observed cell and the distance to it (bins) — counted on
  training-range samples. It never sees room labels (the generator's room types are not in any
  input).
- ``layout_grid``: layout's hypothesis space (world_models/layout.py) applied on the same crops, in
  2D: the layout backend itself needs RGB-D frames, which these crops (cut from ground-truth
  rasters by 2D visibility) do not have, so its rules are emulated on the grid: floor continues up
  to ``max_support_distance`` (3 m) from observed floor; the primary occluder (the largest
  connected observed obstacle ≥ 0.3 m tall in the camera's forward cone) is extruded along the
  viewing rays by the mean of layout's thickness prior (0.65 m) with its observed class; a
  target-sized hypothesis (a disc of 0.25 m radius) is placed on the floor behind that back —
  ALWAYS (layout draws it with probability 0.8·rel(target, occluder) ≤ 0.8, so this is an upper
  bound of layout's recall). No wall extension. layout's confidences are not probabilities of
  a cell state, so it gets no ECE.
"""

import dataclasses
import math

import numpy as np
import scipy.ndimage

from systems.imagination.world_models.wm_net import classes as C

DIST_BINS = (0.15, 0.35, 0.75, 1.5, 3.0)  # m, distance-to-nearest-observed-cell bin edges of the prior


def hidden_mask(samples) -> np.ndarray:
    return ~samples.known


def true_occupied(samples) -> np.ndarray:
    lut = np.zeros(C.NUM_CLASSES, bool)
    lut[list(C.OCCUPIED_CLASSES)] = True
    return lut[samples.true_cls.astype(np.int64)]


def true_target(samples) -> np.ndarray:
    return samples.true_cls.astype(np.int64) == samples.target_class.astype(np.int64)[:, None, None]


@dataclasses.dataclass(kw_only=True)
class MethodOutput:
    occ_pred: np.ndarray  # (N, H, W) bool, binary occupancy prediction
    target_score: np.ndarray  # (N, H, W) float, P(target) (or a score)
    target_pred: np.ndarray  # (N, H, W) bool
    p_occ: np.ndarray | None = None  # (N, H, W) float P(occupied); None: the method has no probabilities


def learned_output(model, samples, batch: int = 32, target_threshold: float = 0.24) -> MethodOutput:
    import torch
    occ_lut = np.zeros(C.NUM_CLASSES, bool)
    occ_lut[list(C.OCCUPIED_CLASSES)] = True
    occ, score, p_occ = [], [], []
    for s in range(0, len(samples), batch):
        idx = np.arange(s, min(s + batch, len(samples)))
        pm, _, _ = model.predict(torch.from_numpy(samples.inputs(idx)))
        p = pm.numpy()
        occ.append(occ_lut[p.argmax(1)])
        p_occ.append(p[:, list(C.OCCUPIED_CLASSES)].sum(1))
        tc = samples.target_class[idx].astype(np.int64)
        score.append(p[np.arange(len(idx)), tc])
    score = np.concatenate(score)
    return MethodOutput(occ_pred=np.concatenate(occ), target_score=score, target_pred=score >= target_threshold,
                        p_occ=np.concatenate(p_occ))


def _context(samples):
    """(nearest observed class (N, H, W) int, distance bin (N, H, W) int)."""
    ctx_cls = np.zeros(samples.known.shape, np.int64)
    ctx_bin = np.zeros(samples.known.shape, np.int64)
    res = 0.1
    for k in range(len(samples)):
        kn = samples.known[k]
        if not kn.any():
            ctx_cls[k] = C.VOID
            ctx_bin[k] = len(DIST_BINS)
            continue
        d, (ii, jj) = scipy.ndimage.distance_transform_edt(~kn, return_indices=True)
        ctx_cls[k] = samples.obs_cls[k].astype(np.int64)[ii, jj]
        ctx_bin[k] = np.searchsorted(np.asarray(DIST_BINS) / res, d)
    return ctx_cls, ctx_bin


class PriorBaseline:
    """P(class | nearest observed class, distance bin), counted on hidden cells of training samples."""

    def __init__(self, train_samples, smoothing: float = 1.0):
        cc, cb = _context(train_samples)
        hid = hidden_mask(train_samples)
        nb = len(DIST_BINS) + 1
        ctx = (cc * nb + cb)[hid]
        y = train_samples.true_cls.astype(np.int64)[hid]
        table = np.full((C.NUM_CLASSES * nb, C.NUM_CLASSES), smoothing, np.float64)
        np.add.at(table, (ctx, y), 1.0)
        self.table = table / table.sum(1, keepdims=True)
        self.nb = nb
        self.n_cells = int(hid.sum())

    def probs(self, samples) -> np.ndarray:
        cc, cb = _context(samples)
        return self.table[cc * self.nb + cb]  # (N, H, W, K)

    def output(self, samples, target_threshold: float = 0.2) -> MethodOutput:
        p = self.probs(samples)
        occ_lut = np.zeros(C.NUM_CLASSES, bool)
        occ_lut[list(C.OCCUPIED_CLASSES)] = True
        tc = samples.target_class.astype(np.int64)
        score = np.take_along_axis(p, tc[:, None, None, None].repeat(p.shape[1], 1).repeat(p.shape[2], 2), 3)[..., 0]
        return MethodOutput(occ_pred=occ_lut[p.argmax(-1)], target_score=score, target_pred=score >= target_threshold,
                            p_occ=p[..., list(C.OCCUPIED_CLASSES)].sum(-1))


def layout_grid_output(samples, spec, hfov_deg: float = 69.0, thickness: float = 0.65, support: float = 3.0,
                       occluder_min_height: float = 0.3, hyp_radius: float = 0.25) -> MethodOutput:
    """layout's rules on the grid (module doc)."""
    from systems.imagination.observed_map import cell_centres_E
    N, H, W = samples.known.shape
    ctr = cell_centres_E(spec)
    rng_c = np.hypot(ctr[..., 0], ctr[..., 1])
    ang_c = np.arctan2(ctr[..., 1], ctr[..., 0])
    res = spec.resolution
    occ_pred = np.zeros((N, H, W), bool)
    tpred = np.zeros((N, H, W), bool)
    occ_lut = np.zeros(C.NUM_CLASSES, bool)
    occ_lut[list(C.OCCUPIED_CLASSES)] = True
    cone = np.abs(ang_c) <= math.radians(hfov_deg) / 2
    for k in range(N):
        kn = samples.known[k]
        oc = samples.obs_cls[k].astype(np.int64)
        hidden = ~kn
        obst = kn & occ_lut[oc] & (oc != C.WALL) & (samples.obs_height[k].astype(np.float32) >= occluder_min_height)
        lab, n = scipy.ndimage.label(obst & cone)
        if n == 0:
            continue
        sizes = np.bincount(lab.ravel(), minlength=n + 1)[1:]
        best = int(np.argmax(sizes)) + 1
        cells = lab == best
        occ_cls = int(np.bincount(oc[cells]).argmax())
        # Extrude: hidden cells whose viewing ray passes the occluder within `thickness` behind it.
        a_bins = np.round(ang_c / math.radians(0.5)).astype(np.int64)
        far = {}
        for a, r in zip(a_bins[cells], rng_c[cells]):
            far[a] = max(far.get(a, 0.0), r)
        if not far:
            continue
        keys = np.array(sorted(far))
        back = np.array([far[a] for a in keys])
        pos = np.searchsorted(keys, a_bins)
        posc = np.clip(pos, 0, len(keys) - 1)
        has = keys[posc] == a_bins
        extr = hidden & has & (rng_c > back[posc]) & (rng_c <= back[posc] + thickness)
        occ_pred[k] = extr
        # Hypothesis: a disc behind the back along the occluder's mean bearing.
        am = float(np.mean(ang_c[cells]))
        rb = float(np.max(rng_c[cells])) + thickness + hyp_radius
        cx, cy = rb * math.cos(am), rb * math.sin(am)
        disc = np.hypot(ctr[..., 0] - cx, ctr[..., 1] - cy) <= hyp_radius
        tpred[k] = disc & hidden
        del occ_cls
    # Floor continuation (within `support` of observed floor) predicts "not occupied": nothing to add.
    return MethodOutput(occ_pred=occ_pred, target_score=tpred.astype(np.float32), target_pred=tpred, p_occ=None)


def auc(score_pos: np.ndarray, score_neg: np.ndarray) -> float:
    """P(score_pos > score_neg) + ½ P(=) by ranks (Mann-Whitney)."""
    n1, n0 = len(score_pos), len(score_neg)
    if n1 == 0 or n0 == 0:
        return float("nan")
    allv = np.concatenate([score_pos, score_neg])
    ranks = scipy.stats.rankdata(allv)
    return float((ranks[:n1].sum() - n1 * (n1 + 1) / 2) / (n1 * n0))


def ece(p: np.ndarray, y: np.ndarray, bins: int = 10) -> float:
    p = np.asarray(p, np.float64).ravel()
    y = np.asarray(y, np.float64).ravel()
    if len(p) == 0:
        return float("nan")
    b = np.clip((p * bins).astype(np.int64), 0, bins - 1)
    cnt = np.bincount(b, minlength=bins)
    sp = np.bincount(b, p, bins)
    sy = np.bincount(b, y, bins)
    nz = cnt > 0
    return float(np.sum(np.abs(sp[nz] - sy[nz])) / len(p))


def metrics(samples, out: MethodOutput) -> dict:
    hid = hidden_mask(samples)
    occ_t = true_occupied(samples)[hid]
    occ_p = out.occ_pred[hid]
    inter = np.sum(occ_t & occ_p)
    union = np.sum(occ_t | occ_p)
    tt = true_target(samples)[hid]
    tp = out.target_pred[hid]
    sc = out.target_score[hid]
    res = {
        "hidden_cells": int(hid.sum()),
        "occupancy_iou": float(inter / union) if union else float("nan"),
        "target_cells": int(tt.sum()),
        "target_recall": float(np.sum(tt & tp) / tt.sum()) if tt.sum() else float("nan"),
        "target_precision": float(np.sum(tt & tp) / tp.sum()) if tp.sum() else float("nan"),
        "target_predicted_cells": int(tp.sum()),
        "target_auc": auc(sc[tt], sc[~tt]),
        "ece_occupancy": ece(out.p_occ[hid], occ_t) if out.p_occ is not None else float("nan"),
    }
    return res


import scipy.stats  # noqa: E402  (auc)


def choose_target_threshold(samples, out: MethodOutput, grid=None) -> tuple:
    """(threshold, F1) maximising the F1 of hidden target cells over ``grid`` — to be run on
    TRAINING-range validation samples only (the backend's ``target_min_probability``)."""
    grid = np.round(np.arange(0.02, 0.62, 0.02), 2) if grid is None else grid
    hid = hidden_mask(samples)
    tt = true_target(samples)[hid]
    sc = out.target_score[hid]
    best = (float(grid[0]), -1.0)
    for t in grid:
        tp = sc >= t
        n_tp = float(np.sum(tt & tp))
        f1 = 2 * n_tp / (tt.sum() + tp.sum()) if (tt.sum() + tp.sum()) else 0.0
        if f1 > best[1]:
            best = (float(t), float(f1))
    return best
