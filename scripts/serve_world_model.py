#!/usr/bin/env python3
"""Serves a world-model backend over HTTP in FlashWorld's request format (DESIGN §8, paper App. G).

    .venv/bin/python scripts/serve_world_model.py --backend layout [--port 8765]
    .venv/bin/python scripts/serve_world_model.py --backend oracle --scenario scenes/builtin/cat_behind_sofa.yaml
    .venv/bin/python scripts/serve_world_model.py --backend layout --host 0.0.0.0 --token-file ~/.snav_token

Endpoints: ``POST /imagine`` (FlashWorld JSON -> FlashWorld-layout 3DGS PLY in camera 0's OpenGL
frame, application/octet-stream) and ``GET /health``. Binds 127.0.0.1 unless --host is given; a
non-loopback host needs --token-file (or the explicit --insecure-no-token). The client is the
``remote`` backend (systems/imagination/world_models/remote.py, RemoteConfig.base_url). The service logic is
``systems.imagination.world_models.remote.create_app``; this script only parses arguments.
"""

import argparse
import os
import stat
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from evaluation.cli import ArgumentParser, UsageError, check_file, fail, load_scenario_arg  # noqa: E402
from systems.remote_http import is_loopback as _is_loopback  # noqa: E402

PROG = "serve_world_model.py"


def build_parser() -> argparse.ArgumentParser:
    from systems.imagination.world_models.remote import ServiceConfig

    d = ServiceConfig()
    ap = ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    ap.add_argument("--backend", default="layout", choices=("layout", "oracle", "noisy_oracle", "none"),
                    help="local backend to serve (oracle / noisy_oracle are simulation-only upper bounds)")
    ap.add_argument("--scenario", help="scenario YAML (required by --backend oracle / noisy_oracle)")
    ap.add_argument("--config", help="YAML file with the backend's config dataclass (optional)")
    ap.add_argument("--host", default="127.0.0.1", help="bind address (default 127.0.0.1, loopback only)")
    ap.add_argument("--port", type=int, default=8765)
    ap.add_argument("--token-file", help="file whose first line is the bearer token clients must send")
    ap.add_argument("--insecure-no-token", action="store_true",
                    help="allow a non-loopback --host without a token (not recommended)")
    ap.add_argument("--max-request-mb", type=float, default=d.max_request_bytes / 2**20)
    ap.add_argument("--max-cameras", type=int, default=d.max_cameras)
    ap.add_argument("--max-concurrency", type=int, default=d.max_concurrency)
    ap.add_argument("--max-queue", type=int, default=d.max_queue)
    ap.add_argument("--backend-timeout", type=float, default=d.backend_timeout_s, help="seconds -> 504")
    ap.add_argument("--queue-timeout", type=float, default=d.queue_timeout_s, help="seconds -> 503")
    ap.add_argument("--body-timeout", type=float, default=d.body_timeout_s, help="seconds -> 408")
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    from systems.imagination.world_models.registry import make_world_model
    from systems.imagination.world_models.remote import ServiceConfig, create_app, read_token_file

    if args.backend in ("oracle", "noisy_oracle") and not args.scenario:
        return fail(PROG, f"--backend {args.backend} needs --scenario FILE (it renders the true scene)")
    try:  # the files the arguments name, before anything is built (evaluation/cli.py: one line, exit 2)
        if args.scenario:
            load_scenario_arg(args.scenario)
        config = check_file(args.config, "--config file").read_text() if args.config else None
    except UsageError as e:
        return fail(PROG, e)
    token = None
    if args.token_file:
        try:
            token = read_token_file(args.token_file)
        except ValueError as e:
            return fail(PROG, e)
        mode = os.stat(args.token_file).st_mode
        if mode & (stat.S_IRGRP | stat.S_IROTH):
            print(f"warning: token file {args.token_file} is readable by group/others (chmod 600)",
                  file=sys.stderr)
    if not _is_loopback(args.host) and token is None and not args.insecure_no_token:
        return fail(PROG, f"refusing to bind {args.host} without --token-file (use an SSH tunnel to 127.0.0.1, "
                    "or pass --insecure-no-token)")
    try:
        backend = make_world_model(args.backend, config, scenario=args.scenario)
    except (ValueError, OSError) as e:
        return fail(PROG, f"cannot build backend {args.backend!r}: {e}")
    cfg = ServiceConfig(max_request_bytes=int(args.max_request_mb * 2**20), max_cameras=args.max_cameras,
                        max_concurrency=args.max_concurrency, max_queue=args.max_queue,
                        backend_timeout_s=args.backend_timeout, queue_timeout_s=args.queue_timeout,
                        body_timeout_s=args.body_timeout, token=token)
    app = create_app(backend, cfg)
    import uvicorn

    print(f"serving world model {getattr(backend, 'name', args.backend)!r} "
          f"(is_oracle={bool(getattr(backend, 'is_oracle', False))}) on http://{args.host}:{args.port} "
          f"{'with' if token else 'without'} bearer token", file=sys.stderr)
    uvicorn.run(app, host=args.host, port=args.port, log_level="info", access_log=False, lifespan="off")
    return 0


if __name__ == "__main__":
    sys.exit(main())
