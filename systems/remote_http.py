"""HTTP plumbing shared by this project's model services and their clients.

Two services use it: the world-model service (systems/imagination/world_models/remote.py,
scripts/serve_world_model.py) and the segmenter service (systems/perception/remote_segmenter.py,
scripts/serve_segmenter.py). Both follow the same conventions, which live here once:

* client (:class:`RetryingClient`): one pooled httpx client, no proxy / netrc from the environment,
  no redirects; one overall deadline per call; bounded exponential backoff only after connection
  errors and HTTP 5xx (a 4xx is final); a response size cap; every failure is the caller's
  error class with the reason.
* service (:class:`ServiceGuard`): bearer token (constant-time compare, 401 / 403), 415 for a
  wrong Content-Type, 413 before reading an oversized body (Content-Length) or as soon as the
  streamed body passes the limit, 408 for a slow sender, bounded admission (503 when the queue is
  full or no backend slot frees in time), the backend call in a daemon thread (504 past its
  timeout; the slot stays taken until the thread returns, so a hung backend never piles up
  threads), a malformed body is a 4xx and never a 500; counters for /health.
* :class:`ServerThread`: uvicorn in a background thread on loopback (tests, benchmarks).

This module imports neither drake nor torch (a GPU server runs a service in its own environment);
httpx / fastapi / uvicorn (the optional ``remote`` extra) are imported only when used.
"""

import asyncio
import hmac
import ipaddress
import json
import math
import threading
import time

MAX_DETAIL = 500  # characters of an error message passed on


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


def is_loopback(host: str) -> bool:
    """True for "localhost" and loopback addresses (127.0.0.0/8, ::1)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def ascii_text(text: str, limit: int = 200) -> str:
    """Printable ASCII only (safe in an HTTP header), at most ``limit`` characters."""
    return "".join(c if 32 <= ord(c) < 127 else "?" for c in str(text))[:limit]


# ==================================================================================== client


def check_client_config(name: str, cfg) -> str:
    """Validates the fields every client config shares (base_url, timeout_s, retries, backoff_s,
    max_response_bytes, max_request_bytes); returns base_url without a trailing '/'."""
    url = str(cfg.base_url).rstrip("/")
    if not (url.startswith("http://") or url.startswith("https://")):
        raise ValueError(f"{name}: base_url must start with http:// or https://, got {cfg.base_url!r}")
    if not (cfg.timeout_s > 0 and math.isfinite(cfg.timeout_s)):
        raise ValueError(f"{name}: timeout_s must be > 0, got {cfg.timeout_s}")
    if not (0 <= int(cfg.retries) <= 10):
        raise ValueError(f"{name}: retries must be in [0, 10], got {cfg.retries}")
    if not (cfg.backoff_s >= 0 and math.isfinite(cfg.backoff_s)):
        raise ValueError(f"{name}: backoff_s must be >= 0, got {cfg.backoff_s}")
    if cfg.max_response_bytes <= 0 or cfg.max_request_bytes <= 0:
        raise ValueError(f"{name}: max_response_bytes and max_request_bytes must be > 0")
    return url


class _Retryable(Exception):
    pass


class RetryingClient:
    """A client of one service: ``call(method, path, body, deadline)`` -> (headers, body, attempts).

    ``cfg`` has base_url, token_file, timeout_s, retries, backoff_s, max_response_bytes,
    max_request_bytes, connect_timeout_s; ``error_cls`` is raised for every failure, its message
    starting with ``name``. Thread-safe (one pooled httpx client).
    """

    def __init__(self, cfg, *, name: str, error_cls: type, accept: str = "application/json"):
        try:
            import httpx
        except ImportError as e:  # pragma: no cover - depends on the installed extras
            raise ValueError(f"{name} needs httpx (pip install '.[remote]')") from e
        self.base_url = check_client_config(name, cfg)
        self.config = cfg
        self.name = name
        self.error_cls = error_cls
        headers = {"Accept": accept}
        if cfg.token_file:
            headers["Authorization"] = "Bearer " + read_token_file(cfg.token_file)
        self._httpx = httpx
        # trust_env=False: no proxy or netrc from the environment; redirects are not followed.
        self._client = httpx.Client(base_url=self.base_url, headers=headers, trust_env=False,
                                    follow_redirects=False,
                                    limits=httpx.Limits(max_connections=8, max_keepalive_connections=8))

    def close(self) -> None:
        self._client.close()

    def _timeout(self, remaining: float):
        r = max(remaining, 1e-3)
        return self._httpx.Timeout(r, connect=min(float(self.config.connect_timeout_s), r))

    def send(self, method: str, path: str, deadline: float, body: bytes | None = None):
        """One attempt: (status, headers, body bytes). Raises _Retryable or error_cls."""
        httpx, err, name = self._httpx, self.error_cls, self.name
        cap = int(self.config.max_response_bytes)
        try:
            kw = {"timeout": self._timeout(deadline - time.monotonic())}
            if body is not None:
                kw["content"] = body
                kw["headers"] = {"Content-Type": "application/json"}
            with self._client.stream(method, path, **kw) as r:
                cl = r.headers.get("content-length")
                if cl is not None and cl.isdigit() and int(cl) > cap:
                    raise err(f"{name}: response of {int(cl)} bytes exceeds max_response_bytes={cap}")
                buf = bytearray()
                for chunk in r.iter_bytes():
                    buf += chunk
                    if len(buf) > cap:
                        raise err(f"{name}: response exceeds max_response_bytes={cap}")
                    if time.monotonic() > deadline:
                        raise err(f"{name}: deadline of {self.config.timeout_s} s passed "
                                  "while receiving the response")
                return r.status_code, r.headers, bytes(buf)
        except httpx.TimeoutException as e:
            if time.monotonic() >= deadline - 1e-3:
                raise err(f"{name}: no answer within the deadline of {self.config.timeout_s} s "
                          f"({type(e).__name__})") from None
            raise _Retryable(f"{type(e).__name__}: {e}") from None
        except httpx.TransportError as e:
            raise _Retryable(f"{type(e).__name__}: {e or 'connection failed'}") from None
        except httpx.HTTPError as e:
            raise err(f"{name}: HTTP client error {type(e).__name__}: {e}") from None

    @staticmethod
    def detail(data: bytes) -> str:
        """The ``detail`` of a JSON error body (or the body's start), at most MAX_DETAIL characters."""
        try:
            d = json.loads(data.decode("utf-8"))
            text = d.get("detail", d) if isinstance(d, dict) else d
        except (ValueError, UnicodeDecodeError):
            text = data[:MAX_DETAIL].decode("utf-8", "replace")
        return str(text)[:MAX_DETAIL]

    def call(self, method: str, path: str, body: bytes | None, deadline: float):
        """Attempts with bounded exponential backoff; (headers, body, attempts) of the 200 answer."""
        cfg, err, name = self.config, self.error_cls, self.name
        last = "no attempt made"
        attempts = 0
        for attempt in range(int(cfg.retries) + 1):
            if time.monotonic() >= deadline:
                break
            attempts += 1
            try:
                status, headers, data = self.send(method, path, deadline, body)
            except _Retryable as e:
                last = f"connection error: {e}"
            else:
                if status == 200:
                    return headers, data, attempts
                detail = self.detail(data)
                if status < 500:
                    raise err(f"{name}: the service refused the request (HTTP {status}): {detail}")
                last = f"HTTP {status}: {detail}"
            if attempt < int(cfg.retries):
                pause = float(cfg.backoff_s) * (2.0 ** attempt)
                if time.monotonic() + pause >= deadline:
                    break
                time.sleep(pause)
        raise err(f"{name}: {self.base_url}{path} failed after {attempts} attempt(s) "
                  f"within {cfg.timeout_s} s: {last}")

    def get_json(self, path: str, timeout_s: float = 10.0) -> dict:
        """GET ``path`` and parse a JSON object (e.g. /health)."""
        deadline = time.monotonic() + min(float(self.config.timeout_s), timeout_s)
        _, data, _ = self.call("GET", path, None, deadline)
        try:
            doc = json.loads(data.decode("utf-8"))
        except (ValueError, UnicodeDecodeError) as e:
            raise self.error_cls(f"{self.name}: {path} did not answer JSON: {e}") from None
        if not isinstance(doc, dict):
            raise self.error_cls(f"{self.name}: {path} did not answer a JSON object")
        return doc


class ClientOwner:
    """``close()`` and the context manager for a client class holding a RetryingClient in ``self._http``."""

    def close(self) -> None:
        self._http.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# ==================================================================================== service


def call_in_thread(fn, arg, on_done, thread_name: str = "service-call") -> "asyncio.Future":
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
    threading.Thread(target=target, name=thread_name, daemon=True).start()
    return fut


class ServiceGuard:
    """The request path every service shares, around its own decode / run / respond steps.

    ``cfg`` has token, max_request_bytes, body_timeout_s, max_concurrency, max_queue,
    queue_timeout_s, backend_timeout_s (the services' ServiceConfig dataclasses). Must be built
    where fastapi is importable. ``counters`` feed /health.
    """

    def __init__(self, cfg, backend_name: str, thread_name: str = "service-call"):
        from fastapi.responses import JSONResponse

        self._json = JSONResponse
        self.cfg = cfg
        self.backend_name = backend_name
        self.thread_name = thread_name
        self.token = cfg.token.encode("utf-8") if cfg.token else None
        self.slots = asyncio.Semaphore(max(1, int(cfg.max_concurrency)))
        self.admitted = 0
        self.counters = {"requests": 0, "ok": 0, "client_errors": 0, "backend_errors": 0,
                         "busy": 0, "timeouts": 0}

    def error(self, status: int, detail: str, headers: dict | None = None):
        if 400 <= status < 500:
            self.counters["client_errors"] += 1
        return self._json({"detail": str(detail)[:MAX_DETAIL]}, status_code=status, headers=headers)

    def check_auth(self, request):
        """None if the request may pass, else the 401 / 403 response."""
        if self.token is None:
            return None
        auth = request.headers.get("authorization")
        if not auth:
            return self.error(401, "missing bearer token", {"WWW-Authenticate": "Bearer"})
        scheme, _, cred = auth.partition(" ")
        if scheme.lower() != "bearer" or not hmac.compare_digest(cred.strip().encode("utf-8", "replace"),
                                                                 self.token):
            return self.error(403, "invalid bearer token")
        return None

    async def read_body(self, request):
        """(body, None) or (None, the 4xx response): 413 oversize, 408 slow sender, 400."""
        from starlette.requests import ClientDisconnect

        cfg = self.cfg
        cl = request.headers.get("content-length")
        if cl is not None:
            if not cl.strip().isdigit():
                return None, self.error(400, "invalid Content-Length")
            if int(cl) > cfg.max_request_bytes:
                return None, self.error(413, f"request body of {int(cl)} bytes exceeds {cfg.max_request_bytes}")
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
            return None, self.error(408, f"request body not received within {cfg.body_timeout_s} s")
        except ClientDisconnect:
            return None, self.error(400, "client disconnected while sending the body")
        if not ok:
            return None, self.error(413, f"request body exceeds {cfg.max_request_bytes} bytes")
        return b"".join(chunks), None

    def add_health(self, app, **extra) -> None:
        """``GET /health`` on ``app`` (behind the token): status, backend, limits, counters + ``extra``."""
        from fastapi import Request

        cfg = self.cfg

        async def health(request: Request):
            denied = self.check_auth(request)
            if denied is not None:
                return denied
            return {"status": "ok", **extra, "backend": self.backend_name,
                    "max_request_bytes": cfg.max_request_bytes, "max_concurrency": cfg.max_concurrency,
                    "max_queue": cfg.max_queue, "backend_timeout_s": cfg.backend_timeout_s,
                    "in_flight": self.admitted, "counters": dict(self.counters)}

        app.add_api_route("/health", health, methods=["GET"])

    def busy(self, detail: str):
        self.counters["busy"] += 1
        return self._json({"detail": detail}, status_code=503, headers={"Retry-After": "1"})

    async def handle(self, request, decode, run, respond):
        """auth -> JSON Content-Type -> admission -> body -> ``decode(body)`` (a thread; an
        exception with an int ``status`` in 4xx gives that status, any other 400) -> backend slot
        -> ``run(decoded)`` (a daemon thread, backend timeout) -> ``respond(result)``."""
        cfg = self.cfg
        self.counters["requests"] += 1
        denied = self.check_auth(request)
        if denied is not None:
            return denied
        ctype = request.headers.get("content-type", "application/json").split(";")[0].strip().lower()
        if ctype != "application/json":
            return self.error(415, f"Content-Type must be application/json, got {ctype!r}")
        if self.admitted >= cfg.max_concurrency + cfg.max_queue:
            return self.busy("service busy: queue full")
        self.admitted += 1
        try:
            body, err = await self.read_body(request)
            if err is not None:
                return err
            try:
                decoded = await asyncio.to_thread(decode, body)
            except Exception as e:  # noqa: BLE001 - a malformed body must never give a 500
                status = getattr(e, "status", None)
                if isinstance(status, int) and 400 <= status < 500:
                    return self.error(status, str(e))
                return self.error(400, f"malformed request ({type(e).__name__}: {e})")
            try:
                await asyncio.wait_for(self.slots.acquire(), timeout=cfg.queue_timeout_s)
            except asyncio.TimeoutError:
                return self.busy(f"service busy: no backend slot within {cfg.queue_timeout_s} s")
            try:  # the slot follows the thread
                fut = call_in_thread(run, decoded, self.slots.release, self.thread_name)
            except BaseException:
                self.slots.release()
                raise
            try:
                result = await asyncio.wait_for(asyncio.shield(fut), timeout=cfg.backend_timeout_s)
            except asyncio.TimeoutError:
                self.counters["timeouts"] += 1
                return self._json({"detail": f"backend {self.backend_name!r} did not answer within "
                                             f"{cfg.backend_timeout_s} s"}, status_code=504)
            except Exception as e:  # noqa: BLE001 - backend failures are reported, never hang
                self.counters["backend_errors"] += 1
                return self.error(500, f"backend {self.backend_name!r} failed: {type(e).__name__}: {e}")
            self.counters["ok"] += 1
            return respond(result)
        finally:
            self.admitted -= 1


class ServerThread:
    """Runs an app with uvicorn in a background thread on 127.0.0.1 (port 0 = ephemeral).

        with ServerThread(create_app(backend)) as srv:
            RemoteWorldModel(RemoteConfig(base_url=srv.base_url))
    """

    def __init__(self, app, host: str = "127.0.0.1", port: int = 0, startup_timeout_s: float = 15.0,
                 name: str = "model-service"):
        import uvicorn

        self._config = uvicorn.Config(app, host=host, port=port, log_level="warning", access_log=False,
                                      lifespan="off", ws="none", timeout_graceful_shutdown=2)
        self._server = uvicorn.Server(self._config)
        self._thread = threading.Thread(target=self._server.run, name=name, daemon=True)
        self._startup_timeout_s = startup_timeout_s
        self._name = name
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
                raise RuntimeError(f"{self._name} did not start")
            time.sleep(0.01)
        self.port = self._server.servers[0].sockets[0].getsockname()[1]
        return self

    def __exit__(self, *exc):
        self._server.should_exit = True
        self._thread.join(timeout=10.0)


# ==================================================================================== command line


def add_service_arguments(ap, defaults, port: int) -> None:
    """The serve scripts' shared options (bind, token, limits); ``defaults`` is a service config."""
    ap.add_argument("--host", default="127.0.0.1", help="bind address (default 127.0.0.1, loopback only)")
    ap.add_argument("--port", type=int, default=port)
    ap.add_argument("--token-file", help="file whose first line is the bearer token clients must send")
    ap.add_argument("--insecure-no-token", action="store_true",
                    help="allow a non-loopback --host without a token (not recommended)")
    ap.add_argument("--max-request-mb", type=float, default=defaults.max_request_bytes / 2**20)
    ap.add_argument("--max-concurrency", type=int, default=defaults.max_concurrency)
    ap.add_argument("--max-queue", type=int, default=defaults.max_queue)
    ap.add_argument("--backend-timeout", type=float, default=defaults.backend_timeout_s, help="seconds -> 504")
    ap.add_argument("--queue-timeout", type=float, default=defaults.queue_timeout_s, help="seconds -> 503")
    ap.add_argument("--body-timeout", type=float, default=defaults.body_timeout_s, help="seconds -> 408")


def service_token(args) -> str | None:
    """The bearer token of --token-file (a warning on stderr if others can read it); ValueError for
    an unreadable file or a non-loopback --host without a token (unless --insecure-no-token)."""
    import os
    import stat
    import sys

    token = None
    if args.token_file:
        token = read_token_file(args.token_file)
        if os.stat(args.token_file).st_mode & (stat.S_IRGRP | stat.S_IROTH):
            print(f"warning: token file {args.token_file} is readable by group/others (chmod 600)", file=sys.stderr)
    if not is_loopback(args.host) and token is None and not args.insecure_no_token:
        raise ValueError(f"refusing to bind {args.host} without --token-file (use an SSH tunnel to 127.0.0.1, "
                         "or pass --insecure-no-token)")
    return token


def service_limits(args) -> dict:
    """The service-config fields the shared options set."""
    return dict(max_request_bytes=int(args.max_request_mb * 2**20), max_concurrency=args.max_concurrency,
                max_queue=args.max_queue, backend_timeout_s=args.backend_timeout,
                queue_timeout_s=args.queue_timeout, body_timeout_s=args.body_timeout)


def run_service(app, args, what: str, token: str | None) -> None:
    """Announces the service on stderr and runs it with uvicorn (blocks)."""
    import sys

    import uvicorn

    print(f"serving {what} on http://{args.host}:{args.port} {'with' if token else 'without'} bearer token",
          file=sys.stderr)
    uvicorn.run(app, host=args.host, port=args.port, log_level="info", access_log=False, lifespan="off")
