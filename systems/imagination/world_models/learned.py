"""`learned` world-model backend (issue 16): a small torch UNet ensemble that completes the
navigator's own top-down map around the robot, rendered along each trajectory τ into the
Gaussians of that future.  A LEARNED MAP COMPLETER, not a generative 3DGS model (FlashWorld): it
predicts a 2.5D map (class, height, confidence per 0.1 m cell) and "renders" it by 2D ray casting.

1. Input: ``request.observed_map`` (base.ObservedMap: the navigator's occupancy / free / unknown
   map and the categories and heights voted by its G_obs, in the egocentric frame E; built by
   systems/imagination/observed_map.py from the robot's own maps, never from a scenario), encoded
   by wm_net/classes.encode_input.  No observed map: WorldModelError (the pipeline rejects the
   future with that reason; AsyncImagination passes its occupancy input, so the navigator has it).
2. Prediction (wm_net/net.py): the ensemble's mean class distribution p̄, mean height, and spread
   (mean total-variation distance of the members from the mean).  Cell class = argmax p̄; cell
   confidence = p̄[class] · (1 − spread).  One prediction per observed map: the N requests of a
   trigger share it (cached on the map's bytes), so a trigger costs one forward pass.
3. Rendering along τ (trajectory-conditioned): every ``pose_stride``-th pose of τ (expressed in E
   via X_ŴE = X_WC⁻¹ X_WE: the camera height and gravity only) casts ``rays_per_deg`` 2D rays over
   the camera's horizontal FOV (from K) up to ``max_range``; a ray stops at a known occupied cell
   taller than the camera, at a predicted wall / void cell or a predicted obstacle taller than the
   camera.  Every HIDDEN (not known) cell a ray reaches becomes Gaussians of the future: predicted
   floor -> one floor primitive (z = 0, label floor); predicted obstacles -> a column from
   ``column_step`` up to the predicted height (≤ ``column_max_z``); hazard / void -> nothing.  The
   target named by the prompt (instruction parser) is imagined wherever p̄[target] ≥
   ``target_min_probability`` (confidence p̄[target] · (1 − spread)), whatever the argmax says.
   With ``include_observed`` the known occupied cells the rays hit are added too (kind
   "observed", their observed category and height), so the pipeline can check the scale.
4. Output: Gaussians in Ŵ at METRIC scale (``is_metric``: alignment checks, not rescales), source
   img, ``traj_id = request.traj_id``, opacity = confidence, labels the model's own
   (``own_labels``: semantic transfer keeps them where no view votes); ``info["kind"]`` names each
   primitive's origin (KIND_NAMES).

Invariant: no primitive in observed free space — imagined primitives lie only in cells the
observed map does not know; "observed" ones only in known occupied cells (tested).  Deterministic:
inference has no randomness (eval mode, no dropout); torch threads are set at construction.
Missing or corrupt weights: construction raises WorldModelError with one line (the registry turns
it into ValueError; scripts report it before any work).
"""

import dataclasses
import hashlib
import math
import time
from pathlib import Path

import numpy as np

from systems.gaussians import SOURCE_IMG, Gaussians, make_gaussians
from systems.imagination.observed_map import ObservedMapSpec
from systems.imagination.world_models.base import ImaginationRequest, ImaginedScene, WorldModelError

WHAT = "learned: UNet-ensemble map completer (trained on procedural homes/apartments), not a generative model"
DEFAULT_WEIGHTS = str(Path(__file__).resolve().parents[3] / "models" / "world_model" / "learned.pt")
KIND_NAMES = ("observed", "floor", "obstacle", "target")
KIND_OBSERVED, KIND_FLOOR, KIND_OBSTACLE, KIND_TARGET = range(4)


@dataclasses.dataclass(kw_only=True)
class LearnedConfig:
    weights: str = DEFAULT_WEIGHTS  # path of the ensemble's weights (scripts/train_world_model.py)
    threads: int = 1  # torch intra-op threads, set at construction (determinism, one core)
    crop: ObservedMapSpec = dataclasses.field(default_factory=ObservedMapSpec)  # the observed-map crop the pipeline builds (must match training)
    max_range: float = 5.0  # m, render ray length (the camera's depth range)
    camera_height: float = 0.45  # m, cells taller than this stop a render ray (models/go2 camera z)
    rays_per_deg: float = 0.75  # render rays per degree of the horizontal FOV (0.1 m apart at 7.6 m)
    ray_step: float = 0.07  # m, sampling step along a render ray (below the 0.1 m cell)
    pose_stride: int = 3  # every pose_stride-th pose of τ renders (the last always does)
    column_step: float = 0.1  # m, vertical spacing of an obstacle column's primitives
    column_max_z: float = 1.0  # m, obstacle columns stop here (higher parts are out of the value maps' bands)
    min_confidence: float = 0.05  # cells below this confidence are not imagined
    target_min_probability: float = 0.24  # p̄[target] from which a target primitive is imagined: F1-optimal on training-range validation seeds 19000-19019 (eval_world_model.py --choose-threshold)
    target_z: float = 0.2  # m, height of an imagined target primitive
    include_observed: bool = True  # add the known occupied cells the rays hit (kind "observed"): lets alignment check the scale
    observed_confidence: float = 0.9  # confidence of those primitives


def _hfov(K: np.ndarray, width: int) -> float:
    return 2.0 * math.atan(0.5 * width / float(K[0, 0]))


def _target_id(text: str) -> int | None:
    if not text or not text.strip():
        return None
    from systems.decision.instruction import InstructionError, parse_instruction
    try:
        return int(parse_instruction(None, text).target_id)
    except (InstructionError, KeyError, ValueError):
        return None


@dataclasses.dataclass(kw_only=True)
class Prediction:
    """The completed 2.5D map over the crop (H, W arrays)."""

    probs: np.ndarray  # (K, H, W) float32 mean class probabilities
    cls: np.ndarray  # int64 argmax class
    height: np.ndarray  # float32 m
    spread: np.ndarray  # float32 ensemble spread in [0, 1]
    confidence: np.ndarray  # float32 p̄[cls] · (1 − spread)


def render_cells(obs, pred: Prediction, poses_E: np.ndarray, hfov: float, cfg: LearnedConfig):
    """(reached hidden cells mask, hit known occupied cells mask) of the rays cast from the camera
    poses (P, 4, 4) in E over the horizontal FOV (module doc, step 3)."""
    from systems.imagination.world_models.wm_net import classes as C
    H, W = obs.known.shape
    res = obs.resolution
    known = np.asarray(obs.known, bool)
    known_block = known & (np.asarray(obs.occupied, bool) & (np.asarray(obs.height) > cfg.camera_height)
                           | (np.asarray(obs.category) == 30))
    pred_block = ~known & ((pred.cls == C.WALL) | (pred.cls == C.VOID)
                           | (_OCC_LUT[pred.cls] & (pred.height > cfg.camera_height)))
    block = (known_block | pred_block).ravel()
    n_rays = max(4, int(round(math.degrees(hfov) * cfg.rays_per_deg)))
    d = np.arange(1, int(cfg.max_range / cfg.ray_step) + 1) * cfg.ray_step
    reached = np.zeros(H * W, bool)
    f = poses_E[:, :2, 2]
    ok = np.hypot(f[:, 0], f[:, 1]) > 1e-6
    if ok.any():
        yaw = np.arctan2(f[ok, 1], f[ok, 0])
        ang = (yaw[:, None] + np.linspace(-hfov / 2, hfov / 2, n_rays)[None, :]).reshape(-1)  # (P·R,)
        x0 = np.repeat(poses_E[ok, 0, 3], n_rays)
        y0 = np.repeat(poses_E[ok, 1, 3], n_rays)
        fj = (x0 - obs.x_min)[:, None] / res + (np.cos(ang) / res)[:, None] * d[None, :]
        fi = (y0 - obs.y_min)[:, None] / res + (np.sin(ang) / res)[:, None] * d[None, :]
        inside = (fi >= 0) & (fi < H) & (fj >= 0) & (fj < W)
        flat = np.clip(fi.astype(np.int64), 0, H - 1) * W + np.clip(fj.astype(np.int64), 0, W - 1)
        b = block[flat] | ~inside
        vis = (np.cumsum(b, 1) - b) == 0
        vis &= inside
        reached[flat[vis]] = True
    reached = reached.reshape(H, W)
    return reached & ~known, reached & known & np.asarray(obs.occupied, bool)


def scene_gaussians(obs, pred: Prediction, hidden: np.ndarray, observed: np.ndarray, X_WhatE: np.ndarray,
                    target_id: int | None, cfg: LearnedConfig, traj_id: int):
    """(Gaussians in Ŵ, kind array) of the reached cells (module doc, steps 3-4)."""
    from systems.imagination.world_models.wm_net import classes as C
    H, W = obs.known.shape
    x = obs.x_min + (np.arange(W) + 0.5) * obs.resolution
    y = obs.y_min + (np.arange(H) + 0.5) * obs.resolution
    ctr = np.stack(np.broadcast_arrays(x[None, :], y[:, None]), axis=-1)  # (H, W, 2) E-xy of the cell centres
    pts, labs, conf, kinds = [], [], [], []
    conf_cell = pred.confidence
    cat_of = C.CLASS_TO_CATEGORY
    # Floor.
    fl = hidden & (pred.cls == C.FLOOR) & (conf_cell >= cfg.min_confidence)
    if fl.any():
        xy = ctr[fl]
        pts.append(np.column_stack([xy, np.zeros(len(xy))]))
        labs.append(np.full(len(xy), cat_of[C.FLOOR]))
        conf.append(conf_cell[fl])
        kinds.append(np.full(len(xy), KIND_FLOOR))
    # Obstacle columns.
    ob = hidden & _OCC_LUT[pred.cls] & (conf_cell >= cfg.min_confidence)
    if ob.any():
        xy = ctr[ob]
        top = np.clip(pred.height[ob], cfg.column_step, cfg.column_max_z)
        nz = np.maximum(1, np.floor(top / cfg.column_step + 1e-6).astype(np.int64))
        rep = np.repeat(np.arange(len(xy)), nz)
        z = (np.arange(len(rep)) - np.repeat(np.cumsum(nz) - nz, nz) + 1) * cfg.column_step
        pts.append(np.column_stack([xy[rep], z]))
        labs.append(cat_of[pred.cls[ob]][rep])
        conf.append(conf_cell[ob][rep])
        kinds.append(np.full(len(rep), KIND_OBSTACLE))
    # The target, wherever the model gives it enough probability.
    if target_id is not None:
        tc = int(C.class_of_category([target_id])[0])
        if tc >= C.FIRST_GOAL:
            pt = pred.probs[tc] * (1.0 - pred.spread)
            tg = hidden & (pred.probs[tc] >= cfg.target_min_probability) & (pt >= cfg.min_confidence)
            if tg.any():
                xy = ctr[tg]
                pts.append(np.column_stack([xy, np.full(len(xy), cfg.target_z)]))
                labs.append(np.full(len(xy), target_id))
                conf.append(pt[tg])
                kinds.append(np.full(len(xy), KIND_TARGET))
    # Observed obstacles the rays hit (their observed category and height).
    if cfg.include_observed and observed.any():
        xy = ctr[observed]
        z = np.clip(np.asarray(obs.height)[observed], cfg.column_step, cfg.column_max_z)
        pts.append(np.column_stack([xy, z]))
        labs.append(np.asarray(obs.category)[observed])
        conf.append(np.full(len(xy), cfg.observed_confidence))
        kinds.append(np.full(len(xy), KIND_OBSERVED))
    if not pts:
        return Gaussians(), np.zeros(0, np.int8)
    p_E = np.concatenate(pts)
    p_hat = p_E @ X_WhatE[:3, :3].T + X_WhatE[:3, 3]
    c = np.clip(np.concatenate(conf), 0, 1).astype(np.float32)
    lab = np.concatenate(labs).astype(np.int32)
    kind = np.concatenate(kinds).astype(np.int8)
    g = make_gaussians(p_hat, colors=_COLORS[np.clip(lab, 0, len(_COLORS) - 1)], radii=0.5 * math.sqrt(2) * obs.resolution,
                       opacities=c, labels=lab, confidences=c, source=SOURCE_IMG, traj_id=traj_id, validate=False)
    return g, kind


def _category_colors() -> np.ndarray:
    from scenes import categories
    out = np.full((64, 3), 0.5, np.float32)
    for c in categories.all_categories():
        if c.id < 64:
            out[c.id] = c.color
    return out


_COLORS = _category_colors()  # category id -> the category table's colour


def _occupied_lut() -> np.ndarray:
    from systems.imagination.world_models.wm_net import classes as C
    lut = np.zeros(C.NUM_CLASSES, bool)
    lut[list(C.OCCUPIED_CLASSES)] = True
    return lut


_OCC_LUT = _occupied_lut()  # class id -> an obstacle class (wall, furniture, goal classes)


class LearnedWorldModel:
    """The `learned` backend (module doc). Loads the weights at construction."""

    name = "learned"
    is_oracle = False
    is_metric = True

    def __init__(self, config: LearnedConfig | None = None):
        self.config = LearnedConfig() if config is None else config
        self.observed_map_spec = self.config.crop  # the pipeline builds request.observed_map with it
        try:
            import torch
        except ImportError as e:
            raise WorldModelError(f"learned world model needs torch: {e}") from None
        torch.set_num_threads(max(1, int(self.config.threads)))
        from systems.imagination.world_models.wm_net.net import WeightsError, load_weights
        try:
            self._model, self.meta = load_weights(self.config.weights)
        except WeightsError as e:
            raise WorldModelError(str(e)) from None
        crop = self.meta.get("crop")
        if isinstance(crop, dict) and any(crop.get(k) != getattr(self.config.crop, k)
                                          for k in ("resolution", "rows", "cols", "x_min") if k in crop):
            raise WorldModelError(f"learned world model weights {self.config.weights}: trained on crop {crop}, "
                                  f"configured {dataclasses.asdict(self.config.crop)}")
        self._cache_key = None
        self._cache = None

    # -- prediction -----------------------------------------------------------------------------
    def predict(self, obs) -> Prediction:
        """The completed map of an ObservedMap (cached on its content)."""
        import torch
        from systems.imagination.world_models.wm_net import classes as C
        h = hashlib.blake2b(digest_size=16)
        for a in (obs.known, obs.free, obs.occupied, obs.hazard, obs.category, obs.height):
            h.update(np.ascontiguousarray(a).tobytes())
        key = h.digest()
        if key == self._cache_key:
            return self._cache
        x = C.encode_input(obs.known, obs.free, obs.occupied, obs.hazard, C.class_of_category(obs.category),
                           obs.height)
        torch.set_num_threads(max(1, int(self.config.threads)))
        pm, h, spread = self._model.predict(torch.from_numpy(x[None]))
        probs = pm[0].numpy()
        cls = probs.argmax(0)
        sp = spread[0].numpy().astype(np.float32)
        conf = (np.take_along_axis(probs, cls[None], 0)[0] * (1.0 - sp)).astype(np.float32)
        pred = Prediction(probs=probs, cls=cls, height=h[0].numpy().astype(np.float32), spread=sp, confidence=conf)
        self._cache_key, self._cache = key, pred
        return pred

    # -- the protocol ---------------------------------------------------------------------------
    def imagine(self, request: ImaginationRequest) -> ImaginedScene:
        t0 = time.perf_counter()
        obs = request.observed_map
        if obs is None:
            raise WorldModelError("learned world model needs the request's observed_map (the navigator's own "
                                  "map: pass occupancy= to pipeline.imagine_futures)")
        problems = obs.problems() if hasattr(obs, "problems") else ["observed_map is not an ObservedMap"]
        if problems:  # (the rest of the request was validated by the pipeline)
            raise WorldModelError("bad observed map: " + "; ".join(problems[:3]))
        if obs.known.shape != (self.config.crop.rows, self.config.crop.cols) or \
                abs(obs.resolution - self.config.crop.resolution) > 1e-9:
            raise WorldModelError(f"observed map {obs.known.shape} at {obs.resolution} m does not match the "
                                  f"model's crop {self.config.crop.rows}x{self.config.crop.cols} at "
                                  f"{self.config.crop.resolution} m")
        pred = self.predict(obs)
        X_WhatE = np.linalg.inv(np.asarray(request.X_WC, float)) @ np.asarray(obs.X_WE, float)
        X_EWhat = np.linalg.inv(X_WhatE)
        poses = np.asarray(request.X_WhatC, float)
        stride = max(1, int(self.config.pose_stride))
        sel = sorted(set(range(0, len(poses), stride)) | {len(poses) - 1})
        poses_E = np.einsum("ij,njk->nik", X_EWhat, poses[sel])
        hfov = _hfov(np.asarray(request.K, float), request.depth.shape[1])
        hidden, observed = render_cells(obs, pred, poses_E, hfov, self.config)
        g, kind = scene_gaussians(obs, pred, hidden, observed, X_WhatE, _target_id(request.text_prompt),
                                  self.config, int(request.traj_id))
        counts = {KIND_NAMES[k]: int((kind == k).sum()) for k in range(len(KIND_NAMES))}
        return ImaginedScene(gaussians=g, backend=self.name, is_oracle=False, is_metric=True, own_labels=True,
                             wall_time_s=time.perf_counter() - t0, samples=len(self._model.members),
                             info={"what": WHAT, "kind": kind, "kind_names": list(KIND_NAMES),
                                   "hidden_cells_reached": int(hidden.sum()), **{f"n_{k}": v for k, v in counts.items()}})
