"""Benchmarks of the imagination stage (scripts/bench.py gathers them; never asserted in tests)."""

import math
import time
from pathlib import Path

import numpy as np

import scenes
from models.go2.params import load_go2_params
from scenes.mesh import SceneRaycaster, scenario_mesh
from scenes.scenario import load_scenario
from systems.gaussians import Gaussians, concat_gaussians
from systems.imagination.config import ImaginationConfig
from systems.imagination.occluder_sampler import SamplerParams, sample_trajectories
from systems.imagination.pipeline import imagine_futures
from systems.imagination.rendering import depth_to_gaussians
from systems.imagination.world_models.oracle import OracleWorldModel
from systems.types import RgbdFrame


class _ReplayWorldModel:
    """Bench helper: replays the scenes another world model produced (so only the pipeline is timed)."""

    def __init__(self, inner):
        self.inner = inner
        self.name = f"replay of {inner.name}"
        self.is_oracle = inner.is_oracle
        self.cache = {}

    def imagine(self, request):
        if request.traj_id not in self.cache:
            self.cache[request.traj_id] = self.inner.imagine(request)
        return self.cache[request.traj_id]


def bench_imagination(repeats: int = 15, num_obs: int = 200_000) -> list[dict]:
    """Times alignment + semantic transfer + fusion of the three oracle futures of the builtin
    cat_behind_sofa start view (640x480 frame) into a ``num_obs``-primitive observed map.

    The backend is replayed from a cache (its own cost is a separate row). Rows {name, median_s,
    p90_s, notes}; run on one core (callers set OMP/BLAS threads).
    """
    sc = load_scenario(Path(scenes.__file__).with_name("builtin") / "cat_behind_sofa.yaml")
    cam = load_go2_params().camera
    W, H = cam.width, cam.height
    K = cam.intrinsics(W, H)
    yaw = math.radians(sc.start.yaw_deg)
    X_WB = np.eye(4)
    X_WB[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
    X_WB[:2, 3] = sc.start.xy
    X_WC = X_WB @ cam.X_BC()
    caster = SceneRaycaster(scenario_mesh(sc))
    depth, labels, rgb, _ = caster.render(K, X_WC, W, H, cam.depth_min, cam.depth_max)
    frame = RgbdFrame(rgb=rgb, depth=depth, labels=labels, K=K, X_WC=X_WC, timestamp=0.0, source="replay")
    sr = sample_trajectories(frame, X_WB, None, SamplerParams())
    trajs = sr.valid_trajectories
    g_frame = depth_to_gaussians(depth, K, X_WC, rgb=rgb, labels=labels, stride=2, voxel=0.05)
    rng = np.random.default_rng(0)
    n_fill = max(0, num_obs - len(g_frame))
    fill = Gaussians(means=np.column_stack([rng.uniform(-4, 12, n_fill), rng.uniform(-5, 11, n_fill),
                                            rng.uniform(0, 2, n_fill)]),
                     colors=rng.uniform(0, 1, (n_fill, 3)).astype(np.float32),
                     radii=np.full(n_fill, 0.025, np.float32), opacities=np.ones(n_fill, np.float32),
                     labels=rng.integers(0, 32, n_fill).astype(np.int32),
                     confidences=rng.uniform(0.3, 1, n_fill).astype(np.float32),
                     source=np.zeros(n_fill, np.uint8), traj_id=np.full(n_fill, -1, np.int16))
    g_obs = concat_gaussians([g_frame, fill])
    oracle = OracleWorldModel(caster)
    t0 = time.perf_counter()
    replay = _ReplayWorldModel(oracle)
    cfg = ImaginationConfig()
    res = imagine_futures(frame, trajs, replay, g_obs, cfg, seed=0)  # fills the cache
    t_backend = time.perf_counter() - t0
    n_img = [f.num_gaussians for f in res.futures]
    rows = []
    for mode in ("keep", "merge"):
        cfg = ImaginationConfig(observed_voxels=mode)
        ts, parts = [], {"align": [], "transfer": [], "fusion": []}
        for _ in range(repeats + 2):
            t = time.perf_counter()
            r = imagine_futures(frame, trajs, replay, g_obs, cfg, seed=0)
            ts.append(time.perf_counter() - t)
            for k in parts:
                parts[k].append(r.timings_ms[k] / 1e3)
        ts = ts[2:]
        rows.append(dict(
            name=f"imagine_futures align+transfer+fusion, {len(trajs)} oracle futures -> {len(g_obs) // 1000}k obs ({mode})",
            median_s=float(np.median(ts)), p90_s=float(np.percentile(ts, 90)), target_s=0.050,
            notes=(f"min {1e3 * min(ts):.1f} ms; futures {n_img} primitives, g_img {len(r.g_img)}, g_fuse {len(r.g_fuse)}; median align "
                   f"{1e3 * np.median(parts['align'][2:]):.1f} ms, transfer {1e3 * np.median(parts['transfer'][2:]):.1f} ms, "
                   f"fusion {1e3 * np.median(parts['fusion'][2:]):.1f} ms; backend replayed")))
    rows.append(dict(name=f"oracle backend, {len(trajs)} trajectories x 24 poses at 80x60 + current 160x120",
                     median_s=t_backend / max(1, len(trajs)), p90_s=t_backend / max(1, len(trajs)),
                     notes="per trajectory, one run (open3d ray casting); simulation-only upper bound"))
    return rows
