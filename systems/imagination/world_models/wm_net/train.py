"""The training loop of the learned world model (issue 16, item 3): pure function of the samples,
the config and the seed; the loss is taken on HIDDEN cells only (cells the partial map did not
observe), class cross-entropy (goal classes up-weighted: they are rare and what the search needs)
plus an L1 height loss on hidden occupied cells (goal classes may be up-weighted, ``goal_weight``).  Each ensemble member draws its own mini-batches
(its own permutation of the samples) so the members differ by data order and initialisation.
"""

import dataclasses
import time

import numpy as np
import torch

from systems.imagination.world_models.wm_net import classes as C
from systems.imagination.world_models.wm_net.net import Ensemble, NetConfig


@dataclasses.dataclass(kw_only=True)
class TrainConfig:
    batch: int = 16  # samples per member and step
    lr: float = 2e-3  # Adam learning rate (cosine-decayed to 5 % over the budget)
    weight_decay: float = 1e-4  # AdamW weight decay
    goal_weight: float = 1.0  # cross-entropy weight of the goal classes (1 = plain CE, calibrated probabilities; 4.0 in the first run inflated P(goal) and P(occupied): ECE 0.11-0.15)
    height_weight: float = 0.5  # weight of the L1 height loss (hidden occupied cells, height / HEIGHT_SCALE)
    flip: bool = True  # augmentation: mirror the crop left-right (E-y -> -E-y) with probability 0.5
    max_steps: int = 100_000  # hard cap on optimiser steps (the time budget usually ends first)


def class_weights(cfg: TrainConfig) -> torch.Tensor:
    w = torch.ones(C.NUM_CLASSES)
    w[C.FIRST_GOAL:] = cfg.goal_weight
    return w


def hidden_loss(model: Ensemble, x, true_cls, true_h, hidden, cfg: TrainConfig, member: int | None = None):
    """Mean loss over hidden cells (x (B, C, H, W); true_cls / hidden (B, H, W))."""
    members = model.members if member is None else [model.members[member]]
    wts = class_weights(cfg)
    total = 0.0
    for m in members:
        logits, h = m(x)
        ce = torch.nn.functional.cross_entropy(logits, true_cls, weight=None, reduction="none")
        w = wts[true_cls] * hidden
        loss = (ce * w).sum() / w.sum().clamp_min(1.0)
        occ = hidden * (true_cls != C.FLOOR) * (true_cls != C.VOID)
        hl = ((h[:, 0] - true_h).abs() * occ).sum() / occ.sum().clamp_min(1.0)
        total = total + loss + cfg.height_weight * hl
    return total / len(members)


def tensors(samples, idx, rng: np.random.Generator | None, flip: bool):
    x = samples.inputs(idx)
    tc = samples.true_cls[idx].astype(np.int64)
    th = np.clip(samples.true_height[idx].astype(np.float32) / C.HEIGHT_SCALE, 0, 1.25)
    hid = (~samples.known[idx]).astype(np.float32)
    if flip and rng is not None:
        f = rng.random(len(idx)) < 0.5
        x[f], tc[f], th[f], hid[f] = x[f][:, :, ::-1], tc[f][:, ::-1], th[f][:, ::-1], hid[f][:, ::-1]
    return (torch.from_numpy(np.ascontiguousarray(x)), torch.from_numpy(np.ascontiguousarray(tc)),
            torch.from_numpy(np.ascontiguousarray(th)), torch.from_numpy(np.ascontiguousarray(hid)))


@torch.no_grad()
def evaluate_loss(model: Ensemble, samples, cfg: TrainConfig, batch: int = 64) -> float:
    was = model.training
    model.eval()
    tot, n = 0.0, 0
    for s in range(0, len(samples), batch):
        idx = np.arange(s, min(s + batch, len(samples)))
        x, tc, th, hid = tensors(samples, idx, None, False)
        tot += float(hidden_loss(model, x, tc, th, hid, cfg)) * len(idx)
        n += len(idx)
    model.train(was)
    return tot / max(n, 1)


def train(samples, net_cfg: NetConfig | None = None, cfg: TrainConfig | None = None, *, seed: int = 0,
          minutes: float = 10.0, progress=None, val_samples=None, val_every: int = 200,
          init: Ensemble | None = None) -> tuple:
    """Trains an Ensemble; returns (model in eval mode, history dict).

    Stops after ``minutes`` of wall time or ``cfg.max_steps`` steps (the budget is the only
    wall-time dependence: with ``max_steps`` binding the run is a deterministic function of
    the seed and the samples).  ``init``: an Ensemble to start from (fine-tuning).  ``progress(step, loss)`` is called every step."""
    net_cfg = NetConfig() if net_cfg is None else net_cfg
    cfg = TrainConfig() if cfg is None else cfg
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    model = Ensemble(net_cfg)
    if init is not None:  # fine-tune: start from these weights (same architecture)
        model.load_state_dict(init.state_dict())
    model.train()
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    n = len(samples)
    perms = [rng.permutation(n) for _ in range(net_cfg.members)]
    pos = [0] * net_cfg.members
    hist = {"step": [], "loss": [], "val_step": [], "val_loss": []}
    t0 = time.perf_counter()
    budget = 60.0 * minutes
    step = 0
    while step < cfg.max_steps:
        elapsed = time.perf_counter() - t0
        if elapsed >= budget:
            break
        for g in opt.param_groups:  # cosine decay over the time budget
            g["lr"] = cfg.lr * (0.05 + 0.95 * 0.5 * (1 + np.cos(np.pi * min(1.0, elapsed / budget))))
        opt.zero_grad()
        loss_sum = 0.0
        for k in range(net_cfg.members):
            if pos[k] + cfg.batch > n:
                perms[k], pos[k] = rng.permutation(n), 0
            idx = perms[k][pos[k]:pos[k] + min(cfg.batch, n)]
            pos[k] += len(idx)
            x, tc, th, hid = tensors(samples, idx, rng, cfg.flip)
            loss = hidden_loss(model, x, tc, th, hid, cfg, member=k)
            loss.backward()
            loss_sum += float(loss.detach())
        opt.step()
        step += 1
        hist["step"].append(step)
        hist["loss"].append(loss_sum / net_cfg.members)
        if progress is not None:
            progress(step, loss_sum / net_cfg.members)
        if val_samples is not None and len(val_samples) and step % val_every == 0:
            hist["val_step"].append(step)
            hist["val_loss"].append(evaluate_loss(model, val_samples, cfg))
    hist["steps"] = step
    hist["train_time_s"] = time.perf_counter() - t0
    model.eval()
    return model, hist
