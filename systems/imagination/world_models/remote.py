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

import asyncio
import dataclasses
import hmac
import json
import math
import os
import statistics
import threading
import time

from systems.imagination.world_models.base import ImaginationRequest, ImaginedScene, WorldModelError

SERVICE_VERSION = "1.0"
API_NAME = "flashworld-compatible /imagine"
_MAX_DETAIL = 500  # characters of an error message passed on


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


def read_token_file(path: str) -> str:
    """The first line of ``path`` (stripped); ValueError if it is missing or empty."""
    try:
        with open(path, "r", encoding="utf-8") as f:
            token = f.readline().strip()
    except OSError as e:
        raise ValueError(f"cannot read token file {path!r}: {e}") from None
    if not token:
        raise ValueError(f"token file {path!r} is empty")
    return token


# ==================================================================================== client


class _Retryable(Exception):
    pass


class RemoteWorldModel:
    """The `remote` backend: a client of the world-model service (FlashWorld's request format).

    ``RemoteWorldModel(config)``; thread-safe (one pooled httpx client); ``close()`` or use it as a
    context manager. ``health()`` returns the service's /health document.
    """

    name = "remote"
    observed_map_spec = None  # the request's observed map is explicitly not sent (module doc)

    def __init__(self, config: RemoteConfig | None = None):
        try:
            import httpx
        except ImportError as e:  # pragma: no cover - depends on the installed extras
            raise ValueError("world model 'remote' needs httpx (pip install '.[remote]')") from e
        from systems.imagination.world_models import flashworld_format  # noqa: F401 - fail early if missing

        self.config = cfg = config or RemoteConfig()
        url = str(cfg.base_url).rstrip("/")
        if not (url.startswith("http://") or url.startswith("https://")):
            raise ValueError(f"remote: base_url must start with http:// or https://, got {cfg.base_url!r}")
        if not (cfg.timeout_s > 0 and math.isfinite(cfg.timeout_s)):
            raise ValueError(f"remote: timeout_s must be > 0, got {cfg.timeout_s}")
        if not (0 <= int(cfg.retries) <= 10):
            raise ValueError(f"remote: retries must be in [0, 10], got {cfg.retries}")
        if not (cfg.backoff_s >= 0 and math.isfinite(cfg.backoff_s)):
            raise ValueError(f"remote: backoff_s must be >= 0, got {cfg.backoff_s}")
        if cfg.max_response_bytes <= 0 or cfg.max_request_bytes <= 0:
            raise ValueError("remote: max_response_bytes and max_request_bytes must be > 0")
        if len(cfg.resolution) != 3 or any(int(v) <= 0 for v in cfg.resolution):
            raise ValueError(f"remote: resolution must be [n_frames, H, W], got {cfg.resolution}")
        if cfg.image_format not in ("png", "jpeg") or cfg.depth_encoding not in ("f32", "png16"):
            raise ValueError("remote: image_format must be png|jpeg and depth_encoding f32|png16")
        self.base_url = url
        headers = {"Accept": "application/octet-stream, application/json"}
        if cfg.token_file:
            headers["Authorization"] = "Bearer " + read_token_file(cfg.token_file)
        self._httpx = httpx
        # trust_env=False: no proxy or netrc from the environment; redirects are not followed.
        self._client = httpx.Client(base_url=url, headers=headers, trust_env=False,
                                    follow_redirects=False,
                                    limits=httpx.Limits(max_connections=8, max_keepalive_connections=8))
        self._is_oracle = False
        self._server_backend = "unknown"

    # ---- protocol attributes
    @property
    def is_oracle(self) -> bool:
        """The server backend's oracle flag, as last reported (False until a reply says otherwise)."""
        return self._is_oracle

    def close(self) -> None:
        self._client.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # ---- helpers
    def _timeout(self, remaining: float):
        r = max(remaining, 1e-3)
        return self._httpx.Timeout(r, connect=min(float(self.config.connect_timeout_s), r))

    def _send(self, method: str, path: str, deadline: float, body: bytes | None = None):
        """One attempt: (status, headers, body bytes). Raises _Retryable or WorldModelError."""
        httpx = self._httpx
        cap = int(self.config.max_response_bytes)
        try:
            kw = {"timeout": self._timeout(deadline - time.monotonic())}
            if body is not None:
                kw["content"] = body
                kw["headers"] = {"Content-Type": "application/json"}
            with self._client.stream(method, path, **kw) as r:
                cl = r.headers.get("content-length")
                if cl is not None and cl.isdigit() and int(cl) > cap:
                    raise WorldModelError(f"remote: response of {int(cl)} bytes exceeds "
                                          f"max_response_bytes={cap}")
                buf = bytearray()
                for chunk in r.iter_bytes():
                    buf += chunk
                    if len(buf) > cap:
                        raise WorldModelError(f"remote: response exceeds max_response_bytes={cap}")
                    if time.monotonic() > deadline:
                        raise WorldModelError(f"remote: deadline of {self.config.timeout_s} s passed "
                                              "while receiving the response")
                return r.status_code, r.headers, bytes(buf)
        except httpx.TimeoutException as e:
            if time.monotonic() >= deadline - 1e-3:
                raise WorldModelError(f"remote: no answer within the deadline of {self.config.timeout_s} s "
                                      f"({type(e).__name__})") from None
            raise _Retryable(f"{type(e).__name__}: {e}") from None
        except httpx.TransportError as e:
            raise _Retryable(f"{type(e).__name__}: {e or 'connection failed'}") from None
        except httpx.HTTPError as e:
            raise WorldModelError(f"remote: HTTP client error {type(e).__name__}: {e}") from None

    @staticmethod
    def _detail(data: bytes) -> str:
        try:
            d = json.loads(data.decode("utf-8"))
            text = d.get("detail", d) if isinstance(d, dict) else d
        except (ValueError, UnicodeDecodeError):
            text = data[:_MAX_DETAIL].decode("utf-8", "replace")
        return str(text)[:_MAX_DETAIL]

    def _call(self, method: str, path: str, body: bytes | None, deadline: float):
        """Attempts with bounded exponential backoff; (headers, body, attempts) of the 200 answer."""
        cfg = self.config
        last = "no attempt made"
        attempts = 0
        for attempt in range(int(cfg.retries) + 1):
            if time.monotonic() >= deadline:
                break
            attempts += 1
            try:
                status, headers, data = self._send(method, path, deadline, body)
            except _Retryable as e:
                last = f"connection error: {e}"
            else:
                if status == 200:
                    return headers, data, attempts
                detail = self._detail(data)
                if status < 500:
                    raise WorldModelError(f"remote: the service refused the request (HTTP {status}): {detail}")
                last = f"HTTP {status}: {detail}"
            if attempt < int(cfg.retries):
                pause = float(cfg.backoff_s) * (2.0 ** attempt)
                if time.monotonic() + pause >= deadline:
                    break
                time.sleep(pause)
        raise WorldModelError(f"remote: {self.base_url}{path} failed after {attempts} attempt(s) "
                              f"within {cfg.timeout_s} s: {last}")

    # ---- API
    def health(self) -> dict:
        deadline = time.monotonic() + min(float(self.config.timeout_s), 10.0)
        headers, data, _ = self._call("GET", "/health", None, deadline)
        try:
            doc = json.loads(data.decode("utf-8"))
        except (ValueError, UnicodeDecodeError) as e:
            raise WorldModelError(f"remote: /health did not answer JSON: {e}") from None
        if not isinstance(doc, dict):
            raise WorldModelError("remote: /health did not answer a JSON object")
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


def _ascii(text: str, limit: int = 200) -> str:
    return "".join(c if 32 <= ord(c) < 127 else "?" for c in str(text))[:limit]


class _ServiceState:
    def __init__(self, backend, cfg: ServiceConfig):
        self.backend = backend
        self.cfg = cfg
        self.slots = asyncio.Semaphore(max(1, int(cfg.max_concurrency)))
        self.admitted = 0
        self.counters = {"requests": 0, "ok": 0, "client_errors": 0, "backend_errors": 0,
                         "busy": 0, "timeouts": 0}


def _call_in_thread(fn, arg, on_done) -> "asyncio.Future":
    """Runs fn(arg) in a daemon thread (a hung backend never blocks interpreter exit); the returned
    future settles on the event loop, where ``on_done()`` is called once the thread has finished."""
    loop = asyncio.get_running_loop()
    fut = loop.create_future()

    def target():
        try:
            res, err = fn(arg), None
        except BaseException as e:  # noqa: BLE001 - handed to the awaiting request
            res, err = None, e

        def settle():
            on_done()
            if not fut.done():
                if err is None:
                    fut.set_result(res)
                else:
                    fut.set_exception(err)

        try:
            loop.call_soon_threadsafe(settle)
        except RuntimeError:  # the loop has closed (service shut down): nothing to report to
            pass

    # Mark a late exception (after a 504) as retrieved, so asyncio does not log it at exit.
    fut.add_done_callback(lambda f: f.cancelled() or f.exception())
    threading.Thread(target=target, name="world-model-call", daemon=True).start()
    return fut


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
    from fastapi.responses import JSONResponse, Response
    from starlette.requests import ClientDisconnect

    from systems.gaussians import gaussians_problems
    from systems.imagination.world_models import flashworld_format as fw

    cfg = config or ServiceConfig()
    st = _ServiceState(backend, cfg)
    limits = fw.RequestLimits(max_cameras=int(cfg.max_cameras), max_extent_m=float(cfg.max_extent_m),
                              require_depth=bool(getattr(backend, "needs_depth", True)),
                              require_pose=bool(getattr(backend, "needs_world_pose", True)))
    token = cfg.token.encode("utf-8") if cfg.token else None
    backend_name = _ascii(getattr(backend, "name", type(backend).__name__))
    backend_oracle = bool(getattr(backend, "is_oracle", False))
    app = FastAPI(title="Schrödinger's Navigator world-model service", version=SERVICE_VERSION,
                  docs_url=None, redoc_url=None, openapi_url=None)

    def error(status: int, detail: str, headers: dict | None = None):
        if 400 <= status < 500:
            st.counters["client_errors"] += 1
        return JSONResponse({"detail": str(detail)[:_MAX_DETAIL]}, status_code=status, headers=headers)

    def check_auth(request: Request):
        if token is None:
            return None
        auth = request.headers.get("authorization")
        if not auth:
            return error(401, "missing bearer token", {"WWW-Authenticate": "Bearer"})
        scheme, _, cred = auth.partition(" ")
        if scheme.lower() != "bearer" or not hmac.compare_digest(cred.strip().encode("utf-8", "replace"), token):
            return error(403, "invalid bearer token")
        return None

    async def read_body(request: Request):
        cl = request.headers.get("content-length")
        if cl is not None:
            if not cl.strip().isdigit():
                return None, error(400, "invalid Content-Length")
            if int(cl) > cfg.max_request_bytes:
                return None, error(413, f"request body of {int(cl)} bytes exceeds {cfg.max_request_bytes}")
        chunks, size = [], 0

        async def pull():
            nonlocal size
            async for chunk in request.stream():
                size += len(chunk)
                if size > cfg.max_request_bytes:
                    return False
                chunks.append(chunk)
            return True

        try:
            ok = await asyncio.wait_for(pull(), timeout=cfg.body_timeout_s)
        except asyncio.TimeoutError:
            return None, error(408, f"request body not received within {cfg.body_timeout_s} s")
        except ClientDisconnect:
            return None, error(400, "client disconnected while sending the body")
        if not ok:
            return None, error(413, f"request body exceeds {cfg.max_request_bytes} bytes")
        return b"".join(chunks), None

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

    @app.get("/health")
    async def health(request: Request):
        denied = check_auth(request)
        if denied is not None:
            return denied
        return {"status": "ok", "api": API_NAME, "version": SERVICE_VERSION, "backend": backend_name,
                "is_oracle": backend_oracle, "response_frame": "What_opengl",
                "max_request_bytes": cfg.max_request_bytes, "max_cameras": cfg.max_cameras,
                "max_concurrency": cfg.max_concurrency, "max_queue": cfg.max_queue,
                "backend_timeout_s": cfg.backend_timeout_s, "in_flight": st.admitted,
                "counters": dict(st.counters)}

    @app.post("/imagine")
    async def imagine(request: Request):
        st.counters["requests"] += 1
        denied = check_auth(request)
        if denied is not None:
            return denied
        ctype = request.headers.get("content-type", "application/json").split(";")[0].strip().lower()
        if ctype != "application/json":
            return error(415, f"Content-Type must be application/json, got {ctype!r}")
        if st.admitted >= cfg.max_concurrency + cfg.max_queue:
            st.counters["busy"] += 1
            return JSONResponse({"detail": "service busy: queue full"}, status_code=503,
                                headers={"Retry-After": "1"})
        st.admitted += 1
        try:
            body, err = await read_body(request)
            if err is not None:
                return err
            try:
                decoded = await asyncio.to_thread(fw.decode_request, body, limits)
            except fw.RequestError as e:
                return error(e.status, str(e))
            except Exception as e:  # noqa: BLE001 - a malformed body must never give a 500
                return error(400, f"malformed request ({type(e).__name__}: {e})")
            try:
                await asyncio.wait_for(st.slots.acquire(), timeout=cfg.queue_timeout_s)
            except asyncio.TimeoutError:
                st.counters["busy"] += 1
                return JSONResponse({"detail": f"service busy: no backend slot within {cfg.queue_timeout_s} s"},
                                    status_code=503, headers={"Retry-After": "1"})
            try:
                fut = _call_in_thread(run_backend, decoded, st.slots.release)  # the slot follows the thread
            except BaseException:
                st.slots.release()
                raise
            try:
                data, headers = await asyncio.wait_for(asyncio.shield(fut), timeout=cfg.backend_timeout_s)
            except asyncio.TimeoutError:
                st.counters["timeouts"] += 1
                return JSONResponse({"detail": f"backend {backend_name!r} did not answer within "
                                               f"{cfg.backend_timeout_s} s"}, status_code=504)
            except Exception as e:  # noqa: BLE001 - backend failures are reported, never hang
                st.counters["backend_errors"] += 1
                return error(500, f"backend {backend_name!r} failed: {type(e).__name__}: {e}")
            st.counters["ok"] += 1
            return Response(content=data, media_type="application/octet-stream", headers=headers)
        finally:
            st.admitted -= 1

    app.state.world_model_state = st
    return app


class ServerThread:
    """Runs an app with uvicorn in a background thread on 127.0.0.1 (port 0 = ephemeral).

        with ServerThread(create_app(backend)) as srv:
            RemoteWorldModel(RemoteConfig(base_url=srv.base_url))
    """

    def __init__(self, app, host: str = "127.0.0.1", port: int = 0, startup_timeout_s: float = 15.0):
        import uvicorn

        self._config = uvicorn.Config(app, host=host, port=port, log_level="warning", access_log=False,
                                      lifespan="off", ws="none", timeout_graceful_shutdown=2)
        self._server = uvicorn.Server(self._config)
        self._thread = threading.Thread(target=self._server.run, name="world-model-service", daemon=True)
        self._startup_timeout_s = startup_timeout_s
        self.host = host
        self.port = None

    @property
    def base_url(self) -> str:
        return f"http://{self.host}:{self.port}"

    def __enter__(self):
        self._thread.start()
        t_end = time.monotonic() + self._startup_timeout_s
        while not self._server.started:
            if not self._thread.is_alive() or time.monotonic() > t_end:
                self._server.should_exit = True
                raise RuntimeError("world-model service did not start")
            time.sleep(0.01)
        self.port = self._server.servers[0].sockets[0].getsockname()[1]
        return self

    def __exit__(self, *exc):
        self._server.should_exit = True
        self._thread.join(timeout=10.0)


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
