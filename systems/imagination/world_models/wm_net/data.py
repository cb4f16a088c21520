"""Training and evaluation samples for the learned world model, cut from procedural scenes the
way the robot would see them (issue 16, item 3).  TRAINING / OFFLINE EVALUATION ONLY: this is the
one part of the learned model that reads scenarios (the ground truth it learns from); the backend
(learned.py) never imports it.

1. ``scene_rasters``: the scene's top-down class map and height map at ``resolution`` (0.1 m):
   floor tiles -> floor, hazards, then every primitive's footprint by increasing top height
   (goal objects last so a target under a table top stays a target), height = top of the tallest.
2. ``random_walk``: poses along a plausible path from the scenario's start — a random walk with
   heading persistence over the navigable cells of the ground-truth grid (robot radius inflated).
3. ``visibility``: 2D ray casting from each pose (the camera's horizontal FOV, or 360° for an
   in-place turn, ``max_range``); walls and anything taller than the camera stop a ray (the cell
   itself is seen); lower objects are seen and let the ray pass.  The observed height of a cell
   is capped by the camera's vertical FOV at the distance it was seen from (a camera 1 m from a
   wall sees it up to ~1 m), as the robot's G_obs would be.
4. ``crop``: the egocentric crop (systems/imagination/observed_map's frame and ObservedMapSpec) of
   the observed channels and of the ground truth, by nearest sampling.

A sample = (observed arrays of the crop, true class / height of the crop, hidden mask); the loss
is taken on hidden cells only.
"""

import dataclasses
import math

import cv2
import numpy as np

from models.go2.params import load_go2_params
from scenes import categories
from scenes.geometry import floor_tiles, scene_primitives
from scenes.grid import build_nav_grid, make_spec, primitive_footprint_corners
from scenes.seeds import TRAINING, check_seeds
from systems.imagination.observed_map import ObservedMapSpec, cell_centres_E
from systems.imagination.world_models.wm_net import classes as C


@dataclasses.dataclass(kw_only=True)
class SampleConfig:
    resolution: float = 0.1  # m, raster and crop cell (= ObservedMapSpec.resolution)
    max_range: float = 5.0  # m, sensor range (models/go2 camera depth_max)
    hfov_deg: float = 69.0  # camera horizontal FOV (models/go2 camera)
    vfov_deg: float = 54.0  # camera vertical FOV (640 x 480 at 69° horizontal)
    camera_height: float = 0.45  # m (models/go2 camera mount)
    n_rays_per_deg: float = 2.0  # ray density of the 2D visibility cast
    spin_probability: float = 0.25  # a pose of the walk turns in place (360° view) with this probability
    walk_steps_max: int = 30  # a walk has 0..walk_steps_max steps (0 = the start view alone)
    step_m: float = 0.3  # m per walk step
    turn_sd_deg: float = 35.0  # heading change per step (normal, sd)
    walks_per_scene: int = 6  # samples per scene
    start_view: bool = True  # the first sample of a scene is the start view (no walk)


def camera_defaults() -> dict:
    cam = load_go2_params().camera
    vfov = 2 * math.degrees(math.atan(math.tan(math.radians(cam.hfov_deg) / 2) * cam.height / cam.width))
    return dict(max_range=float(cam.depth_max), hfov_deg=float(cam.hfov_deg), vfov_deg=float(vfov),
                camera_height=float(cam.z))


@dataclasses.dataclass(kw_only=True)
class SceneRasters:
    origin: tuple  # world xy of cell (0, 0)'s lower-left corner
    resolution: float
    cls: np.ndarray  # (rows, cols) int8 class id (classes.py)
    height: np.ndarray  # (rows, cols) float32 m, top of the tallest primitive (0 = floor / void)
    navigable: np.ndarray  # (rows, cols) bool, robot centre may be here (ground-truth grid)


def scene_rasters(sc, resolution: float = 0.1) -> SceneRasters:
    spec = make_spec(sc, resolution, margin=1.0)
    cls = np.full(spec.shape, C.VOID, np.int8)
    height = np.zeros(spec.shape, np.float32)

    def fill(corners):
        m = np.zeros(spec.shape, np.uint8)
        pts = (corners - np.asarray(spec.origin)) / resolution - 0.5
        cv2.fillConvexPoly(m, np.round(pts * 16).astype(np.int32).reshape(-1, 1, 2), 1, lineType=cv2.LINE_8, shift=4)
        return m.astype(bool)

    for x0, y0, x1, y1 in floor_tiles(sc):
        cls[fill(np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]]))] = C.FLOOR
    for h in sc.hazards:
        hx, hy = h.size[0] / 2, h.size[1] / 2
        cx, cy = h.center
        cls[fill(np.array([[cx - hx, cy - hy], [cx + hx, cy - hy], [cx + hx, cy + hy], [cx - hx, cy + hy]]))] = C.HAZARD
    prims = [p for p in scene_primitives(sc) if p.visual and p.category_id not in (categories.FLOOR, categories.PIT)]
    prims = [p for p in prims if p.z_range()[1] > 0.02]
    goal = C.class_of_category([p.category_id for p in prims]) >= C.FIRST_GOAL
    order = sorted(range(len(prims)), key=lambda k: (bool(goal[k]), prims[k].z_range()[1]))
    for k in order:
        p = prims[k]
        m = fill(primitive_footprint_corners(p))
        c = int(C.class_of_category([p.category_id])[0])
        top = float(p.z_range()[1])
        if c == C.HAZARD:
            cls[m & (cls != C.WALL)] = C.HAZARD
            continue
        cls[m] = c
        height[m] = np.maximum(height[m], top)
    nav = build_nav_grid(sc, resolution=resolution)
    navigable = np.zeros(spec.shape, bool)
    ns = nav.spec
    # Resample the nav grid (its own margin) onto this raster's cells.
    ctr = spec.cell_centers()
    r, c = ns.world_to_cell(ctr)
    ok = ns.in_bounds(r, c)
    navigable[ok] = nav.navigable[r[ok], c[ok]]
    return SceneRasters(origin=tuple(spec.origin), resolution=resolution, cls=cls, height=height, navigable=navigable)


def _cell(r: SceneRasters, xy):
    xy = np.asarray(xy, float)
    col = np.floor((xy[..., 0] - r.origin[0]) / r.resolution).astype(np.int64)
    row = np.floor((xy[..., 1] - r.origin[1]) / r.resolution).astype(np.int64)
    return row, col


def random_walk(r: SceneRasters, start_xy, start_yaw: float, steps: int, cfg: SampleConfig,
                rng: np.random.Generator) -> list:
    """[(x, y, yaw)] poses: a heading-persistent random walk over navigable cells (bounces off
    blocked cells by resampling the heading, at most 8 tries per step)."""
    x, y, yaw = float(start_xy[0]), float(start_xy[1]), float(start_yaw)
    poses = [(x, y, yaw)]
    for _ in range(int(steps)):
        for _try in range(8):
            yaw_n = yaw + math.radians(rng.normal(0.0, cfg.turn_sd_deg)) + (0.0 if _try == 0 else rng.uniform(-math.pi, math.pi))
            xn, yn = x + cfg.step_m * math.cos(yaw_n), y + cfg.step_m * math.sin(yaw_n)
            i, j = _cell(r, (xn, yn))
            if 0 <= i < r.navigable.shape[0] and 0 <= j < r.navigable.shape[1] and r.navigable[i, j]:
                x, y, yaw = xn, yn, yaw_n
                poses.append((x, y, yaw))
                break
    return poses


def visibility(r: SceneRasters, poses: list, spins: list, cfg: SampleConfig):
    """(seen bool map, observed-height cap map) over the scene raster for the poses (module doc)."""
    rows, cols = r.cls.shape
    seen = np.zeros((rows, cols), bool)
    hcap = np.zeros((rows, cols), np.float32)
    occl = (r.cls == C.WALL) | (r.height > cfg.camera_height)
    step = 0.5 * r.resolution
    d = np.arange(1, int(cfg.max_range / step) + 1) * step
    tan_v = math.tan(math.radians(cfg.vfov_deg) / 2)
    for (x, y, yaw), spin in zip(poses, spins):
        fov = 360.0 if spin else cfg.hfov_deg
        n = max(8, int(fov * cfg.n_rays_per_deg))
        ang = yaw + np.radians(np.linspace(-fov / 2, fov / 2, n, endpoint=not spin))
        px = x + np.cos(ang)[:, None] * d[None, :]
        py = y + np.sin(ang)[:, None] * d[None, :]
        i, j = _cell(r, np.stack([px, py], -1))
        inside = (i >= 0) & (i < rows) & (j >= 0) & (j < cols)
        ic, jc = np.clip(i, 0, rows - 1), np.clip(j, 0, cols - 1)
        blk = occl[ic, jc] | ~inside
        # A ray sees every cell up to and including its first blocking cell.
        before = np.cumsum(blk, axis=1) - blk
        vis = (before == 0) & inside
        cap = (cfg.camera_height + tan_v * d)[None, :].repeat(n, 0)
        seen[ic[vis], jc[vis]] = True
        np.maximum.at(hcap, (ic[vis], jc[vis]), cap[vis].astype(np.float32))
    # The robot's own cell and its neighbours (under the body): known floor.
    for x, y, _ in poses:
        i, j = _cell(r, (x, y))
        seen[max(i - 2, 0):i + 3, max(j - 2, 0):j + 3] = True
        hcap[max(i - 2, 0):i + 3, max(j - 2, 0):j + 3] = np.maximum(hcap[max(i - 2, 0):i + 3, max(j - 2, 0):j + 3], cfg.camera_height)
    return seen, hcap


def crop_indices(r: SceneRasters, pose, spec: ObservedMapSpec):
    """(row, col, inside) of the scene raster cell under each crop cell (nearest sampling)."""
    x, y, yaw = pose
    c, s = math.cos(yaw), math.sin(yaw)
    e = cell_centres_E(spec)
    xy = np.stack([x + c * e[..., 0] - s * e[..., 1], y + s * e[..., 0] + c * e[..., 1]], -1)
    i, j = _cell(r, xy)
    inside = (i >= 0) & (i < r.cls.shape[0]) & (j >= 0) & (j < r.cls.shape[1])
    return np.clip(i, 0, r.cls.shape[0] - 1), np.clip(j, 0, r.cls.shape[1] - 1), inside


@dataclasses.dataclass(kw_only=True)
class Samples:
    """A batch of crops (N, H, W) each; uint8 / int8 / float16 to keep thousands in memory."""

    known: np.ndarray  # bool
    obs_cls: np.ndarray  # int8, observed class (VOID where not known or floor)
    obs_height: np.ndarray  # float16 m (observed, capped by the vertical FOV)
    true_cls: np.ndarray  # int8
    true_height: np.ndarray  # float16 m
    target_class: np.ndarray  # (N,) int8 class id of the scene's target category
    scene_seed: np.ndarray  # (N,) int64 generator seed
    family: list  # (N,) family names

    def __len__(self):
        return len(self.known)

    def inputs(self, idx=None) -> np.ndarray:
        """(n, C, H, W) float32 network inputs (classes.encode_input)."""
        idx = np.arange(len(self)) if idx is None else np.asarray(idx)
        out = []
        for k in idx:
            kn = self.known[k]
            oc = self.obs_cls[k].astype(np.int64)
            out.append(C.encode_input(kn, kn & (oc == C.FLOOR), kn & np.isin(oc, C.OCCUPIED_CLASSES),
                                      kn & (oc == C.HAZARD), oc, self.obs_height[k].astype(np.float32)))
        return np.stack(out) if out else np.zeros((0, C.NUM_INPUT_CHANNELS) + self.known.shape[1:], np.float32)

    @staticmethod
    def concat(parts: list) -> "Samples":
        parts = [p for p in parts if len(p)]
        if not parts:
            return empty_samples()
        return Samples(**{f.name: (sum((getattr(p, f.name) for p in parts), []) if f.name == "family"
                                   else np.concatenate([getattr(p, f.name) for p in parts]))
                          for f in dataclasses.fields(Samples)})


def empty_samples(spec: ObservedMapSpec | None = None) -> Samples:
    spec = ObservedMapSpec() if spec is None else spec
    z = (0, spec.rows, spec.cols)
    return Samples(known=np.zeros(z, bool), obs_cls=np.zeros(z, np.int8), obs_height=np.zeros(z, np.float16),
                   true_cls=np.zeros(z, np.int8), true_height=np.zeros(z, np.float16),
                   target_class=np.zeros(0, np.int8), scene_seed=np.zeros(0, np.int64), family=[])


def scene_samples(sc, seed: int, family: str, cfg: SampleConfig, spec: ObservedMapSpec,
                  rng: np.random.Generator) -> Samples:
    """The samples of one scenario: the start view (if ``cfg.start_view``) and random walks."""
    r = scene_rasters(sc, cfg.resolution)
    yaw0 = math.radians(sc.start.yaw_deg)
    out = []
    for w in range(cfg.walks_per_scene):
        steps = 0 if (w == 0 and cfg.start_view) else int(rng.integers(1, cfg.walk_steps_max + 1))
        poses = random_walk(r, sc.start.xy, yaw0, steps, cfg, rng)
        spins = [bool(rng.random() < cfg.spin_probability) for _ in poses]
        if w == 0 and cfg.start_view:
            spins = [False]
        seen, hcap = visibility(r, poses, spins, cfg)
        i, j, inside = crop_indices(r, poses[-1], spec)
        known = seen[i, j] & inside
        tc = np.where(inside, r.cls[i, j], C.VOID).astype(np.int8)
        th = np.where(inside, r.height[i, j], 0.0).astype(np.float32)
        oc = np.where(known, tc, C.VOID).astype(np.int8)
        oh = np.where(known, np.minimum(th, hcap[i, j]), 0.0)
        out.append((known, oc, oh, tc, th))
    k = np.stack([o[0] for o in out])
    tgt = int(C.class_of_category([categories.by_name(sc.target).id])[0])
    n = len(out)
    return Samples(known=k, obs_cls=np.stack([o[1] for o in out]), obs_height=np.stack([o[2] for o in out]).astype(np.float16),
                   true_cls=np.stack([o[3] for o in out]), true_height=np.stack([o[4] for o in out]).astype(np.float16),
                   target_class=np.full(n, tgt, np.int8), scene_seed=np.full(n, seed, np.int64), family=[family] * n)


def make_samples(families, seeds, cfg: SampleConfig | None = None, spec: ObservedMapSpec | None = None, *,
                 purpose: str = "training", sample_seed: int = 0, progress=None) -> Samples:
    """Samples of every (family, seed); seeds are checked against ``purpose``'s range
    (scenes/seeds.py): training data can only come from the training range. Scenes whose
    generation fails are skipped (counted in ``progress`` if given)."""
    from scenes.generator import GenerationError, generate
    cfg = SampleConfig() if cfg is None else cfg
    spec = ObservedMapSpec() if spec is None else spec
    seeds = [int(s) for s in seeds]
    check_seeds(seeds, purpose)
    parts = []
    for fam in families:
        for s in seeds:
            try:
                sc = generate(fam, s)
            except GenerationError:
                continue
            rng = np.random.default_rng(np.random.SeedSequence([sample_seed, s, sum(map(ord, fam))]))
            parts.append(scene_samples(sc, s, fam, cfg, spec, rng))
            if progress is not None:
                progress(1)
    return Samples.concat(parts)


def save_samples(path, key: str, train: Samples, val: Samples) -> None:
    """Both sample sets in one .npz (no pickle), tagged with ``key`` (the generating arguments)."""
    arrays = {"key": np.array(key)}
    for tag, s in (("train", train), ("val", val)):
        for f in dataclasses.fields(Samples):
            v = getattr(s, f.name)
            arrays[f"{tag}.{f.name}"] = np.array(v) if f.name == "family" else v
    np.savez_compressed(path, **arrays)


def load_samples(path, key: str):
    """(train, val) from save_samples' file if it exists with the same ``key``, else None."""
    import os
    if not os.path.isfile(path):
        return None
    with np.load(path, allow_pickle=False) as z:
        if str(z["key"]) != key:
            return None
        out = []
        for tag in ("train", "val"):
            kw = {f.name: z[f"{tag}.{f.name}"] for f in dataclasses.fields(Samples)}
            kw["family"] = [str(x) for x in kw["family"]]
            out.append(Samples(**kw))
    return tuple(out)


assert TRAINING.start == 10000  # the model card records this range
