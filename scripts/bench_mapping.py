"""Mapper benchmark: ``bench_mapper() -> list[dict]`` (rows {name, median_s, p90_s, notes}).

Frames are 640x480 ray-cast renders of scenes/builtin/cat_behind_sofa.yaml along a short path;
the map is pre-filled with 200k distinct voxels before timing. Run on one core:
``OMP_NUM_THREADS=1 python scripts/bench_mapping.py``.
"""

from __future__ import annotations

import dataclasses
import math
import os
import sys
import time
from pathlib import Path

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402

from systems.perception.frontiers import extract_frontiers  # noqa: E402
from systems.perception.mapper_config import MapperConfig, resolve_target_id  # noqa: E402
from systems.perception.mapping import MapperState, empty_mapper_state, integrate_frame  # noqa: E402
from systems.perception.observation import FrameObservation  # noqa: E402
from systems.perception.occupancy import occupancy_map  # noqa: E402
from systems.perception.voxel_map import gaussians_from_voxels, integrate_points  # noqa: E402
from systems.types import RgbdFrame  # noqa: E402
from systems.voxels import voxel_keys  # noqa: E402

SCENE = Path(__file__).resolve().parent.parent / "scenes" / "builtin" / "cat_behind_sofa.yaml"


def _pose(x, y, yaw, X_BC):
    X = np.eye(4)
    c, s = math.cos(yaw), math.sin(yaw)
    X[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    X[:2, 3] = [x, y]
    return X @ X_BC


def render_frames(n: int = 12, width: int = 640, height: int = 480) -> list[RgbdFrame]:
    from scenes.mesh import SceneRaycaster, scenario_mesh
    from scenes.scenario import load_scenario
    from models.go2.params import Go2Params

    sc = load_scenario(SCENE)
    rc = SceneRaycaster(scenario_mesh(sc))
    cam = Go2Params().camera
    K = cam.intrinsics(width, height)
    frames = []
    for i in range(n):
        a = i / max(1, n - 1)
        x, y, yaw = 1.0 + 3.5 * a, 1.0 + 0.6 * math.sin(3 * a), 0.5 - 1.2 * a
        X_WC = _pose(x, y, yaw, cam.X_BC())
        depth, labels, rgb, _ = rc.render(K, X_WC, width, height, cam.depth_min, cam.depth_max)
        frames.append(RgbdFrame(rgb=rgb, depth=depth, labels=labels, K=K, X_WC=X_WC, timestamp=0.0, source="sim_raycast"))
    return frames


def prefilled_state(config: MapperConfig, n_voxels: int = 200_000, seed: int = 0) -> MapperState:
    """A state whose voxel map holds ``n_voxels`` distinct voxels spread over a 30 x 30 x 2.5 m box."""
    rng = np.random.default_rng(seed)
    vs = config.voxel_size
    pts = np.empty((0, 3))
    while len(pts) < n_voxels:
        cand = rng.uniform([-12, -12, 0], [18, 18, 2.5], size=(int(n_voxels * 1.2), 3))
        pts = np.concatenate([pts, cand])
        _, first = np.unique(voxel_keys(pts, vs), return_index=True)
        pts = pts[np.sort(first)]
    pts = pts[:n_voxels]
    n = len(pts)
    obs = FrameObservation(points=pts, depth=np.full(n, 2.0), colors=np.full((n, 3), 0.5, np.float32),
                             labels=rng.integers(0, 32, n).astype(np.int32), label_conf=np.ones(n, np.float32),
                             height=pts[:, 2], klass=np.zeros(n, np.int8), p_WC=np.array([1.0, 1.0, 0.45]),
                             camera_height=0.45, plane=(0, 0, 0, 1.0, 1.0), floor_fit_ok=True,
                             footprint=np.full(n, 0.01), grid_class=np.zeros((0, 0), np.int8),
                             grid_xy=np.zeros((0, 0, 2)), grid_height=np.zeros((0, 0), np.float32), grid_up=np.zeros((0, 0), bool), column_dir=np.zeros((0, 2)), max_range=5.0, pixel_pitch=0.01, noreturn_floor_xy=np.zeros((0, 2)))
    state = empty_mapper_state(config)
    return dataclasses.replace(state, voxels=integrate_points(state.voxels, obs, -10.0, config))


class _Timer:
    """Collects wall-clock (perf_counter) and this thread's CPU time (thread_time) per sample.

    On a shared machine the CPU time is the better estimate of the time on a dedicated core."""

    def __init__(self):
        self.wall, self.cpu = [], []

    def __enter__(self):
        self._w, self._c = time.perf_counter(), time.thread_time()
        return self

    def __exit__(self, *exc):
        self.wall.append(time.perf_counter() - self._w)
        self.cpu.append(time.thread_time() - self._c)

    def row(self, name: str, notes: str) -> dict:
        w, c = np.asarray(self.wall), np.asarray(self.cpu)
        return {"name": name, "median_s": float(np.median(w)), "p90_s": float(np.percentile(w, 90)),
                "notes": f"{notes}; thread CPU median {1e3 * np.median(c):.2f} ms / p90 {1e3 * np.percentile(c, 90):.2f} ms"
                         f"; n={len(w)}"}


def _time_integrate(frames, config, state, repeats, target_id=0, segmenter=None):
    timer = _Timer()
    ts = 0.0
    for _ in range(repeats):
        for f in frames:
            ts += 0.2
            f = dataclasses.replace(f, timestamp=ts)
            with timer:
                state = integrate_frame(state, f, config, segmenter=segmenter, target_id=target_id)
    return timer, state


def bench_mapper(repeats: int = 3, n_frames: int = 12) -> list[dict]:
    rows = []
    frames = render_frames(n_frames)
    target = resolve_target_id("cat")
    for stride in (4, 2):
        cfg = MapperConfig(pixel_stride=stride)
        st0 = prefilled_state(cfg)
        timer, st = _time_integrate(frames, cfg, st0, repeats, target)
        rows.append(timer.row(f"mapper.integrate_frame 640x480 stride={stride}",
                              f"GT segmentation, map 200k -> {len(st.voxels)} primitives, "
                              f"~{st.stats.last_points} points/frame, 40x40 m grid"))
    # At the memory bound: eviction active (hysteresis: one eviction every few frames).
    cfg = MapperConfig(pixel_stride=4, max_primitives=200_000)
    timer, st = _time_integrate(frames, cfg, prefilled_state(cfg, 200_000), repeats, target)
    rows.append(timer.row("mapper.integrate_frame at max_primitives=200k (eviction)",
                          f"stride 4; evicted {st.stats.evicted_total} in total (to 90% of the bound when over it)"))
    # Outputs.
    cfg = MapperConfig(pixel_stride=4)
    _, st = _time_integrate(frames, cfg, prefilled_state(cfg), 1, target)
    occ = occupancy_map(st.grid)
    timer = _Timer()
    for _ in range(20):
        with timer:
            fr = extract_frontiers(occ, cfg.frontier_min_cells, st.grid.bbox)
    rows.append(timer.row("mapper.extract_frontiers", f"800x800 grid, explored bbox {st.grid.bbox}, {len(fr)} "
                                                      f"frontiers (frontiers port, once per map change)"))
    timer = _Timer()
    for _ in range(20):
        with timer:
            gaussians_from_voxels(st.voxels)
    rows.append(timer.row("mapper.gaussians_from_voxels", f"{len(st.voxels)} primitives (gaussians_obs port, "
                                                          f"once per map change)"))
    rows.append(_bench_system(frames, repeats))
    rows.append(_bench_noisy_segmenter(frames))
    return rows


def _bench_system(frames, repeats) -> dict:
    from pydrake.common.value import AbstractValue
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder, LeafSystem

    from systems.perception.mapper_system import AddMapper

    class FramePlayer(LeafSystem):
        def __init__(self, frames, period):
            super().__init__()
            self._frames, self._period = frames, period
            self.DeclareAbstractOutputPort("rgbd", lambda: AbstractValue.Make(RgbdFrame()), self._calc,
                                           prerequisites_of_calc={self.time_ticket()})

        def _calc(self, context, output):
            k = int(round(context.get_time() / self._period))
            output.set_value(dataclasses.replace(self._frames[k % len(self._frames)], timestamp=k * self._period))

    cfg = MapperConfig(pixel_stride=4, target_category="cat")
    builder = DiagramBuilder()
    player = builder.AddSystem(FramePlayer(frames, cfg.update_period_s))
    mapper = AddMapper(builder, cfg, rgbd_port=player.get_output_port(0))
    diagram = builder.Build()
    sim = Simulator(diagram)
    ctx = mapper.GetMyMutableContextFromRoot(sim.get_mutable_context())
    ctx.get_mutable_abstract_state(0).set_value(prefilled_state(cfg))
    sim.Initialize()
    timer = _Timer()
    t = 0.0
    for _ in range(repeats * len(frames)):
        t += cfg.update_period_s
        with timer:
            sim.AdvanceTo(t)
    return timer.row("Mapper LeafSystem step (Simulator.AdvanceTo one period)",
                     "stride 4, map 200k, target cat; includes Drake's abstract-state copies (shared "
                     "read-only arrays); no output port evaluated")


def _bench_noisy_segmenter(frames) -> dict:
    from systems.perception.segmentation import NoisySegmenter

    seg = NoisySegmenter(seed=1)
    timer = _Timer()
    for k, f in enumerate(frames * 2):
        f = dataclasses.replace(f, timestamp=0.2 * k)
        with timer:
            seg.segment(f)
    return timer.row("NoisySegmenter.segment 640x480",
                     "full resolution, per-component misses / confusions + spurious blobs (not in the mapper rows)")


def main() -> None:
    rows = bench_mapper()
    w = max(len(r["name"]) for r in rows)
    print(f"{'name':<{w}}  {'median_ms':>9}  {'p90_ms':>7}  notes")
    for r in rows:
        print(f"{r['name']:<{w}}  {1e3 * r['median_s']:9.2f}  {1e3 * r['p90_s']:7.2f}  {r['notes']}")


if __name__ == "__main__":
    main()
