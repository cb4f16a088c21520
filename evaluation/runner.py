"""Runs (variant, episode) pairs in isolated worker processes, appending results as they finish.

Each episode runs in its own spawned process (a crash or hang cannot take the run down); a
per-episode timeout kills the process and records outcome "error". Results are appended to
``results.jsonl`` one line per episode as it finishes, so an interrupted run loses nothing and
``resume=True`` skips what is there.
"""

import dataclasses
import json
import math
import multiprocessing as mp
import os
import time
import traceback
from pathlib import Path

import numpy as np


@dataclasses.dataclass(frozen=True, kw_only=True)
class EpisodeSpec:
    """One episode of a suite: where the scenario comes from and the variant to run."""

    suite: str
    episode_id: str  # unique within the suite, e.g. "apartment_0007"
    scenario: str  # "FAMILY:SEED" or a scenario file path
    variant: str
    world_model: str = "none"
    max_steps: int | None = None
    width: int = 320
    height: int = 240
    seed: int = 0
    extra: tuple = ()  # (key, value) pairs forwarded to the episode config

    @property
    def key(self) -> str:
        return f"{self.suite}/{self.episode_id}/{self.variant}/{self.world_model}"


def load_spec_scenario(spec: EpisodeSpec):
    from scenes.scenario import load_scenario

    if ":" in spec.scenario and not Path(spec.scenario).exists():
        family, seed = spec.scenario.split(":")
        from scenes.generator import generate  # evaluation may call the generator; the navigator never does
        return generate(family, int(seed))
    return load_scenario(spec.scenario)


def run_spec(spec: EpisodeSpec) -> dict:
    """Runs one episode in this process (the worker body)."""
    from evaluation.episode import EpisodeConfig, run_episode

    t0 = time.perf_counter()
    try:
        sc = load_spec_scenario(spec)
        cfg = EpisodeConfig(variant=spec.variant, max_steps=spec.max_steps, width=spec.width, height=spec.height,
                            seed=spec.seed, **dict(spec.extra))
        if spec.world_model != "none" and hasattr(cfg, "world_model"):
            cfg = dataclasses.replace(cfg, world_model=spec.world_model)
        r = run_episode(sc, cfg)
    except Exception as e:  # noqa: BLE001 - recorded, never raised
        r = dict(outcome="error", success=False, spl=0.0, dtg_m=float("nan"), message=f"{type(e).__name__}: {e}",
                 traceback=traceback.format_exc(limit=6), wall_time_s=time.perf_counter() - t0)
    r.update(suite=spec.suite, episode_id=spec.episode_id, variant=spec.variant, world_model=spec.world_model,
             key=spec.key)
    return r


def _worker(spec: EpisodeSpec, conn) -> None:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        r = run_spec(spec)
    except BaseException as e:  # noqa: BLE001
        r = dict(outcome="error", message=f"worker: {type(e).__name__}: {e}")
    try:
        conn.send(_json_safe(r))
    finally:
        conn.close()


def _json_safe(obj):
    if isinstance(obj, float) and not math.isfinite(obj):
        return None if math.isnan(obj) else ("inf" if obj > 0 else "-inf")
    if isinstance(obj, dict):
        return {str(k): _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    if isinstance(obj, np.generic):
        return _json_safe(obj.item())
    if isinstance(obj, np.ndarray):
        return _json_safe(obj.tolist())
    return obj


def read_results(path: Path) -> list[dict]:
    """Reads results.jsonl, skipping a torn last line (an interrupted write)."""
    out = []
    if not path.exists():
        return out
    for line in path.read_text().splitlines():
        line = line.strip()
        if not line:
            continue
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out


def run_specs(specs: list[EpisodeSpec], out_dir: Path, *, workers: int = 1, timeout_s: float = 1800.0,
              resume: bool = False, progress=None) -> list[dict]:
    """Runs every spec (skipping finished ones with resume) and returns all results of the run."""
    out_dir.mkdir(parents=True, exist_ok=True)
    results_path = out_dir / "results.jsonl"
    done = {r.get("key") for r in read_results(results_path)} if resume else set()
    if not resume and results_path.exists():
        results_path.unlink()
    todo = [s for s in specs if s.key not in done]
    ctx = mp.get_context("spawn")
    running: list[tuple] = []
    results = []
    queue = list(todo)
    with open(results_path, "a") as f:
        while queue or running:
            while queue and len(running) < max(1, workers):
                spec = queue.pop(0)
                parent, child = ctx.Pipe(duplex=False)
                p = ctx.Process(target=_worker, args=(spec, child), daemon=True)
                p.start()
                child.close()
                running.append((spec, p, parent, time.monotonic()))
            still = []
            for spec, p, conn, t0 in running:
                r = None
                if conn.poll():
                    try:
                        r = conn.recv()
                    except (EOFError, OSError):
                        r = dict(outcome="error", message="worker died without a result")
                    p.join(timeout=10)
                elif not p.is_alive():
                    r = dict(outcome="error", message=f"worker exited with code {p.exitcode} (crash)")
                elif time.monotonic() - t0 > timeout_s:
                    p.kill()
                    p.join()
                    r = dict(outcome="error", message=f"episode timeout after {timeout_s:.0f} s")
                if r is None:
                    still.append((spec, p, conn, t0))
                    continue
                r.setdefault("success", False)
                r.update(suite=spec.suite, episode_id=spec.episode_id, variant=spec.variant,
                         world_model=spec.world_model, key=spec.key)
                f.write(json.dumps(_json_safe(r)) + "\n")
                f.flush()
                results.append(r)
                if progress is not None:
                    progress(r)
            running = still
            if running:
                time.sleep(0.2)
    return results
