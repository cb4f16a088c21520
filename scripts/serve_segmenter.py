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
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from evaluation.cli import ArgumentParser, UsageError, check_file, fail  # noqa: E402
from systems.remote_http import add_service_arguments, run_service, service_limits, service_token  # noqa: E402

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
    ap.add_argument("--max-side", type=int, default=d.max_side)
    ap.add_argument("--max-instances", type=int, default=d.max_instances)
    add_service_arguments(ap, d, port=8766)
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

    if args.backend == "torchscript" and not args.backend_factory and not args.model:
        return fail(PROG, "--backend torchscript needs --model FILE")
    try:  # the files the arguments name, before anything is built (evaluation/cli.py: one line, exit 2)
        if args.model and not args.backend_factory:
            check_file(args.model, "--model file")
        config = check_file(args.config, "--config file").read_text() if args.config else None
    except UsageError as e:
        return fail(PROG, e)
    try:
        token = service_token(args)
    except ValueError as e:
        return fail(PROG, e)
    try:
        backend = make_backend(args, config)
    except (ValueError, OSError, ImportError, AttributeError, RuntimeError) as e:
        return fail(PROG, f"cannot build the backend: {e}")
    cfg = SegmenterServiceConfig(max_side=args.max_side, max_instances=args.max_instances, token=token,
                                 **service_limits(args))
    run_service(create_app(backend, cfg), args, f"segmenter {getattr(backend, 'name', type(backend).__name__)!r} "
                f"(simulated={bool(getattr(backend, 'is_simulated', False))})", token)
    return 0


if __name__ == "__main__":
    sys.exit(main())
