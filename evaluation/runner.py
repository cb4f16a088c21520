"""Runs (variant, episode) pairs in isolated worker processes, appending results as they finish.

    results = run_specs(specs, Path("out/occlusion"), workers=2, resume=True)              # local pool
    results = run_specs(specs, out, executor="ray", ray_address="auto")                    # a Ray cluster

Each episode runs in a worker process (a crash or hang cannot take the run down): by default a
fresh spawned process per episode; with ``episodes_per_worker=K`` a worker serves up to K episodes
before it is replaced (saves the ~2 s of interpreter start and imports per episode; a crash or a
timeout still costs only the episode in flight, and the worker is replaced). A per-episode timeout
kills the worker and records outcome "error". Results are appended to ``results.jsonl`` one line
per episode as it finishes, so an interrupted run loses nothing and ``resume=True`` skips what is
there.

Executors: ``local`` (multiprocessing, spawn) and ``ray`` (the same episode function as a Ray task,
``max_retries=0`` so a crashed episode is recorded, not retried; connects to an existing cluster
with ``ray_address``). Ray is an optional dependency, imported only when asked for.

Every result line carries the spec's identity (suite, episode_id, variant, world_model, key,
condition), the run settings, and the worker's peak RSS (``worker_peak_rss_mb``, from
``resource.getrusage`` in the worker).
"""

import contextlib
import dataclasses
import json
import math
import multiprocessing as mp
import os
import resource
import time
import traceback
from collections import deque
from multiprocessing.connection import wait as mp_wait
from pathlib import Path

import numpy as np

from evaluation.trace import TRACES_DIR, trace_file_name, write_atomic

EXECUTORS = ("local", "ray")
RAY_MISSING = ("--executor ray needs the optional dependency 'ray', which is not installed: "
               "pip install 'ray[default]>=2.9' (the cluster's nodes need this project and the same "
               "environment), or use --executor local")


class ExecutorError(RuntimeError):
    """An executor could not be started (unknown name, Ray missing or unreachable)."""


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
    # From the suite manifest (evaluation/suites.py); empty = take the scenario as it is.
    start_xy: tuple = ()  # (x, y) m: the episode's start, applied to the scenario
    start_yaw_deg: float | None = None
    target: str = ""  # the episode's target (with its instruction), applied to the scenario
    instruction: str | None = None
    scene_sha: str = ""  # the scene's geometry hash in the manifest; a mismatch is an error
    # (key, value) pairs of the world model's config dataclass (e.g. the noisy_oracle sweep).
    world_model_config: tuple = ()
    # HM3D episodes: the folder their scene_id is relative to (habitat's scenes_dir); "" = next to
    # the episode file or the working directory. Where the data lies, not part of the episode's key.
    scenes_dir: str = ""
    # evaluation.instructions.INSTRUCTION_MODES: "manifest" keeps the manifest's instruction,
    # "plain" / "hinted" rephrase it (a condition of the run, part of its key).
    instruction_mode: str = "manifest"

    @property
    def condition(self) -> str:
        """What distinguishes this run beyond (variant, world model): "" for the defaults."""
        parts = [f"{k}={_fmt_value(v)}" for k, v in sorted(self.world_model_config)]
        latency = dict(self.extra).get("latency", "modelled")
        if latency != "modelled":
            parts.append(f"latency={latency}")
        if self.instruction_mode != "manifest":
            parts.append(f"instruction={self.instruction_mode}")
        segmenter = dict(self.extra).get("segmenter", "ground_truth")
        if segmenter != "ground_truth":  # issue 18: results under imperfect perception
            parts.append(f"segmenter={segmenter}")
        return ",".join(parts)

    @property
    def key(self) -> str:
        base = f"{self.suite}/{self.episode_id}/{self.variant}/{self.world_model}"
        cond = self.condition
        return f"{base}[{cond}]" if cond else base


def _fmt_value(v) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


# --------------------------------------------------------------------------------------------
# The episode function (runs inside a worker).

def load_spec_scenario(spec: EpisodeSpec):
    """The spec's world: a Scenario, or an ``scenes.hm3d.Hm3dEpisode`` for "hm3d:FILE#INDEX"."""
    from scenes.scenario import load_scenario

    if spec.scenario.startswith("hm3d:"):
        from scenes.hm3d import load_hm3d_episode

        file, _, index = spec.scenario[len("hm3d:"):].rpartition("#")
        if not file or not index.isdigit():
            raise ValueError(f"HM3D episode {spec.scenario!r}: expected hm3d:FILE#INDEX")
        return load_hm3d_episode(file, spec.scenes_dir or None, index=int(index))
    if ":" in spec.scenario and not Path(spec.scenario).exists():
        family, seed = spec.scenario.split(":")
        from scenes.generator import generate  # evaluation may call the generator; the navigator never does
        return generate(family, int(seed))
    return load_scenario(spec.scenario)


def apply_episode(sc, spec: EpisodeSpec):
    """The scenario with the manifest's start / target applied (validated again); raises
    ValueError if the scene is not the one the manifest was made from. An HM3D episode gets them
    applied to its scenario."""
    from evaluation.suites import scene_hash
    from scenes.scenario import Pose2, Scenario, dump_scenario, parse_scenario

    if not isinstance(sc, Scenario):  # scenes.hm3d.Hm3dEpisode
        return dataclasses.replace(sc, scenario=apply_episode(sc.scenario, spec))

    if spec.scene_sha and scene_hash(sc) != spec.scene_sha:
        raise ValueError(f"scenario {spec.scenario} no longer matches the suite manifest (scene hash "
                         f"{scene_hash(sc)} != {spec.scene_sha}): the generator or the file changed; "
                         "rebuild the manifest in a new output folder")
    changes = {}
    if spec.start_xy and (list(spec.start_xy) != list(sc.start.xy) or spec.start_yaw_deg != sc.start.yaw_deg):
        changes["start"] = Pose2(xy=[float(spec.start_xy[0]), float(spec.start_xy[1])],
                                 yaw_deg=float(sc.start.yaw_deg if spec.start_yaw_deg is None else spec.start_yaw_deg))
    if spec.target and (spec.target != sc.target or spec.instruction != sc.instruction):
        changes.update(target=spec.target, instruction=spec.instruction)
    if spec.instruction_mode != "manifest":
        from evaluation.instructions import instruction_for

        text = instruction_for(spec.instruction_mode, dataclasses.replace(sc, **changes))
        if text != changes.get("instruction", sc.instruction):
            changes["instruction"] = text
    if not changes:
        return sc
    src = sc.source_path
    return parse_scenario(dump_scenario(dataclasses.replace(sc, **changes)), str(src) if src else "<string>")


def world_model_config_of(name: str, overrides: dict):
    """The config dataclass of world model ``name``: its default with ``overrides`` applied (None
    without overrides: the registry's default). Raises ValueError for a field it does not have."""
    from systems.imagination.world_models import registry

    if not overrides:
        return None
    schema = registry.config_type(name)
    if schema is None:
        raise ValueError(f"world model {name!r} has no config to override")
    fields = {f.name for f in dataclasses.fields(schema)}
    bad = sorted(set(overrides) - fields)
    if bad:
        raise ValueError(f"{name} config has no field(s) {bad}; known: {sorted(fields)}")
    return dataclasses.replace(schema(), **overrides)


def run_spec(spec: EpisodeSpec) -> dict:
    """Runs one episode in this process (the worker body)."""
    from evaluation.episode import IMAGINATION_VARIANTS, EpisodeConfig, run_episode

    t0 = time.perf_counter()
    try:
        sc = apply_episode(load_spec_scenario(spec), spec)
        cfg = EpisodeConfig(variant=spec.variant, max_steps=spec.max_steps, width=spec.width, height=spec.height,
                            seed=spec.seed, trace=True, **dict(spec.extra))
        if spec.variant in IMAGINATION_VARIANTS or spec.world_model != "none":
            cfg = dataclasses.replace(cfg, world_model=spec.world_model, world_model_config=world_model_config_of(
                spec.world_model, dict(spec.world_model_config)))
        r = run_episode(sc, cfg)
        r["instruction"] = getattr(getattr(sc, "scenario", sc), "instruction", None)  # the text the navigator got
        trace = r.pop("trace", None)  # an EpisodeTrace: travels as npz bytes, the parent writes it
        if trace is not None:
            try:
                r[TRACE_BYTES_KEY] = trace.to_bytes()
            except Exception as e:  # noqa: BLE001 - a trace problem never changes the result
                r["trace_error"] = f"{type(e).__name__}: {e}"
        if spec.world_model_config:
            r["world_model_config_applied"] = "world_model_config" in r
    except Exception as e:  # noqa: BLE001 - recorded, never raised
        r = dict(outcome="error", success=False, spl=0.0, dtg_m=float("nan"), message=f"{type(e).__name__}: {e}",
                 traceback=traceback.format_exc(limit=6), wall_time_s=time.perf_counter() - t0)
    r.update(suite=spec.suite, episode_id=spec.episode_id, variant=spec.variant, world_model=spec.world_model,
             key=spec.key)
    return r


def run_one(spec: EpisodeSpec, episode_fn=run_spec) -> dict:
    """``episode_fn(spec)`` with failures recorded, plus the worker's figures; JSON-safe."""
    t0 = time.perf_counter()
    try:
        r = dict(episode_fn(spec))
    except Exception as e:  # noqa: BLE001 - an episode function that raises is a result
        r = dict(outcome="error", success=False, message=f"{type(e).__name__}: {e}",
                 traceback=traceback.format_exc(limit=6))
    r["worker_episode_s"] = time.perf_counter() - t0  # incl. scenario generation, excl. process start
    r["worker_peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    r["worker_pid"] = os.getpid()
    return json_safe(r)


def _worker(spec: EpisodeSpec, conn) -> None:
    """One episode per process (kept for callers that start their own processes)."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        r = run_one(spec)
    except BaseException as e:  # noqa: BLE001
        r = dict(outcome="error", message=f"worker: {type(e).__name__}: {e}")
    try:
        conn.send(json_safe(r))
    finally:
        conn.close()


def _serve(conn, episode_fn) -> None:
    """Worker loop: receive a spec, send its result, until None or the pipe closes. The episode
    code is imported before the first spec (its time goes to ``worker_import_s`` of the first
    result), so ``worker_episode_s`` is the episode's own cost."""
    t0 = time.perf_counter()
    if episode_fn is run_spec:
        import evaluation.episode  # noqa: F401 - pydrake & co.: ~1-2 s per process
        import scenes.generator  # noqa: F401
    import_s = time.perf_counter() - t0
    while True:
        try:
            spec = conn.recv()
        except (EOFError, OSError):
            return
        if spec is None:
            return
        r = run_one(spec, episode_fn)
        if import_s is not None:
            r["worker_import_s"], import_s = import_s, None
        conn.send(r)


def json_safe(obj):
    """JSON-ready copy: non-finite floats -> None / "inf" / "-inf", numpy scalars and arrays -> Python."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return None if math.isnan(obj) else ("inf" if obj > 0 else "-inf")
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.generic):
        return json_safe(obj.item())
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    return obj


def error_result(message: str) -> dict:
    return dict(outcome="error", success=False, spl=0.0, dtg_m=None, message=message)


# --------------------------------------------------------------------------------------------
# Executors: run specs, call emit(spec, result) in the calling thread as each one finishes.

@contextlib.contextmanager
def _child_env(threads: int):
    """Thread limits for spawned workers (unless the user set them): W workers share the cores."""
    names = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "LP_NUM_THREADS")
    added = [n for n in names if n not in os.environ]
    for n in added:
        os.environ[n] = str(threads)
    try:
        yield
    finally:
        for n in added:
            os.environ.pop(n, None)


@dataclasses.dataclass(kw_only=True)
class _Slot:
    proc: object
    conn: object
    spec: EpisodeSpec | None = None
    t0: float = 0.0
    served: int = 0


@dataclasses.dataclass(kw_only=True)
class LocalExecutor:
    """A pool of spawned worker processes; a worker serves up to ``episodes_per_worker`` episodes."""

    workers: int = 1
    timeout_s: float = 1800.0
    episodes_per_worker: int = 1  # 1: a fresh process per episode (full isolation)
    episode_fn: object = run_spec  # picklable (module-level) function spec -> result dict

    def run(self, specs: list[EpisodeSpec], emit) -> None:
        ctx = mp.get_context("spawn")
        n_workers = max(1, int(self.workers))
        threads = max(1, (os.cpu_count() or 1) // n_workers)
        queue = deque(specs)
        slots: list[_Slot] = []

        def start_slot() -> _Slot:
            parent, child = ctx.Pipe(duplex=True)
            with _child_env(threads):
                p = ctx.Process(target=_serve, args=(child, self.episode_fn), daemon=True)
                p.start()
            child.close()
            s = _Slot(proc=p, conn=parent)
            slots.append(s)
            return s

        exiting: list = []  # (process, deadline): told to stop, reaped without blocking the loop

        def retire(s: _Slot, kill: bool = False) -> None:
            if kill:
                s.proc.kill()
            else:
                with contextlib.suppress(OSError, BrokenPipeError):
                    s.conn.send(None)
            s.conn.close()
            slots.remove(s)
            exiting.append((s.proc, time.monotonic() + 10.0))

        def reap(block: bool = False) -> None:
            for p, deadline in list(exiting):
                p.join(timeout=max(0.0, deadline - time.monotonic()) if block else 0)
                if p.is_alive() and time.monotonic() > deadline:
                    p.kill()
                    p.join()
                if not p.is_alive():
                    exiting.remove((p, deadline))

        try:
            while queue or any(s.spec is not None for s in slots):
                while queue and sum(s.spec is not None for s in slots) < n_workers:
                    idle = [s for s in slots if s.spec is None]
                    s = idle[0] if idle else start_slot()
                    s.spec, s.t0 = queue.popleft(), time.monotonic()
                    try:
                        s.conn.send(s.spec)
                    except (OSError, BrokenPipeError):  # the worker died while idle: replace it
                        spec = s.spec
                        s.spec = None
                        retire(s, kill=True)
                        queue.appendleft(spec)
                busy = [s for s in slots if s.spec is not None]
                now = time.monotonic()
                wait_s = min([max(0.0, s.t0 + self.timeout_s - now) for s in busy] + [1.0])
                mp_wait([s.conn for s in busy] + [s.proc.sentinel for s in busy], timeout=wait_s)
                now = time.monotonic()
                for s in busy:
                    r, dead = None, False
                    if s.conn.poll():
                        try:
                            r = s.conn.recv()
                        except (EOFError, OSError):
                            s.proc.join(timeout=5)
                            r, dead = error_result(f"worker died without a result (exit code {s.proc.exitcode})"), True
                    elif not s.proc.is_alive():
                        r, dead = error_result(f"worker exited with code {s.proc.exitcode} (crash)"), True
                    elif now - s.t0 > self.timeout_s:
                        r, dead = error_result(f"episode timeout after {self.timeout_s:.0f} s"), True
                    if r is None:
                        continue
                    spec = s.spec
                    s.spec = None
                    s.served += 1
                    if dead:
                        retire(s, kill=True)
                    elif s.served >= max(1, int(self.episodes_per_worker)):
                        retire(s)
                    emit(spec, r)
                reap()
        finally:
            for s in list(slots):
                retire(s, kill=s.spec is not None)
            reap(block=True)


def _ray_task(spec: EpisodeSpec, episode_fn) -> dict:
    return run_one(spec, episode_fn)


def import_ray():
    try:
        import ray  # noqa: PLC0415 - optional dependency
    except ImportError:
        raise ExecutorError(RAY_MISSING) from None
    return ray


@dataclasses.dataclass(kw_only=True)
class RayExecutor:
    """Each episode is a Ray task running ``run_one(spec, episode_fn)`` (one CPU, no retries).

    At most ``workers`` tasks are in flight (0: the cluster's CPU count), so a task starts about
    when it is submitted and the per-episode timeout counts from submission; a task past it is
    cancelled (force) and recorded as "error", as is a task whose worker crashed."""

    workers: int = 0
    timeout_s: float = 1800.0
    address: str | None = None  # None: start / reuse a local Ray; "auto" or "ray://host:10001": a cluster
    episode_fn: object = run_spec

    def run(self, specs: list[EpisodeSpec], emit) -> None:
        ray = import_ray()
        try:
            if not ray.is_initialized():
                ray.init(address=self.address, ignore_reinit_error=True)
        except Exception as e:  # noqa: BLE001 - a clear message instead of Ray's traceback
            raise ExecutorError(f"cannot connect to Ray (address {self.address!r}): {type(e).__name__}: {e}") from None
        n = int(self.workers)
        if n <= 0:
            try:
                n = int(ray.cluster_resources().get("CPU", 1))
            except Exception:  # noqa: BLE001
                n = 1
        task = ray.remote(num_cpus=1, max_retries=0)(_ray_task)
        queue = deque(specs)
        in_flight: dict = {}  # ref -> (spec, submitted)
        while queue or in_flight:
            while queue and len(in_flight) < max(1, n):
                spec = queue.popleft()
                in_flight[task.remote(spec, self.episode_fn)] = (spec, time.monotonic())
            now = time.monotonic()
            wait_s = min([max(0.0, t0 + self.timeout_s - now) for _, t0 in in_flight.values()] + [1.0])
            ready, _ = ray.wait(list(in_flight), num_returns=1, timeout=wait_s)
            for ref in ready:
                spec, _ = in_flight.pop(ref)
                try:
                    r = ray.get(ref)
                except Exception as e:  # noqa: BLE001 - a crashed or cancelled task is a result
                    r = error_result(f"ray task failed: {type(e).__name__}: {str(e)[:500]}")
                emit(spec, r)
            now = time.monotonic()
            for ref, (spec, t0) in list(in_flight.items()):
                if now - t0 > self.timeout_s:
                    with contextlib.suppress(Exception):
                        ray.cancel(ref, force=True)
                    del in_flight[ref]
                    emit(spec, error_result(f"episode timeout after {self.timeout_s:.0f} s (ray task cancelled)"))


def make_executor(name: str = "local", *, workers: int | None = None, timeout_s: float = 1800.0,
                  ray_address: str | None = None, episodes_per_worker: int = 1, episode_fn=run_spec):
    if name == "local":
        return LocalExecutor(workers=1 if workers is None else workers, timeout_s=timeout_s,
                             episodes_per_worker=episodes_per_worker, episode_fn=episode_fn)
    if name == "ray":
        return RayExecutor(workers=0 if workers is None else workers, timeout_s=timeout_s, address=ray_address,
                           episode_fn=episode_fn)
    raise ExecutorError(f"unknown executor {name!r}; known: {', '.join(EXECUTORS)}")


# --------------------------------------------------------------------------------------------
# results.jsonl

TRACE_BYTES_KEY = "_trace_npz"  # a worker result's trace (npz bytes), replaced by "trace" in the line


def failure_class_of(line: dict, blob: bytes | None) -> str:
    """evaluation.failures.classify of a result line and its trace bytes (None: no trace)."""
    from evaluation.failures import classify
    from evaluation.trace import TraceError, trace_from_bytes

    try:
        trace = trace_from_bytes(blob) if blob is not None else None
    except TraceError:
        trace = None
    return classify(line, trace)


def write_result_trace(out_dir: Path, key: str, blob: bytes | None) -> dict:
    """Writes an episode's trace to DIR/traces/ (atomically; a rerun overwrites it) and returns the
    result-line fields: ``trace`` (the path relative to DIR) or ``trace_error``. Without a trace
    (a crashed worker, a fake episode function) a stale file of an earlier run of the key is removed."""
    rel = f"{TRACES_DIR}/{trace_file_name(key)}"
    path = Path(out_dir) / rel
    try:
        if blob is None:
            path.unlink(missing_ok=True)
            return {}
        write_atomic(path, blob)
    except OSError as e:
        return dict(trace_error=f"cannot write {rel}: {e}")
    return dict(trace=rel)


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
            r = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(r, dict):
            out.append(r)
    return out


def latest_results(results: list[dict]) -> list[dict]:
    """One result per key, the last one written (a retried episode replaces its error)."""
    by_key = {}
    for i, r in enumerate(results):
        by_key[r.get("key", f"#{i}")] = r
    return list(by_key.values())


def finalize_result(spec: EpisodeSpec, r: dict) -> dict:
    """The result line: the spec's identity and run settings over whatever the worker sent."""
    r = dict(r)
    r.setdefault("success", False)
    r.setdefault("outcome", "error")
    r.update(suite=spec.suite, episode_id=spec.episode_id, variant=spec.variant, world_model=spec.world_model,
             key=spec.key, condition=spec.condition)
    if spec.world_model_config:
        r["world_model_config"] = dict(spec.world_model_config)
    r["settings"] = dict(max_steps=spec.max_steps, width=spec.width, height=spec.height, seed=spec.seed,
                         **dict(spec.extra))
    return json_safe(r)


def pending_specs(specs: list[EpisodeSpec], results_path: Path, *, resume: bool,
                  retry_errors: bool = False) -> list[EpisodeSpec]:
    """The specs still to run: all without resume; with it, those not in results.jsonl (and,
    with retry_errors, those whose latest result is an error)."""
    if not resume:
        return list(specs)
    latest = {r.get("key"): r for r in read_results(results_path)}
    done = {k for k, r in latest.items() if not (retry_errors and r.get("outcome") == "error")}
    seen, out = set(), []
    for s in specs:
        if s.key not in done and s.key not in seen:
            seen.add(s.key)
            out.append(s)
    return out


def run_specs(specs: list[EpisodeSpec], out_dir: Path, *, workers: int | None = 1, timeout_s: float = 1800.0,
              resume: bool = False, progress=None, executor: str = "local", ray_address: str | None = None,
              episodes_per_worker: int = 1, retry_errors: bool = False, episode_fn=run_spec) -> list[dict]:
    """Runs every spec (skipping finished ones with resume) and returns the results of this run.

    Without resume an existing results.jsonl is deleted first. ``progress(result)`` is called as
    each result is written. ``episode_fn`` must be a module-level function (it is pickled)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    results_path = out_dir / "results.jsonl"
    todo = pending_specs(specs, results_path, resume=resume, retry_errors=retry_errors)
    if not resume and results_path.exists():
        results_path.unlink()
    if not resume:  # a fresh run: the traces of the previous one go with its results.jsonl
        for old in (out_dir / TRACES_DIR).glob("*.npz"):
            old.unlink()
    ex = make_executor(executor, workers=workers, timeout_s=timeout_s, ray_address=ray_address,
                       episodes_per_worker=episodes_per_worker, episode_fn=episode_fn)
    results = []
    with open(results_path, "a") as f:
        if f.tell() > 0:  # a torn last line (killed mid-write) must not swallow the next result
            with open(results_path, "rb") as g:
                g.seek(-1, os.SEEK_END)
                if g.read(1) != b"\n":
                    f.write("\n")
                    f.flush()

        def emit(spec: EpisodeSpec, r: dict) -> None:
            blob = r.pop(TRACE_BYTES_KEY, None) if isinstance(r, dict) else None
            line = finalize_result(spec, r)
            # The trace is written before the line that points to it.
            line.update(write_result_trace(out_dir, spec.key, blob if isinstance(blob, bytes) else None))
            line["failure_class"] = failure_class_of(line, blob if isinstance(blob, bytes) else None)
            f.write(json.dumps(line) + "\n")
            f.flush()
            results.append(line)
            if progress is not None:
                progress(line)

        ex.run(todo, emit)
    return results
