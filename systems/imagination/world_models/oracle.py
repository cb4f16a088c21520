"""Simulation-only oracle world models: the clearly labelled upper bound (DESIGN.md §8).

``OracleWorldModel`` ("oracle") ray-casts the TRUE scene (scenes/mesh.py) from every pose of the
requested trajectory, X_WC_k = X_WC · X_ŴC_k, at a reduced resolution (``view_width`` x
``view_height``, default 80 x 60 per virtual view), plus the current view's own visible surface
(``current_width`` x ``current_height``, default 160 x 120: the world model sees the current
image, so alignment has overlap).  Hits become Gaussians with the true colours and labels,
radius = the pixel footprint D / f, opacity 1, confidence 1; they are de-duplicated in a voxel
grid (``voxel``, 0.05 m), expressed in Ŵ (p_Ŵ = X_ŴW · p_W) and divided by an unknown scale s
drawn per request from the seed (log-uniform in [``scale_min``, ``scale_max``] = [0.3, 3]) so
that the imagination stage's scale alignment is exercised.  ``info["true_scale"]`` records s for
tests; the pipeline never reads it.  ``info["views"]`` hands the labelled virtual views to the
semantic transfer, in the backend's frame and scale like the Gaussians.

``NoisyOracleWorldModel`` ("noisy_oracle") corrupts the oracle with the paper's Appendix F
world-model failure modes, seeded and deterministic:

- hallucinated target blobs: with probability ``hallucination_rate`` per request,
  ``hallucination_count`` blobs labelled as the target, placed in space the current view does
  not observe (behind the observed surface or outside the image) within
  ``hallucination_radius`` of the trajectory's look-at point (the occluder);
- missed occluded evidence: primitives not visible from the current view are dropped with
  ``miss_rate``; whole hidden object instances with ``miss_instance_rate``;
- scale / depth drift: the points of virtual view k are pushed along their rays by a factor
  1 + ``depth_drift`` · k / (N − 1), and the virtual-view part is scaled by 1 + ``scale_bias``
  about the current camera (relative to the current view's surface, so the alignment cannot
  absorb it);
- label noise: a fraction ``label_noise`` of the primitives is relabelled to a confusable
  (``label_noise_mode = "confusable"``) or random object category.

Both are ``is_oracle = True`` and their names say "oracle": they are never a real world model.
"""

import dataclasses
import math
import re
import time
from pathlib import Path

import numpy as np

from scenes import categories
from scenes.mesh import LabelledMesh, SceneRaycaster, scenario_mesh
from systems.gaussians import SOURCE_IMG, Gaussians, concat_gaussians, select_gaussians
from systems.imagination.rendering import scaled_intrinsics
from systems.imagination.world_models.base import ImaginationRequest, ImaginedScene, WorldModelError
from systems.voxels import voxel_merge


@dataclasses.dataclass(kw_only=True)
class OracleConfig:
    view_width: int = 80  # px, width of each virtual view ray-cast along the trajectory
    view_height: int = 60  # px, its height (same field of view as the real camera: K is rescaled)
    current_width: int = 160  # px, the current view's own visible surface (the world model sees the current image)
    current_height: int = 120  # px
    include_current_view: bool = True  # add the current view's visible surface (overlap for the alignment)
    pose_stride: int = 1  # ray-cast every n-th trajectory pose
    min_depth: float = 0.1  # m, shorter hits are ignored
    max_depth: float = 6.0  # m, longer hits are ignored (the imagined neighbourhood)
    voxel: float = 0.05  # m, de-duplication voxel edge
    scale_min: float = 0.3  # unknown output scale s ~ log-uniform[scale_min, scale_max] per request
    scale_max: float = 3.0  # (positions and radii are divided by s)
    fixed_scale: float = 0.0  # > 0: use exactly this s (tests); 0: draw it from the seed
    confidence: float = 1.0  # confidence of every oracle primitive
    return_views: bool = True  # hand the labelled virtual views to the pipeline (info["views"])
    seed: int = 0  # mixed with the request seed


@dataclasses.dataclass(kw_only=True)
class NoisyOracleConfig:
    oracle: OracleConfig = dataclasses.field(default_factory=lambda: OracleConfig(return_views=False))  # the underlying oracle (clean GT virtual views off by default: they would undo the label noise)
    hallucination_rate: float = 0.5  # probability per request of hallucinated target blobs
    hallucination_count: int = 1  # blobs per hallucinating request
    hallucination_points: int = 80  # primitives per blob
    hallucination_size: list[float] = dataclasses.field(default_factory=lambda: [0.45, 0.30, 0.30])  # m, blob extent (l, w, h), standing on the floor
    hallucination_radius: float = 1.0  # m, blob centres within this of the trajectory's look-at point (the occluder); 2x if no free unobserved spot is found
    hallucination_category: str = ""  # "" = the target named in the request's text prompt, else a random goal category
    miss_rate: float = 0.3  # drop probability of a primitive not visible from the current view
    miss_instance_rate: float = 0.0  # drop probability of each object instance with primitives hidden from the current view
    depth_drift: float = 0.10  # multiplicative depth error reached at the trajectory's last pose (linear from 0)
    scale_bias: float = 0.05  # scale error of the virtual-view part relative to the current view's surface
    label_noise: float = 0.10  # fraction of primitives relabelled
    label_noise_mode: str = "confusable"  # "confusable" (similar category) | "random" (any object category)
    visibility_tolerance: float = 0.10  # m, a point within this of the current view's depth is visible


# Confusable categories (similar shape / context) for label noise; other ids fall back to random.
_CONFUSABLE = {
    "cat": ["backpack", "plant", "trash_can"], "sofa": ["bed", "chair"], "chair": ["sofa", "table"],
    "bed": ["sofa"], "plant": ["cat", "trash_can"], "table": ["desk", "counter"], "desk": ["table"],
    "tv_monitor": ["cabinet"], "toilet": ["sink", "trash_can"], "trash_can": ["plant", "backpack"],
    "backpack": ["cat", "chair"], "cabinet": ["shelf", "wardrobe"], "shelf": ["cabinet"],
}


@dataclasses.dataclass(kw_only=True)
class _Raw:
    """Ray-cast points in W before de-duplication."""

    g: Gaussians
    view_idx: np.ndarray  # (N,) virtual view index k, −1 = the current view, −2 = hallucinated
    instance: np.ndarray  # (N,) object instance, −1 = structure
    views: list  # (K_v, X_WC_k, depth, labels) per rendered virtual view, W and metres
    current: tuple  # (K_c, depth) of the current view render


def _as_raycaster(scene) -> SceneRaycaster:
    if isinstance(scene, SceneRaycaster):
        return scene
    if isinstance(scene, LabelledMesh):
        return SceneRaycaster(scene)
    if isinstance(scene, (str, Path)):
        from scenes.scenario import load_scenario
        scene = load_scenario(scene)
    return SceneRaycaster(scenario_mesh(scene))


def _check_request(request: ImaginationRequest) -> None:
    problems = request.problems()
    if problems:
        raise WorldModelError("bad request: " + "; ".join(problems))


def _visible_from(p_W: np.ndarray, K: np.ndarray, X_WC: np.ndarray, depth: np.ndarray, tol: float) -> np.ndarray:
    """Points that the camera (K, X_WC, rendered depth) sees: in the image and not behind the surface."""
    H, W = depth.shape
    X_CW = np.linalg.inv(X_WC)
    p = p_W @ X_CW[:3, :3].T + X_CW[:3, 3]
    z = p[:, 2]
    vis = np.zeros(len(p_W), bool)
    front = z > 1e-6
    u = np.full(len(z), -1.0)
    v = np.full(len(z), -1.0)
    u[front] = K[0, 0] * p[front, 0] / z[front] + K[0, 2]
    v[front] = K[1, 1] * p[front, 1] / z[front] + K[1, 2]
    inside = front & (u >= 0) & (u < W) & (v >= 0) & (v < H)
    i = np.nonzero(inside)[0]
    d = depth[v[i].astype(int), u[i].astype(int)]
    vis[i] = (d <= 0) | (z[i] <= d + tol)
    return vis


class OracleWorldModel:
    """Renders the true scene along the trajectory (simulation-only upper bound; module doc)."""

    name = "oracle"
    is_oracle = True
    backend = "oracle (simulation-only upper bound: ray-casts the true scene)"

    def __init__(self, scene, config: OracleConfig | None = None):
        """scene: a Scenario, a scenario file path, a LabelledMesh or a SceneRaycaster."""
        self.config = OracleConfig() if config is None else config
        c = self.config
        if c.view_width < 2 or c.view_height < 2 or c.current_width < 2 or c.current_height < 2:
            raise ValueError("oracle view sizes must be >= 2 px")
        if not (0 < c.scale_min <= c.scale_max) or c.fixed_scale < 0 or c.voxel <= 0:
            raise ValueError("oracle needs 0 < scale_min <= scale_max, fixed_scale >= 0, voxel > 0")
        self._caster = _as_raycaster(scene)

    # -- ray casting ---------------------------------------------------------------------------

    def _render_points(self, K, X_WC, w, h, view_index):
        c = self.config
        depth, labels, rgb, inst = self._caster.render(K, X_WC, w, h, c.min_depth, c.max_depth)
        ok = depth > 0
        ii, jj = np.nonzero(ok)
        d = depth[ii, jj].astype(np.float64)
        rays = np.stack([(jj + 0.5 - K[0, 2]) / K[0, 0], (ii + 0.5 - K[1, 2]) / K[1, 1], np.ones(len(d))], 1)
        p_W = (rays * d[:, None]) @ X_WC[:3, :3].T + X_WC[:3, 3]
        f = 0.5 * (K[0, 0] + K[1, 1])
        n = len(d)
        g = Gaussians(means=p_W, colors=rgb[ii, jj].astype(np.float32) / 255.0,
                      radii=(d / f).astype(np.float32), opacities=np.ones(n, np.float32),
                      labels=labels[ii, jj].astype(np.int32),
                      confidences=np.full(n, self.config.confidence, np.float32),
                      source=np.full(n, SOURCE_IMG, np.uint8), traj_id=np.zeros(n, np.int16))
        return g, np.full(n, view_index, np.int32), inst[ii, jj].astype(np.int32), depth, labels

    def _raw(self, request: ImaginationRequest) -> _Raw:
        c = self.config
        H, W = request.depth.shape
        X_WC = np.asarray(request.X_WC, float)
        poses_W = np.einsum("ij,njk->nik", X_WC, np.asarray(request.X_WhatC, float))
        Kv = scaled_intrinsics(request.K, W, H, c.view_width, c.view_height)
        Kc = scaled_intrinsics(request.K, W, H, c.current_width, c.current_height)
        parts, vidx, inst, views = [], [], [], []
        for k in range(0, len(poses_W), max(1, c.pose_stride)):
            g, vi, ins, depth, labels = self._render_points(Kv, poses_W[k], c.view_width, c.view_height, len(views))
            parts.append(g)
            vidx.append(vi)
            inst.append(ins)
            views.append((Kv, poses_W[k], depth, labels))
        g, vi, ins, depth_c, _ = self._render_points(Kc, X_WC, c.current_width, c.current_height, -1)
        if c.include_current_view:
            parts.append(g)
            vidx.append(vi)
            inst.append(ins)
        return _Raw(g=concat_gaussians(parts), view_idx=np.concatenate(vidx), instance=np.concatenate(inst),
                    views=views, current=(Kc, depth_c))

    # -- output --------------------------------------------------------------------------------

    def _scale(self, rng: np.random.Generator) -> float:
        c = self.config
        if c.fixed_scale > 0:
            return float(c.fixed_scale)
        return float(math.exp(rng.uniform(math.log(c.scale_min), math.log(c.scale_max))))

    def _finish(self, request, g_W: Gaussians, raw: _Raw, rng, t0, backend, info) -> ImaginedScene:
        c = self.config
        s = self._scale(rng)
        X_WhatW = np.linalg.inv(np.asarray(request.X_WC, float))
        g = dataclasses.replace(g_W)
        g.means = (g_W.means @ X_WhatW[:3, :3].T + X_WhatW[:3, 3]) / s
        g.radii = (g_W.radii / s).astype(np.float32)
        g.traj_id = np.full(len(g), request.traj_id, np.int16)
        g.source = np.full(len(g), SOURCE_IMG, np.uint8)
        info = dict(info)
        info.update(true_scale=s, num_virtual_views=len(raw.views), simulation_only=True,
                    note="oracle: true scene geometry and labels, divided by true_scale (tests only)")
        if c.return_views:
            vv = []
            for K, X_WCk, depth, labels in raw.views:
                X = X_WhatW @ X_WCk
                X[:3, 3] /= s
                vv.append({"K": K, "X_WhatC": X, "depth": depth / s, "labels": labels})
            info["views"] = vv
        return ImaginedScene(gaussians=g, backend=backend, is_oracle=True, wall_time_s=time.perf_counter() - t0,
                             samples=1, info=info)

    def _rng(self, request: ImaginationRequest) -> np.random.Generator:
        return np.random.default_rng([abs(int(request.seed)), abs(int(request.traj_id)), abs(int(self.config.seed)),
                                      0x0AC1E])

    def imagine(self, request: ImaginationRequest) -> ImaginedScene:
        t0 = time.perf_counter()
        _check_request(request)
        rng = self._rng(request)
        raw = self._raw(request)
        g, _, _, _ = voxel_merge(raw.g, self.config.voxel)
        g.radii = np.maximum(g.radii, np.float32(self.config.voxel / 2))
        return self._finish(request, g, raw, rng, t0, self.backend, {"num_raw_points": len(raw.g)})


class NoisyOracleWorldModel(OracleWorldModel):
    """The oracle with Appendix F failure modes injected (simulation only; module doc)."""

    name = "noisy_oracle"
    is_oracle = True
    backend = "noisy_oracle (simulation-only: true scene + injected world-model failure modes)"

    def __init__(self, scene, config: NoisyOracleConfig | None = None):
        self.noise = NoisyOracleConfig() if config is None else config
        if self.noise.label_noise_mode not in ("confusable", "random"):
            raise ValueError(f"label_noise_mode must be 'confusable' or 'random', got {self.noise.label_noise_mode!r}")
        super().__init__(scene, self.noise.oracle)

    def _target_id(self, request, rng) -> int:
        name = self.noise.hallucination_category
        if name:
            return categories.id_of(name)
        words = re.findall(r"[a-z_]+", request.text_prompt.lower())
        for n in (2, 1):
            for i in range(len(words) - n + 1):
                cat = categories.canonical_name(" ".join(words[i:i + n]))
                if cat is not None and categories.by_name(cat).goal:
                    return categories.id_of(cat)
        goals = categories.goal_names()
        return categories.id_of(goals[int(rng.integers(len(goals)))])

    @staticmethod
    def _look_at(poses_W: np.ndarray) -> np.ndarray:
        """Least-squares point closest to all optical axes of the trajectory (the orbit centre)."""
        A = np.zeros((3, 3))
        b = np.zeros(3)
        for X in poses_W:
            d = X[:3, 2] / np.linalg.norm(X[:3, 2])
            P = np.eye(3) - np.outer(d, d)
            A += P
            b += P @ X[:3, 3]
        if np.linalg.cond(A) > 1e6:
            return poses_W[-1][:3, 3] + 2.0 * poses_W[-1][:3, 2]
        return np.linalg.solve(A, b)

    def _hallucinate(self, request, raw: _Raw, rng, target: int):
        nz = self.noise
        X_WC = np.asarray(request.X_WC, float)
        poses_W = np.einsum("ij,njk->nik", X_WC, np.asarray(request.X_WhatC, float))
        centre = self._look_at(poses_W)
        Kc, depth_c = raw.current
        size = np.asarray(nz.hallucination_size, float)
        color = np.asarray(categories.by_id(target).color, np.float32)
        blobs, centres = [], []
        for _ in range(max(0, nz.hallucination_count)):
            for _try in range(80):  # the second half of the tries searches twice as far
                r = nz.hallucination_radius * (1 + (_try >= 40)) * math.sqrt(rng.uniform())
                a = rng.uniform(-math.pi, math.pi)
                c = np.array([centre[0] + r * math.cos(a), centre[1] + r * math.sin(a), size[2] / 2])
                yaw = rng.uniform(-math.pi, math.pi)
                local = rng.uniform(-0.5, 0.5, (nz.hallucination_points, 3)) * size
                R = np.array([[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]])
                pts = local @ R.T + c
                vis = _visible_from(pts, Kc, X_WC, depth_c, nz.visibility_tolerance)
                if vis.mean() <= 0.1 and self._on_free_floor(c[:2], size, yaw):
                    break  # unobserved space (behind the observed surface or out of view), on free floor
            else:
                continue
            n = len(pts)
            blobs.append(Gaussians(means=pts, colors=np.tile(color, (n, 1)),
                                   radii=np.full(n, 0.6 * float(size.min()) / 2, np.float32),
                                   opacities=np.ones(n, np.float32), labels=np.full(n, target, np.int32),
                                   confidences=np.full(n, self.config.confidence, np.float32),
                                   source=np.full(n, SOURCE_IMG, np.uint8), traj_id=np.zeros(n, np.int16)))
            centres.append(c)
        return blobs, centres

    def _on_free_floor(self, xy, size, yaw) -> bool:
        """Nothing but floor below 3 m at the blob's footprint (centre and corners): a hallucinated
        target stands in free space, not inside (or under) furniture and not outside the room."""
        c, s = math.cos(yaw), math.sin(yaw)
        corners = np.array([[0, 0], [1, 1], [1, -1], [-1, 1], [-1, -1]]) * size[:2] / 2
        pts = corners @ np.array([[c, s], [-s, c]]) + xy
        top = 3.0  # above every object (scenes have no ceiling); a ray from inside a solid would lie
        o = np.column_stack([pts, np.full(len(pts), top)])
        hits = self._caster.cast(o, np.tile([0.0, 0.0, -1.0], (len(pts), 1)))
        return bool(np.all(np.abs(hits.t_hit - top) < 0.03) and np.all(hits.category_id == categories.FLOOR))

    def _relabel(self, labels: np.ndarray, rng) -> tuple[np.ndarray, int]:
        """Relabels a fraction ``label_noise``: "confusable" swaps an object for a similar object
        (_CONFUSABLE, else any other object) and structure for other structure (wall <-> door,
        floor -> wall); "random" picks any other object category.  Unknown (0) stays."""
        nz = self.noise
        labels = labels.copy()
        pick = np.nonzero((rng.uniform(size=len(labels)) < nz.label_noise) & (labels != 0))[0]
        cats = categories.all_categories()
        objects = [c.id for c in cats if c.kind == "object"]
        structure = [c.id for c in cats if c.kind == "structure"]
        table = {}
        for cur in np.unique(labels[pick]):
            cur = int(cur)
            try:
                cat = categories.by_id(cur)
            except KeyError:
                cat = None
            if nz.label_noise_mode == "random" or cat is None:
                choices = [o for o in objects if o != cur]
            elif cat.kind == "object":
                choices = [categories.id_of(n) for n in _CONFUSABLE.get(cat.name, [])] or [o for o in objects if o != cur]
            elif cat.kind == "structure":
                choices = [x for x in structure if x != cur and x != categories.FLOOR]
            else:  # hazards look like floor
                choices = [categories.FLOOR]
            table[cur] = np.asarray(choices, np.int32)
        for cur, choices in table.items():
            i = pick[labels[pick] == cur]
            labels[i] = choices[rng.integers(len(choices), size=len(i))]
        return labels, len(pick)

    def imagine(self, request: ImaginationRequest) -> ImaginedScene:
        t0 = time.perf_counter()
        _check_request(request)
        nz = self.noise
        rng = self._rng(request)
        raw = self._raw(request)
        g = raw.g
        X_WC = np.asarray(request.X_WC, float)
        Kc, depth_c = raw.current
        # Scale / depth drift of the virtual-view points.
        virt = raw.view_idx >= 0
        n_views = max(1, len(raw.views))
        if np.any(virt) and (nz.depth_drift or nz.scale_bias):
            cams = np.stack([X[:3, 3] for _, X, _, _ in raw.views])
            k = raw.view_idx[virt]
            f = 1.0 + nz.depth_drift * k / max(1, n_views - 1)
            o = cams[k]
            p = o + f[:, None] * (g.means[virt] - o)
            c0 = X_WC[:3, 3]
            g.means[virt] = c0 + (1.0 + nz.scale_bias) * (p - c0)
        # Missed occluded evidence, decided per voxel (a dropped voxel loses all its points).
        vis = _visible_from(g.means, Kc, X_WC, depth_c, nz.visibility_tolerance)
        merged, _, _, inv = voxel_merge(g, self.config.voxel)
        hidden_vox = np.bincount(inv, (~vis).astype(float), len(merged)) == np.bincount(inv, None, len(merged))
        drop_vox = hidden_vox & (rng.uniform(size=len(merged)) < nz.miss_rate)
        n_missed_inst = 0
        if nz.miss_instance_rate > 0:
            hid_inst = np.unique(raw.instance[(~vis) & (raw.instance >= 0)])
            for ins in hid_inst:
                if rng.uniform() < nz.miss_instance_rate:
                    n_missed_inst += 1
                    drop_vox[np.unique(inv[(raw.instance == ins) & ~vis])] = True
        merged = select_gaussians(merged, ~drop_vox)
        merged.radii = np.maximum(merged.radii, np.float32(self.config.voxel / 2))
        # Label noise, then hallucinated target blobs.
        merged.labels, n_relabelled = self._relabel(merged.labels, rng)
        target = self._target_id(request, rng)
        blobs, centres = [], []
        if rng.uniform() < nz.hallucination_rate:
            blobs, centres = self._hallucinate(request, raw, rng, target)
        out = concat_gaussians([merged] + blobs)
        info = {"num_raw_points": len(g), "num_missed": int(drop_vox.sum()), "num_missed_instances": n_missed_inst,
                "num_relabelled": n_relabelled, "num_hallucinated_blobs": len(blobs),
                "hallucination_category": categories.by_id(target).name,
                "hallucination_xy_W": [float(x) for c in centres for x in c[:2]],
                "depth_drift": nz.depth_drift, "scale_bias": nz.scale_bias}
        return self._finish(request, out, raw, rng, t0, self.backend, info)
