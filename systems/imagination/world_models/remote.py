"""`remote` world-model backend: FlashWorld's request format over HTTP (DESIGN §8, paper App. G).

Both ends of the wire live here:

* :class:`RemoteWorldModel` (the client, name ``"remote"``) implements the WorldModel protocol:
  it converts one trajectory to FlashWorld's request (systems/imagination/world_models/flashworld_format.py:
  camera 0 = the current view, then the trajectory, OpenGL camera-to-world poses, real-first
  quaternions), POSTs it to ``{base_url}/imagine`` under one deadline with bounded exponential
  backoff (only on connection errors and 5xx), caps the response size, and parses the 3DGS PLY
  (in camera 0's OpenGL frame) back into imagined Gaussians in Ŵ (Drake axes). Every failure is
  a WorldModelError with the reason.
* :func:`create_app` builds the FastAPI service that answers those requests with any local
  backend (``scripts/serve_world_model.py`` is its command line). On a GPU server, a FlashWorld
  adapter object with an ``imagine(ImaginationRequest)`` method is served the same way
  (BUILD_NOTES.md, "Remote world model").

The client is only as real as the server's backend: ``ImaginedScene.backend`` is
``"remote: <server backend>"`` and ``is_oracle`` is the server's flag (an oracle behind the
service stays labelled an oracle).

The request's ``observed_map`` (base.py, issue 16) is explicitly IGNORED: FlashWorld's request
format has no slot for a top-down map, so the client sends the same bytes with or without one
(``RemoteWorldModel.observed_map_spec = None``, so the pipeline does not even build it;
tests/test_learned_world_model.py checks the bytes).

No pickle anywhere: JSON in, PLY out. Optional dependencies (the ``remote`` extra): httpx for the
client; fastapi + uvicorn (+ pydantic) for the service; imported only when used.

Note: no ``from __future__ import annotations`` here (RemoteConfig is loaded with pydrake's
yaml_load_typed, which reads the field types at run time).
"""

import dataclasses
import os
import statistics
import threading
import time

from systems.imagination.world_models.base import ImaginationRequest, ImaginedScene, WorldModelError
from systems.remote_http import ClientOwner, RetryingClient, ServerThread, ServiceGuard, read_token_file  # noqa: F401 - re-exported
from systems.remote_http import ascii_text as _ascii

SERVICE_VERSION = "1.0"
API_NAME = "flashworld-compatible /imagine"


@dataclasses.dataclass(kw_only=True)
class RemoteConfig:
    # Service root, e.g. "http://127.0.0.1:8765" (an SSH tunnel to the GPU server). http(s) only.
    base_url: str = "http://127.0.0.1:8765"
    # File holding the bearer token (first line); None = no Authorization header.
    token_file: str | None = None
    # Deadline of one imagine() call in seconds: all attempts, backoff sleeps and transfers.
    # FlashWorld needs about 3 s per trajectory on a GPU (paper App. A).
    timeout_s: float = 30.0
    # Extra attempts after the first, only after a connection error or an HTTP 5xx.
    retries: int = 2
    # First backoff in seconds; doubles after every failed attempt (never past the deadline).
    backoff_s: float = 0.5
    # Largest response accepted (bytes); a bigger PLY is a WorldModelError, not a download.
    max_response_bytes: int = 512 * 1024 * 1024
    # Largest request sent (bytes); the service's default limit is 32 MiB.
    max_request_bytes: int = 32 * 1024 * 1024
    # FlashWorld's [n_frames, H, W]; the paper uses 24 key frames at 480 x 704.
    resolution: list[int] = dataclasses.field(default_factory=lambda: [24, 480, 704])
    # "png" (lossless, default) or "jpeg" (smaller, faster, lossy) for image_prompt.
    image_format: str = "png"
    # "png16" (16-bit PNG in millimetres: what a RealSense delivers; <= 0.5 mm rounding of
    # simulated depth; ~40x smaller and faster) or "f32" (bit-exact float32 metres).
    depth_encoding: str = "png16"
    # Connect timeout of one attempt (seconds, also capped by the deadline).
    connect_timeout_s: float = 2.0
    # Largest number of Gaussians accepted from the response (ply_io's limit).
    max_gaussians: int = 20_000_000


@dataclasses.dataclass(kw_only=True)
class ServiceConfig:
    # Requests larger than this are refused with 413 before the body is read (Content-Length) or
    # as soon as the streamed body passes it.
    max_request_bytes: int = 32 * 1024 * 1024
    # Largest number of cameras (current view + trajectory) in one request.
    max_cameras: int = 128
    # Backend calls running at once (1 for one GPU).
    max_concurrency: int = 1
    # Requests admitted beyond the running ones (reading, validating or waiting); more -> 503.
    max_queue: int = 4
    # Longest wait for a backend slot before answering 503.
    queue_timeout_s: float = 30.0
    # Longest backend call before answering 504 (the worker thread is not killable: its slot
    # stays taken until it returns, so a hung backend leads to 503s, never to unbounded threads;
    # the threads are daemons, so a hung call does not block shutdown).
    backend_timeout_s: float = 120.0
    # Longest time to receive the request body (slow senders) before answering 408.
    body_timeout_s: float = 30.0
    # Largest camera distance from camera 0 (the layout backend refuses > 25 m).
    max_extent_m: float = 25.0
    # Bearer token (None = no authentication; then bind to loopback only).
    token: str | None = None


# ==================================================================================== client


class RemoteWorldModel(ClientOwner):
    """The `remote` backend: a client of the world-model service (FlashWorld's request format).

    ``RemoteWorldModel(config)``; thread-safe (one pooled httpx client); ``close()`` or use it as a
    context manager. ``health()`` returns the service's /health document.
    """

    name = "remote"
    observed_map_spec = None  # the request's observed map is explicitly not sent (module doc)

    def __init__(self, config: RemoteConfig | None = None):
        from systems.imagination.world_models import flashworld_format  # noqa: F401 - fail early if missing

        self.config = cfg = config or RemoteConfig()
        if len(cfg.resolution) != 3 or any(int(v) <= 0 for v in cfg.resolution):
            raise ValueError(f"remote: resolution must be [n_frames, H, W], got {cfg.resolution}")
        if cfg.image_format not in ("png", "jpeg") or cfg.depth_encoding not in ("f32", "png16"):
            raise ValueError("remote: image_format must be png|jpeg and depth_encoding f32|png16")
        self._http = RetryingClient(cfg, name="remote", error_cls=WorldModelError,
                                    accept="application/octet-stream, application/json")
        self.base_url = self._http.base_url
        self._call = self._http.call
        self._is_oracle = False
        self._server_backend = "unknown"

    # ---- protocol attributes
    @property
    def is_oracle(self) -> bool:
        """The server backend's oracle flag, as last reported (False until a reply says otherwise)."""
        return self._is_oracle

    # ---- API
    def health(self) -> dict:
        doc = self._http.get_json("/health")
        self._is_oracle = bool(doc.get("is_oracle", False)) or self._is_oracle
        self._server_backend = str(doc.get("backend", self._server_backend))
        return doc

    def imagine(self, request: ImaginationRequest) -> ImaginedScene:
        from systems.imagination.world_models import flashworld_format as fw
        from systems.imagination.world_models.ply_io import PlyFormatError

        t0 = time.perf_counter()
        deadline = time.monotonic() + float(self.config.timeout_s)
        try:
            problems = request.problems()
        except Exception as e:  # noqa: BLE001 - wrong types / shapes
            raise WorldModelError(f"remote: malformed request: {e}") from None
        if problems:
            raise WorldModelError("remote: bad request: " + "; ".join(problems))
        try:
            body = fw.encode_request_bytes(request, resolution=tuple(int(v) for v in self.config.resolution),
                                           image_format=self.config.image_format,
                                           depth_encoding=self.config.depth_encoding)
        except (ValueError, TypeError) as e:
            raise WorldModelError(f"remote: cannot encode the request: {e}") from None
        if len(body) > int(self.config.max_request_bytes):
            raise WorldModelError(f"remote: request of {len(body)} bytes exceeds max_request_bytes="
                                  f"{self.config.max_request_bytes}")
        t_send = time.perf_counter()
        headers, data, attempts = self._call("POST", "/imagine", body, deadline)
        t_recv = time.perf_counter()
        try:
            g, info = fw.ply_bytes_to_gaussians(data, traj_id=request.traj_id,
                                                max_vertices=int(self.config.max_gaussians))
        except PlyFormatError as e:
            raise WorldModelError(f"remote: the service answered an unreadable PLY: {e}") from None
        frame = headers.get("x-world-model-frame", "What_opengl")
        if frame != "What_opengl":
            raise WorldModelError(f"remote: unsupported response frame {frame!r} (expected What_opengl)")
        server_backend = headers.get("x-world-model-backend", "unknown")
        is_oracle = headers.get("x-world-model-is-oracle", "false").lower() == "true"
        self._is_oracle = self._is_oracle or is_oracle
        self._server_backend = server_backend
        try:
            server_wall = float(headers.get("x-world-model-wall-time-s", "nan"))
            samples = int(headers.get("x-world-model-samples", "1"))
        except ValueError:
            server_wall, samples = float("nan"), 1
        info.update({
            "what": f"remote world model at {self.base_url}; server backend: {server_backend}",
            "server_backend": server_backend, "server_wall_time_s": server_wall,
            "attempts": attempts, "request_bytes": len(body), "response_bytes": len(data),
            "encode_s": t_send - t0, "round_trip_s": t_recv - t_send,
            "frame": "What_drake (converted from the response's What_opengl)",
        })
        return ImaginedScene(gaussians=g, backend=f"remote: {server_backend}", is_oracle=is_oracle,
                             wall_time_s=time.perf_counter() - t0, samples=max(samples, 0), info=info)


# ==================================================================================== service


def create_app(backend, config: ServiceConfig | None = None):
    """The FastAPI app serving ``backend`` (any object with ``imagine(ImaginationRequest)``).

    ``POST /imagine``: FlashWorld-format JSON -> FlashWorld-layout PLY in camera 0's OpenGL frame.
    ``GET /health``: backend name, is_oracle, version, limits, counters.

    A backend either implements the WorldModel protocol (``imagine(ImaginationRequest)`` ->
    ImaginedScene in Ŵ, Drake axes; the service converts it to the PLY), or ``imagine_ply(
    DecodedRequest) -> bytes``: a 3DGS PLY already in camera 0's OpenGL frame, which is what
    FlashWorld exports, forwarded as it is (the client validates it). Optional attributes:
    ``name``, ``is_oracle``, ``needs_depth`` / ``needs_world_pose`` (default True)."""
    from fastapi import FastAPI, Request
    from fastapi.responses import Response

    from systems.gaussians import gaussians_problems
    from systems.imagination.world_models import flashworld_format as fw

    cfg = config or ServiceConfig()
    limits = fw.RequestLimits(max_cameras=int(cfg.max_cameras), max_extent_m=float(cfg.max_extent_m),
                              require_depth=bool(getattr(backend, "needs_depth", True)),
                              require_pose=bool(getattr(backend, "needs_world_pose", True)))
    backend_name = _ascii(getattr(backend, "name", type(backend).__name__))
    backend_oracle = bool(getattr(backend, "is_oracle", False))
    st = ServiceGuard(cfg, backend_name, thread_name="world-model-call")
    app = FastAPI(title="Schrödinger's Navigator world-model service", version=SERVICE_VERSION,
                  docs_url=None, redoc_url=None, openapi_url=None)

    def run_backend(decoded):
        """In a worker thread: the backend call, output check and PLY encoding."""
        t0 = time.perf_counter()
        if callable(getattr(backend, "imagine_ply", None)):  # e.g. a FlashWorld adapter
            data = backend.imagine_ply(decoded)
            if not isinstance(data, (bytes, bytearray, memoryview)):
                raise WorldModelError(f"imagine_ply returned {type(data).__name__}, not PLY bytes")
            return bytes(data), {"X-World-Model-Backend": backend_name,
                                 "X-World-Model-Is-Oracle": "true" if backend_oracle else "false",
                                 "X-World-Model-Wall-Time-S": f"{time.perf_counter() - t0:.6f}",
                                 "X-World-Model-Samples": "1", "X-World-Model-Frame": "What_opengl"}
        scene = backend.imagine(decoded.request)
        wall = time.perf_counter() - t0
        g = getattr(scene, "gaussians", None)
        problems = gaussians_problems(g)
        if problems:
            raise WorldModelError("backend returned invalid Gaussians: " + "; ".join(problems[:3]))
        data = fw.gaussians_to_ply_bytes(g, comments=[f"backend {_ascii(scene.backend)}"])
        headers = {"X-World-Model-Backend": _ascii(scene.backend),
                   "X-World-Model-Is-Oracle": "true" if (scene.is_oracle or backend_oracle) else "false",
                   "X-World-Model-Wall-Time-S": f"{float(scene.wall_time_s if scene.wall_time_s else wall):.6f}",
                   "X-World-Model-Samples": str(int(scene.samples)),
                   "X-World-Model-Gaussians": str(len(g)),
                   "X-World-Model-Frame": "What_opengl"}
        return data, headers

    st.add_health(app, api=API_NAME, version=SERVICE_VERSION, is_oracle=backend_oracle,
                  response_frame="What_opengl", max_cameras=cfg.max_cameras)

    @app.post("/imagine")
    async def imagine(request: Request):
        return await st.handle(request, lambda body: fw.decode_request(body, limits), run_backend,
                               lambda res: Response(content=res[0], media_type="application/octet-stream",
                                                    headers=res[1]))

    app.state.world_model_state = st
    return app


# ==================================================================================== bench


class _EchoBackend:
    """Bench/test stub: answers precomputed Gaussians instantly (measures the transport only)."""

    name = "echo (bench stub, not a world model)"
    is_oracle = False

    def __init__(self, gaussians):
        self.gaussians = gaussians

    def imagine(self, request):
        return ImaginedScene(gaussians=self.gaussians, backend=self.name, is_oracle=False, wall_time_s=0.0)


def load_test(base_url: str, requests: list, *, clients: int = 4, duration_s: float = 60.0,
              token_file: str | None = None, timeout_s: float = 30.0) -> dict:
    """``clients`` threads, each with its own RemoteWorldModel, send ``requests`` round-robin for
    ``duration_s`` seconds. Returns {ok, failed, errors (first 5), latencies_s, wall_s}."""
    stop = time.monotonic() + float(duration_s)
    lock = threading.Lock()
    out = {"ok": 0, "failed": 0, "errors": [], "latencies_s": []}

    def worker(k: int):
        with RemoteWorldModel(RemoteConfig(base_url=base_url, token_file=token_file, timeout_s=timeout_s,
                                           retries=0)) as dut:
            i = k
            while time.monotonic() < stop:
                t = time.perf_counter()
                try:
                    dut.imagine(requests[i % len(requests)])
                    ok, msg = True, ""
                except WorldModelError as e:
                    ok, msg = False, str(e)
                dt = time.perf_counter() - t
                with lock:
                    out["ok" if ok else "failed"] += 1
                    out["latencies_s"].append(dt)
                    if msg and len(out["errors"]) < 5:
                        out["errors"].append(msg)
                i += 1

    t0 = time.perf_counter()
    threads = [threading.Thread(target=worker, args=(k,), daemon=True) for k in range(int(clients))]
    for th in threads:
        th.start()
    for th in threads:
        th.join(timeout=float(duration_s) + float(timeout_s) + 10.0)
    out["wall_s"] = time.perf_counter() - t0
    return out


def _stats(ts):
    ts = sorted(ts)
    if not ts:
        return float("nan"), float("nan")
    return float(statistics.median(ts)), float(ts[min(len(ts) - 1, int(round(0.9 * (len(ts) - 1))))])


def bench_remote(repeats: int = 10, load_duration_s: float = 60.0, clients: int = 4,
                 width: int = 704, height: int = 480) -> list[dict]:
    """Loopback benchmark of the remote backend (in-process uvicorn server on 127.0.0.1).

    Rows {name, median_s, p90_s, notes}: the layout backend local vs through the service per
    trajectory of a ``width`` x ``height`` request (target: <= 30 ms added), the transport alone
    (an echo backend), the codec steps, and a load test of ``clients`` concurrent clients for
    ``load_duration_s`` seconds against the layout backend (target: 0 failed requests)."""
    from systems.imagination.world_models import flashworld_format as fw
    from systems.imagination.world_models.layout import LayoutWorldModel, demo_requests

    load0 = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    reqs = demo_requests(width=width, height=height)
    if not reqs:
        return [dict(name="remote", median_s=float("nan"), p90_s=float("nan"),
                     notes="the occluder sampler found no valid trajectory")]
    local = LayoutWorldModel()
    rows = []
    body = fw.encode_request_bytes(reqs[0])
    scene0 = local.imagine(reqs[0])
    ply = fw.gaussians_to_ply_bytes(scene0.gaussians)
    codec = {
        "encode_request (client: PNG image, png16 depth + labels, JSON)": lambda: fw.encode_request_bytes(reqs[0]),
        "decode_request (server: schema + PNG + depth)": lambda: fw.decode_request(body),
        "gaussians_to_ply_bytes (server)": lambda: fw.gaussians_to_ply_bytes(scene0.gaussians),
        "ply_bytes_to_gaussians (client)": lambda: fw.ply_bytes_to_gaussians(ply),
    }
    for label, fn in codec.items():
        fn()
        ts = []
        for _ in range(max(3, repeats)):
            t = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t)
        med, p90 = _stats(ts)
        rows.append(dict(name=f"remote codec: {label}", median_s=med, p90_s=p90,
                         notes=f"{width}x{height}; request {len(body) / 1e6:.2f} MB, "
                               f"response {len(ply) / 1e6:.2f} MB ({len(scene0.gaussians)} Gaussians)"))

    def timed(dut, n):
        ts = []
        for _ in range(n):
            for r in reqs:
                t = time.perf_counter()
                dut.imagine(r)
                ts.append(time.perf_counter() - t)
        return ts

    with ServerThread(create_app(_EchoBackend(scene0.gaussians))) as srv:
        for depth_encoding in ("png16", "f32"):
            with RemoteWorldModel(RemoteConfig(base_url=srv.base_url, depth_encoding=depth_encoding)) as dut:
                timed(dut, 1)
                med, p90 = _stats(timed(dut, repeats))
            rows.append(dict(
                name=f"remote transport only (echo backend), {width}x{height}, depth {depth_encoding}, "
                     "per trajectory", median_s=med, p90_s=p90, target_s=0.030,
                notes="client encode + HTTP loopback + server decode + PLY both ways = the latency "
                      "the remote path adds" + (" (default encoding)" if depth_encoding == "png16" else "")))

    with ServerThread(create_app(LayoutWorldModel(), ServiceConfig(max_queue=max(4, clients)))) as srv:
        with RemoteWorldModel(RemoteConfig(base_url=srv.base_url)) as dut:
            timed(dut, 1)
            timed(local, 1)
            loc, rem = [], []
            for _ in range(repeats):  # interleaved, so machine load affects both alike
                loc += timed(local, 1)
                rem += timed(dut, 1)
        lm, lp = _stats(loc)
        rm, rp = _stats(rem)
        rows.append(dict(name=f"layout local, {width}x{height}, per trajectory", median_s=lm, p90_s=lp,
                         notes=f"{len(reqs)} trajectories x {repeats}"))
        rows.append(dict(name=f"layout via remote service, {width}x{height}, per trajectory", median_s=rm,
                         p90_s=rp, notes="server in-process on 127.0.0.1 (shares the GIL with the client)"))
        diffs = [b - a for a, b in zip(loc, rem)]  # paired: same request, back to back
        dm, dp = _stats(diffs)
        rows.append(dict(name=f"added latency remote - local (layout), {width}x{height}, per trajectory",
                         median_s=dm, p90_s=dp, target_s=0.030,
                         notes="paired differences (same request back to back); default encodings"))
        res = load_test(srv.base_url, reqs, clients=clients, duration_s=load_duration_s)
        med, p90 = _stats(res["latencies_s"])
        load1 = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
        rows.append(dict(
            name=f"load: {clients} concurrent clients x {load_duration_s:.0f} s, layout via service",
            median_s=med, p90_s=p90, ok=res["ok"], failed=res["failed"],
            notes=(f"{res['ok']} ok, {res['failed']} failed (target 0), "
                   f"{res['ok'] / max(res['wall_s'], 1e-9):.1f} req/s; server max_concurrency=1; "
                   f"loadavg {load0[0]:.2f} -> {load1[0]:.2f} on {os.cpu_count()} CPUs"
                   + (f"; first error: {res['errors'][0]}" if res["errors"] else ""))))
    return rows


if __name__ == "__main__":  # pragma: no cover
    import argparse

    ap = argparse.ArgumentParser(description=bench_remote.__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--load-duration", type=float, default=60.0)
    ap.add_argument("--clients", type=int, default=4)
    a = ap.parse_args()
    for row in bench_remote(a.repeats, a.load_duration, a.clients):
        print(f"{row['name']:<78} median {1e3 * row['median_s']:8.1f} ms  p90 {1e3 * row['p90_s']:8.1f} ms  "
              f"{row['notes']}")
