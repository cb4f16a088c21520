#!/usr/bin/env python3
"""Micro- and end-to-end benchmarks of every stage; prints medians (never asserted in tests).

    .venv/bin/python scripts/bench.py [--only NAME[,NAME]] [--json out.json] [--repeat N]

Each stage module exposes a ``bench_*() -> list[dict]`` function returning rows
``{name, median_s, p90_s, target_s?, notes?}``; this script gathers them into one table.
Run it on an otherwise idle machine: the figures are wall-clock medians on one core.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import resource
import sys
import time
import traceback
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

import numpy as np  # noqa: E402

from evaluation.cli import ArgumentParser, fail  # noqa: E402


LAST_CPU = {}  # name -> CPU-time median of the last timeit call (robust on a loaded machine)


def timeit(fn, repeat: int = 20, warmup: int = 2, key: str = ""):
    """(wall median, wall p90); the CPU-time median is kept in LAST_CPU[key]."""
    for _ in range(warmup):
        fn()
    ts, cs = [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        ts.append(time.perf_counter() - t0)
        cs.append(time.process_time() - c0)
    LAST_CPU[key] = float(np.median(cs))
    return float(np.median(ts)), float(np.percentile(ts, 90))


def bench_value_map(repeat: int = 20) -> list[dict]:
    from systems.types import FREE, OccupancyMap
    from systems.decision.value_map import (ValueMapParams, bin_landmarks, make_candidates, observation_value_map,
                                            reachable_mask, traversable_mask)
    from systems.decision.waypoint_selector import SelectorParams, SelectorState, select_waypoint

    rng = np.random.default_rng(0)
    n = 800
    occ = OccupancyMap(origin=(-20.0, -20.0), resolution=0.05, cells=np.zeros((n, n), np.uint8),
                       explored=np.zeros((n, n), bool))
    occ.cells[250:550, 250:550] = FREE  # a 15 m x 15 m observed area
    params = ValueMapParams(max_candidates=500, candidate_radius=8.0)
    robot = np.array([0.0, 0.0])
    trav = traversable_mask(occ, 0.35)
    reach = reachable_mask(trav, occ, robot)
    frontier_xy = rng.uniform(-7, 7, (20, 2))
    cand = make_candidates(occ, reach, robot, frontier_xy, params)
    # Landmark cells as the navigator makes them (bin_landmarks: 0.25 m cells, lattice centres).
    lm_xy, lm_w, _ = bin_landmarks(rng.uniform(-7, 7, (2000, 2)), rng.integers(1, 4, 2000),
                                   np.array([0.0, 0.3, 0.6, 1.0]), params.landmark_cell)
    hist = rng.uniform(-3, 3, (200, 2))

    def vm_only():
        return observation_value_map(candidates=cand, robot_xy=robot, robot_yaw=0.0, frontier_xy=frontier_xy,
                                     frontier_size=np.full(20, 40), landmark_xy=lm_xy, landmark_w=lm_w,
                                     history_xy=hist, direction_hint=None, params=params)

    def full():
        vm = vm_only()
        select_waypoint(SelectorState(), candidates_xy=cand.xy, m_bar=vm.m_bar, m_fa=None, robot_xy=robot,
                        target_points_xy=None, reachable=reach, occ=occ, params=SelectorParams())

    def masks():
        t = traversable_mask(occ, 0.35)
        r = reachable_mask(t, occ, robot)
        make_candidates(occ, r, robot, frontier_xy, params)

    rows = []
    med, p90 = timeit(full, repeat, key="vm")
    rows.append(dict(name=f"value map + selection ({len(cand.xy)} candidates, {len(lm_xy)} landmark cells)",
                     median_s=med, p90_s=p90, target_s=0.010, cpu_median_s=LAST_CPU["vm"]))
    med, p90 = timeit(masks, repeat, key="masks")
    rows.append(dict(name="candidate generation (inflation + reachability on 800x800 grid)",
                     median_s=med, p90_s=p90, notes="per decision, 2 Hz", cpu_median_s=LAST_CPU["masks"]))
    return rows


def bench_favm(repeat: int = 20) -> list[dict]:
    from systems.decision.favm import FavmParams, FusedPrimitives, compute_favm

    rng = np.random.default_rng(1)
    # A realistic map: observed primitives on wall and furniture surfaces of a 20 m x 20 m area
    # (170k), a few hundred observed target points, and three imagined futures (30k: floor
    # patches, object surfaces, low-confidence fill) around an occluder 3 m ahead.
    def surface(n, lo, hi):
        return rng.uniform(lo, hi, (n, 3))
    obs = np.concatenate([surface(60_000, [-10, -10, 0], [10, -9.9, 2.5]), surface(60_000, [9.9, -10, 0], [10, 10, 2.5]),
                          surface(50_000, [-3, 2, 0], [3, 3, 0.9])])
    img = np.concatenate([surface(10_000, [2, -2, 0], [6, 2, 0.0]), surface(15_000, [3, -1, 0.05], [4, 1, 0.8]),
                          surface(5_000, [2, -3, -0.6], [7, 3, 1.0])])
    n_obs, n_img = len(obs), len(img)
    labels = np.r_[rng.integers(8, 31, n_obs), rng.integers(0, 33, n_img)]
    labels[:300] = 7
    obs[:300] = surface(300, [1, 2.5, 0], [1.4, 2.8, 0.3])
    prims = FusedPrimitives(means=np.concatenate([obs, img]), labels=labels,
                            confidences=rng.uniform(0, 1, n_obs + n_img),
                            source=np.r_[np.zeros(n_obs, int), np.ones(n_img, int)],
                            traj_id=np.r_[np.full(n_obs, -1), rng.integers(0, 3, n_img)])
    cand = rng.uniform(-6, 6, (500, 2))
    med, p90 = timeit(lambda: compute_favm(cand, (0, 0), prims, 7, None, FavmParams()), repeat, key="favm")
    return [dict(name="FAVM (500 candidates, 200k primitives of which 30k imagined)", median_s=med, p90_s=p90,
                 target_s=0.020, notes="bin_fraction 0.4", cpu_median_s=LAST_CPU["favm"])]


def bench_learned(repeats: int = 15) -> list[dict]:
    """The `learned` backend (issue 16): one trigger (N = 3 trajectories: the map prediction once,
    then 3 renders) on the cat_behind_sofa start view, the observed map from the mapper's own
    first frame, torch on one thread.
    Rows {name, median_s, p90_s, target_s, notes}; run on one core
    (the bench lives here: it needs the mapper, which the imagination stage may not import)."""
    from systems.imagination.world_models.learned import LearnedWorldModel
    reqs = learned_demo_requests()
    if not reqs:
        return [dict(name="learned", median_s=float("nan"), p90_s=float("nan"),
                     notes="the occluder sampler found no valid trajectory")]
    dut = LearnedWorldModel()
    for r in reqs:
        dut.imagine(r)
    ts, ts_pred, cpu, n = [], [], [], []
    for _ in range(repeats):
        dut._cache_key = None  # a fresh trigger: the prediction is recomputed
        t, c = time.perf_counter(), time.thread_time()
        dut.predict(reqs[0].observed_map)
        ts_pred.append(time.perf_counter() - t)
        for r in reqs:
            n.append(len(dut.imagine(r).gaussians))
        ts.append(time.perf_counter() - t)
        cpu.append(time.thread_time() - c)
    return [dict(name=f"learned imagine / trigger (N = {len(reqs)} trajectories, {reqs[0].X_WhatC.shape[0]} poses each)",
                 median_s=float(np.median(ts)), p90_s=float(np.percentile(ts, 90)), target_s=0.050,
                 notes=(f"thread CPU median {1e3 * np.median(cpu):.1f} ms; map prediction median "
                        f"{1e3 * np.median(ts_pred):.1f} ms (once per trigger); {int(np.median(n))} Gaussians per "
                        "future; issue 16: <= 50 ms per trigger on one core"))]


def learned_demo_requests(scenario: str = "cat_behind_sofa", width: int = 640, height: int = 480, seed: int = 0):
    """layout.demo_requests with the observed map the navigator would pass: the start frame
    integrated by the project's own mapper (systems/perception/mapping), cropped by
    observed_map.build_observed_map.  Needs open3d ray casting."""
    import dataclasses
    from systems.imagination.observed_map import build_observed_map
    from systems.imagination.world_models.layout import demo_requests as layout_requests
    from systems.perception.mapper_config import MapperConfig
    from systems.perception.mapping import empty_mapper_state, integrate_frame
    from systems.perception.occupancy import occupancy_map
    from systems.perception.voxel_map import gaussians_from_voxels
    from systems.types import RgbdFrame
    reqs = layout_requests(scenario, width, height, seed)
    if not reqs:
        return []
    r0 = reqs[0]
    frame = RgbdFrame(rgb=r0.rgb, depth=r0.depth, labels=r0.labels, K=r0.K, X_WC=r0.X_WC, timestamp=0.0,
                      source="replay")
    st = integrate_frame(empty_mapper_state(MapperConfig()), frame, MapperConfig())
    obs = build_observed_map(occupancy_map(st.grid), gaussians_from_voxels(st.voxels), r0.X_WC)
    return [dataclasses.replace(r, observed_map=obs) for r in reqs]


def enclosed_target_scenario(family: str = "apartment", seed: int = 8):
    """A generated scene whose target instances are boxed in by walls (0.25 m around the
    footprint): the target can never be seen or reached, so a navigator explores until
    max_steps. Used to time full-length episodes (an episode that succeeds early times less)."""
    import dataclasses as dc

    from scenes.generator import generate
    from scenes.scenario import Wall

    sc = generate(family, seed)
    walls = list(sc.walls)
    for o in sc.target_objects():
        r = 0.5 * float(np.hypot(o.size[0], o.size[1])) + 0.25
        (x0, y0), (x1, y1) = (o.center[0] - r, o.center[1] - r), (o.center[0] + r, o.center[1] + r)
        corners = [[x0, y0], [x1, y0], [x1, y1], [x0, y1]]
        walls += [Wall(start=corners[k], end=corners[(k + 1) % 4], height=2.5) for k in range(4)]
    return dc.replace(sc, name=f"{sc.name}_target_enclosed", walls=walls)


def bench_episode(steps: int = 500, repeats: int = 1) -> list[dict]:
    """Wall time of a full-length episode at 320x240 (issue 3: 500 steps in <= 60 s), on a scene
    whose target is enclosed (the navigator explores all 500 steps), no_imagination variant."""
    from evaluation.episode import EpisodeConfig, run_episode

    sc = enclosed_target_scenario()
    walls, cpus, results = [], [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        r = run_episode(sc, EpisodeConfig(variant="no_imagination", max_steps=steps, width=320, height=240))
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
        results.append(r)
    r = results[-1]
    return [dict(name=f"episode: {r['steps']} steps, 320x240, no_imagination ({sc.name})",
                 median_s=float(np.median(walls)), p90_s=float(np.percentile(walls, 90)), target_s=60.0,
                 cpu_median_s=float(np.median(cpus)), steps=r["steps"], outcome=r["outcome"],
                 path_m=round(float(r["path_length_m"]), 1), sim_s=float(r["sim_time_s"]),
                 notes="wall incl. diagram build; sensor 5 Hz, decisions 2 Hz")]


def bench_harness(episodes: int = 4, max_steps: int = 20) -> list[dict]:
    """The benchmark harness itself (issue 6): (a) its overhead over the sum of the episodes' own
    wall times and (b) the throughput of 2 workers vs 1, with a fresh process per episode (the
    default) and with reused workers (--episodes-per-worker), plus the peak RSS per worker.

    overhead = run wall / (sum of episode wall times / W) - 1: process start, imports, scenario
    generation, result handling. It is a fixed cost per episode (or per worker when reused), so
    with short episodes (the default 20 steps, ~2 s) it looks large; at the suites' 300-500 steps
    it is divided by 15-25. Run on an idle machine: a loaded one inflates both walls unevenly."""
    import tempfile

    from evaluation.runner import EpisodeSpec, run_specs

    specs = [EpisodeSpec(suite="bench", episode_id=f"apartment_{s:04d}", scenario=f"apartment:{s}",
                         variant="no_imagination", max_steps=max_steps) for s in range(episodes)]
    rows, walls = [], {}
    for per_worker, mode in ((1, "fresh process per episode"), (episodes, "reused workers")):
        for workers in (1, 2):
            with tempfile.TemporaryDirectory(prefix="bench_harness_") as d:
                t0, c0 = time.perf_counter(), time.process_time()
                res = run_specs(specs, Path(d), workers=workers, timeout_s=600.0, episodes_per_worker=per_worker)
                wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            ep_sum = float(sum(float(r.get("wall_time_s") or 0.0) for r in res))
            worker_sum = float(sum(float(r.get("worker_episode_s") or 0.0) for r in res))
            walls[(per_worker, workers)] = wall
            rows.append(dict(
                name=f"harness: {episodes} episodes x {max_steps} steps, W={workers}, {mode}", median_s=wall,
                p90_s=wall, episode_sum_s=round(ep_sum, 2), worker_episode_sum_s=round(worker_sum, 2),
                overhead_pct=round(100.0 * (wall / max(ep_sum / workers, 1e-9) - 1.0), 1),
                parent_cpu_s=round(cpu, 2), errors=sum(r.get("outcome") == "error" for r in res),
                peak_rss_mb_per_worker=round(max(float(r.get("worker_peak_rss_mb") or 0.0) for r in res), 1),
                notes="overhead vs sum of episode wall / W (target <= 5 % at full-length episodes)"))
        w1, w2 = walls[(per_worker, 1)], walls[(per_worker, 2)]
        rows.append(dict(name=f"harness throughput W=2 / W=1 ({mode})", ratio=round(w1 / w2, 3), target_ratio=1.7,
                         cpus=os.cpu_count(), notes="wall(W=1) / wall(W=2)"))
    return rows


# (module, function) pairs. Every entry must import: a registered bench that cannot be imported
# stops the run with an error before anything is timed (tests/test_bench_registry.py checks it).
STAGES = [
    ("bench_sim", "bench_simulation"),
    ("scenes.generator.benchmarks", "bench_generator"),
    ("bench_mapping", "bench_mapper"),
    ("systems.control.benchmarks", "bench_local_planner"),
    ("systems.control.collision_monitor", "bench_collision_monitor"),
    ("bench_sim", "bench_lidar"),
    ("systems.control.obstacle_layer", "bench_obstacle_layer"),
    ("systems.imagination.occluder_sampler", "bench_sampler"),
    ("systems.imagination.world_models.ply_io", "bench_ply"),
    ("systems.imagination.world_models.layout", "bench_layout"),
    (__name__, "bench_learned"),
    ("systems.imagination.benchmarks", "bench_imagination"),
    ("systems.imagination.world_models.remote", "bench_remote"),
    (__name__, "bench_value_map"),
    ("systems.decision.progress", "bench_progress_monitor"),
    (__name__, "bench_favm"),
    (__name__, "bench_episode"),
    (__name__, "bench_harness"),
    ("bench_navigator", "bench_full_decision"),
    ("bench_navigator", "bench_full_episode"),
]


class BenchRegistryError(RuntimeError):
    """A registered bench that cannot be imported (a moved or renamed module, a missing function)."""


def resolve_benches(entries) -> list:
    """The bench functions of (module, function) entries; raises BenchRegistryError naming every
    entry that does not import, with the underlying error."""
    fns, bad = [], []
    for mod_name, fn_name in entries:
        try:
            mod = sys.modules[__name__] if mod_name == __name__ else importlib.import_module(mod_name)
            fns.append(getattr(mod, fn_name))
        except (ImportError, AttributeError) as e:
            bad.append(f"{mod_name}.{fn_name}: {type(e).__name__}: {e}")
    if bad:
        raise BenchRegistryError("registered benches that cannot be imported:\n  " + "\n  ".join(bad))
    return fns


def main(argv=None) -> int:
    ap = ArgumentParser(prog="bench.py", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", default="", help="comma-separated substrings of function names to run")
    ap.add_argument("--json", default="", help="also write the rows to this JSON file")
    args = ap.parse_args(argv)
    only = [s for s in args.only.split(",") if s]
    selected = [(m, f) for m, f in STAGES if not only or any(s in f or s in m for s in only)]
    unmatched = [s for s in only if not any(s in f or s in m for m, f in STAGES)]
    if unmatched:  # before any bench runs or --json is written (evaluation/cli.py: one line, exit 2)
        return fail("bench.py", f"--only: {', '.join(map(repr, unmatched))} match(es) no benchmark "
                    f"(known: {', '.join(f for _, f in STAGES)})")
    try:
        benches = resolve_benches(selected)
    except BenchRegistryError as e:
        return fail("bench.py", e)
    rows = []
    for (mod_name, fn_name), fn in zip(selected, benches):
        t0 = time.perf_counter()
        try:
            out = fn()
        except Exception as e:  # noqa: BLE001 - one failing stage must not hide the others
            traceback.print_exc()
            rows.append(dict(name=f"{mod_name}.{fn_name}", error=repr(e)))
            continue
        for r in out:
            r.setdefault("stage", fn_name)
        rows.extend(out)
        print(f"# {fn_name}: {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"{'benchmark':72s} {'median':>10s} {'p90':>10s} {'target':>8s}  notes")
    for r in rows:
        if "error" in r:
            print(f"{r['name']:72s} {'ERROR':>10s}  {r['error']}")
            continue
        def fmt(x):
            return "" if x is None else (f"{x * 1e3:8.2f} ms" if x < 10 else f"{x:8.2f} s ")
        extra = {k: (round(v, 5) if isinstance(v, float) else v) for k, v in r.items()
                 if k not in ("name", "median_s", "p90_s", "target_s", "stage", "notes")}
        notes = r.get("notes", "") + ("  " + json.dumps(extra) if extra else "")
        print(f"{r['name'][:72]:72s} {fmt(r.get('median_s')):>10s} {fmt(r.get('p90_s')):>10s} "
              f"{fmt(r.get('target_s')):>8s}  {notes}")
    print(f"peak RSS of the benchmark process: {peak_mb:.0f} MB; cpus: {os.cpu_count()}")
    if args.json:
        Path(args.json).write_text(json.dumps(dict(rows=rows, peak_rss_mb=peak_mb), indent=1, default=float))
    return 1 if any("error" in r for r in rows) else 0


if __name__ == "__main__":
    sys.exit(main())
