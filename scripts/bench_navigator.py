"""Benchmarks of the full navigator (issue 5), imported by scripts/bench.py.

- ``bench_full_decision``: wall time of one decision step of `full` with the `layout` backend
  and `measured` latency, *including* the imagination trigger when one fires at that step
  (the world model's three futures, alignment, transfer, fusion, then value map, FAVM and
  selection), from a real episode on ``scenes/builtin/cat_behind_sofa.yaml``. The decision-clock
  updates (AsyncImagination at the tick; value map, FAVM and selector just after it) are timed by
  wrapping their update methods and summed per tick.
- ``bench_full_episode``: episode wall time of `full` (layout; measured and fixed:3.0 latency)
  against `no_imagination` on the same scene, and the wait ratio of each.

Nothing here asserts a speed; scripts/bench.py reports the numbers.
"""

from __future__ import annotations

import collections
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
SCENE = ROOT / "scenes" / "builtin" / "cat_behind_sofa.yaml"


def _timed_episode(cfg, scenario):
    """run_episode with the decision-clock updates timed; returns (result, per-decision wall
    seconds {tick: [decision_s, imagination_s, triggered]}). A decision's time is the sum of the
    updates of its tick (issue 17: the value map, the FAVM and the selector each update at their
    own offset after the tick, AsyncImagination at the tick; grouped by tick index)."""
    from evaluation.episode import run_episode
    from systems.imagination import async_imagination as ai
    from systems.decision import navigator_system as ns

    steps = collections.defaultdict(lambda: [0.0, 0.0, False])
    period = ns.NavigatorParams().decision_period

    def tick(context):
        return int(np.floor(context.get_time() / period + 1e-9))

    # (class, method) of every decision-clock update but AsyncImagination's; the value map's and the
    # FAVM's exist since issue 17 (before, they were computed inside the selector's update).
    decision_updates = [(ns.WaypointSelectorSystem, "_update"), (ns.ObservationValueMapSystem, "_update_value_map"),
                        (ns.FavmSystem, "_update")]
    decision_updates = [(c, m, getattr(c, m)) for c, m in decision_updates if m in vars(c)]
    orig_img = ai.AsyncImagination._update

    def timed(orig):
        def update(self, context, state):
            t0 = time.perf_counter()
            orig(self, context, state)
            steps[tick(context)][0] += time.perf_counter() - t0
        return update

    def img_update(self, context, state):
        before = self._get(context).status.triggers
        t0 = time.perf_counter()
        orig_img(self, context, state)
        rec = steps[tick(context)]
        rec[1] += time.perf_counter() - t0
        rec[2] = rec[2] or state.get_abstract_state(int(self._state)).get_value().status.triggers > before

    for c, m, orig in decision_updates:
        setattr(c, m, timed(orig))
    ai.AsyncImagination._update = img_update
    try:
        result = run_episode(scenario, cfg)
    finally:
        for c, m, orig in decision_updates:
            setattr(c, m, orig)
        ai.AsyncImagination._update = orig_img
    return result, dict(steps)


def bench_full_decision() -> list[dict]:
    from evaluation.episode import EpisodeConfig
    from scenes.scenario import load_scenario

    sc = load_scenario(SCENE)
    res, steps = _timed_episode(EpisodeConfig(variant="full", world_model="layout", latency="measured"), sc)
    per = np.array([v[0] + v[1] for v in steps.values()])
    trig = np.array([v[0] + v[1] for v in steps.values() if v[2]])
    rows = [dict(name=f"full decision step with a trigger (layout, measured; {len(trig)} triggers)",
                 median_s=float(np.median(trig)) if len(trig) else float("nan"),
                 p90_s=float(np.percentile(trig, 90)) if len(trig) else float("nan"), target_s=0.5,
                 notes=f"{sc.name}: world model x3 + align/transfer/fuse + value map + FAVM + selection"),
            dict(name=f"full decision step, any ({len(per)} steps)", median_s=float(np.median(per)),
                 p90_s=float(np.percentile(per, 90)), outcome=res["outcome"], steps=res["steps"])]
    dec = np.array([v[0] for v in steps.values()])
    rows.append(dict(name=f"full decision: value map + FAVM + selection ({len(dec)} steps)",
                     median_s=float(np.median(dec)), p90_s=float(np.percentile(dec, 90)),
                     notes="the decision updates alone, without AsyncImagination's"))
    return rows


def bench_full_episode() -> list[dict]:
    from evaluation.episode import EpisodeConfig, run_episode
    from scenes.scenario import load_scenario

    sc = load_scenario(SCENE)
    runs = {}
    for name, cfg in [("no_imagination", EpisodeConfig(variant="no_imagination")),
                      ("full@layout measured", EpisodeConfig(variant="full", world_model="layout", latency="measured")),
                      ("full@layout fixed:3.0", EpisodeConfig(variant="full", world_model="layout", latency="fixed:3.0"))]:
        t0 = time.perf_counter()
        r = run_episode(sc, cfg)
        runs[name] = (time.perf_counter() - t0, r)
    base = runs["no_imagination"][0]
    rows = []
    for name, (wall, r) in runs.items():
        rows.append(dict(name=f"episode {name} ({sc.name})", median_s=wall, p90_s=wall,
                         ratio_to_no_imagination=wall / base, steps=r["steps"], outcome=r["outcome"],
                         wait_ratio=r.get("wait_ratio", 0.0), triggers=r.get("triggers", 0),
                         latency_per_trigger_s=r.get("latency_per_trigger_s", 0.0),
                         notes="full within 2x of no_imagination; wait ratio <= 2 % with measured latency"))
    return rows


if __name__ == "__main__":
    for fn in (bench_full_decision, bench_full_episode):
        for row in fn():
            print(row, flush=True)
