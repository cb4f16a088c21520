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
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from evaluation.cli import ArgumentParser, UsageError, check_file, fail, load_scenario_arg  # noqa: E402
from systems.remote_http import add_service_arguments, run_service, service_limits, service_token  # noqa: E402
from systems.remote_http import is_loopback as _is_loopback  # noqa: E402,F401 - tests call it

PROG = "serve_world_model.py"


def build_parser() -> argparse.ArgumentParser:
    from systems.imagination.world_models.remote import ServiceConfig

    d = ServiceConfig()
    ap = ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    ap.add_argument("--backend", default="layout", choices=("layout", "oracle", "noisy_oracle", "none"),
                    help="local backend to serve (oracle / noisy_oracle are simulation-only upper bounds)")
    ap.add_argument("--scenario", help="scenario YAML (required by --backend oracle / noisy_oracle)")
    ap.add_argument("--config", help="YAML file with the backend's config dataclass (optional)")
    ap.add_argument("--max-cameras", type=int, default=d.max_cameras)
    add_service_arguments(ap, d, port=8765)
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    from systems.imagination.world_models.registry import make_world_model
    from systems.imagination.world_models.remote import ServiceConfig, create_app

    if args.backend in ("oracle", "noisy_oracle") and not args.scenario:
        return fail(PROG, f"--backend {args.backend} needs --scenario FILE (it renders the true scene)")
    try:  # the files the arguments name, before anything is built (evaluation/cli.py: one line, exit 2)
        if args.scenario:
            load_scenario_arg(args.scenario)
        config = check_file(args.config, "--config file").read_text() if args.config else None
    except UsageError as e:
        return fail(PROG, e)
    try:
        token = service_token(args)
    except ValueError as e:
        return fail(PROG, e)
    try:
        backend = make_world_model(args.backend, config, scenario=args.scenario)
    except (ValueError, OSError) as e:
        return fail(PROG, f"cannot build backend {args.backend!r}: {e}")
    cfg = ServiceConfig(max_cameras=args.max_cameras, token=token, **service_limits(args))
    run_service(create_app(backend, cfg), args, f"world model {getattr(backend, 'name', args.backend)!r} "
                f"(is_oracle={bool(getattr(backend, 'is_oracle', False))})", token)
    return 0


if __name__ == "__main__":
    sys.exit(main())
