#!/usr/bin/env python3
"""Serves a segmenter over HTTP as open-vocabulary instances (issue 18; the `remote` segmenter's service).

    .venv/bin/python scripts/serve_segmenter.py --backend ground_truth [--port 8766]    # simulation only
    .venv/bin/python scripts/serve_segmenter.py --backend noisy --seed 3                 # simulation only
    .venv/bin/python scripts/serve_segmenter.py --backend torchscript --model seg.pt [--class-names a,b,c]
    .venv/bin/python scripts/serve_segmenter.py --backend-factory my_pkg.glee_adapter:make --host 0.0.0.0 --token-file ~/.snav_token

Endpoints: ``POST /segment`` (JSON: colour image, prompts, optional depth / labels -> instances:
label, score, RLE or PNG mask or box) and ``GET /health``. Binds 127.0.0.1 unless --host is given;
a non-loopback host needs --token-file (or the explicit --insecure-no-token). The simulated
backends (ground_truth, noisy) need the client's ``send_labels`` (the frame's ground truth).
``--backend-factory MODULE:CALLABLE`` serves a user's model: ``CALLABLE(config_text_or_None)``
returns an object with ``segment_instances(SegmentRequest) -> list[SegmentInstance]``
(systems/perception/remote_segmenter.py). The service logic is
``systems.perception.remote_segmenter.create_app``; this script only parses arguments.
"""

import argparse
import importlib
import os
import stat
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from evaluation.cli import ArgumentParser, UsageError, check_file, fail  # noqa: E402
from systems.remote_http import is_loopback  # noqa: E402

PROG = "serve_segmenter.py"
BACKENDS = ("ground_truth", "noisy", "torchscript")


def build_parser() -> argparse.ArgumentParser:
    from systems.perception.remote_segmenter import SegmenterServiceConfig

    d = SegmenterServiceConfig()
    ap = ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    ap.add_argument("--backend", default="ground_truth", choices=BACKENDS,
                    help="built-in backend (ground_truth / noisy are simulated: they need the client's labels)")
    ap.add_argument("--backend-factory", help="MODULE:CALLABLE returning a backend with segment_instances()")
    ap.add_argument("--config", help="YAML / text handed to --backend-factory, or a NoisySegmenterConfig YAML for --backend noisy")
    ap.add_argument("--model", help="TorchScript file (--backend torchscript)")
    ap.add_argument("--class-names", help="comma-separated class names (--backend torchscript; else the file's class_names.json)")
    ap.add_argument("--seed", type=int, default=0, help="--backend noisy: its seed")
    ap.add_argument("--host", default="127.0.0.1", help="bind address (default 127.0.0.1, loopback only)")
    ap.add_argument("--port", type=int, default=8766)
    ap.add_argument("--token-file", help="file whose first line is the bearer token clients must send")
    ap.add_argument("--insecure-no-token", action="store_true",
                    help="allow a non-loopback --host without a token (not recommended)")
    ap.add_argument("--max-request-mb", type=float, default=d.max_request_bytes / 2**20)
    ap.add_argument("--max-side", type=int, default=d.max_side)
    ap.add_argument("--max-instances", type=int, default=d.max_instances)
    ap.add_argument("--max-concurrency", type=int, default=d.max_concurrency)
    ap.add_argument("--max-queue", type=int, default=d.max_queue)
    ap.add_argument("--backend-timeout", type=float, default=d.backend_timeout_s, help="seconds -> 504")
    ap.add_argument("--queue-timeout", type=float, default=d.queue_timeout_s, help="seconds -> 503")
    ap.add_argument("--body-timeout", type=float, default=d.body_timeout_s, help="seconds -> 408")
    return ap


def make_backend(args, config_text: str | None):
    """The backend the arguments name (ValueError / OSError / ImportError if it cannot be built)."""
    from systems.perception import remote_segmenter as rs

    if args.backend_factory:
        mod, _, fn = args.backend_factory.partition(":")
        if not mod or not fn:
            raise ValueError("--backend-factory must be MODULE:CALLABLE")
        backend = getattr(importlib.import_module(mod), fn)(config_text)
        if not callable(getattr(backend, "segment_instances", None)):
            raise ValueError(f"{args.backend_factory} returned {type(backend).__name__}, which has no segment_instances()")
        return backend
    if args.backend == "torchscript":
        from systems.perception.torchscript_segmenter import TorchScriptSegmenter, TorchScriptSegmenterConfig

        names = [n.strip() for n in args.class_names.split(",")] if args.class_names else []
        return rs.SegmenterInstanceBackend(TorchScriptSegmenter(TorchScriptSegmenterConfig(
            model_path=args.model, class_names=names)))
    from systems.perception.segmentation import NoisySegmenterConfig, make_segmenter

    noisy_cfg = None
    if args.backend == "noisy" and config_text is not None:
        from pydrake.common.yaml import yaml_load_typed

        noisy_cfg = yaml_load_typed(schema=NoisySegmenterConfig, data=config_text)
    return rs.SimulatedInstanceBackend(make_segmenter(args.backend, config=noisy_cfg, seed=args.seed))


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    from systems.perception.remote_segmenter import SegmenterServiceConfig, create_app
    from systems.remote_http import read_token_file

    if args.backend == "torchscript" and not args.backend_factory and not args.model:
        return fail(PROG, "--backend torchscript needs --model FILE")
    try:  # the files the arguments name, before anything is built (evaluation/cli.py: one line, exit 2)
        if args.model and not args.backend_factory:
            check_file(args.model, "--model file")
        config = check_file(args.config, "--config file").read_text() if args.config else None
    except UsageError as e:
        return fail(PROG, e)
    token = None
    if args.token_file:
        try:
            token = read_token_file(args.token_file)
        except ValueError as e:
            return fail(PROG, e)
        if os.stat(args.token_file).st_mode & (stat.S_IRGRP | stat.S_IROTH):
            print(f"warning: token file {args.token_file} is readable by group/others (chmod 600)", file=sys.stderr)
    if not is_loopback(args.host) and token is None and not args.insecure_no_token:
        return fail(PROG, f"refusing to bind {args.host} without --token-file (use an SSH tunnel to 127.0.0.1, "
                    "or pass --insecure-no-token)")
    try:
        backend = make_backend(args, config)
    except (ValueError, OSError, ImportError, AttributeError, RuntimeError) as e:
        return fail(PROG, f"cannot build the backend: {e}")
    cfg = SegmenterServiceConfig(max_request_bytes=int(args.max_request_mb * 2**20), max_side=args.max_side,
                                 max_instances=args.max_instances, max_concurrency=args.max_concurrency,
                                 max_queue=args.max_queue, backend_timeout_s=args.backend_timeout,
                                 queue_timeout_s=args.queue_timeout, body_timeout_s=args.body_timeout, token=token)
    app = create_app(backend, cfg)
    import uvicorn

    print(f"serving segmenter {getattr(backend, 'name', type(backend).__name__)!r} "
          f"(simulated={bool(getattr(backend, 'is_simulated', False))}) on http://{args.host}:{args.port} "
          f"{'with' if token else 'without'} bearer token", file=sys.stderr)
    uvicorn.run(app, host=args.host, port=args.port, log_level="info", access_log=False, lifespan="off")
    return 0


if __name__ == "__main__":
    sys.exit(main())
