"""``tracegen serve``: load a checkpoint once and answer predict / plan requests over HTTP."""

from __future__ import annotations

import argparse
import os

from tracegen.commands.common import add_device, add_set

TOKEN_ENV = "TRACEGEN_TOKEN"


def configure(parser: argparse.ArgumentParser) -> None:
    from tracegen.serve.config import BatchingConfig, Limits, ServeConfig

    d, b, lim = ServeConfig(), BatchingConfig(), Limits()
    parser.add_argument(
        "--checkpoint", required=True, help="checkpoint folder (config.json + model.safetensors) or Hub id"
    )
    parser.add_argument("--host", default=d.host, help=f"address to listen on (default {d.host}, loopback)")
    parser.add_argument(
        "--port", type=int, default=d.port, help=f"port (default {d.port}; 0 = any free port)"
    )
    add_device(parser, "the model", default=d.device)
    parser.add_argument(
        "--token",
        default=None,
        help=f"bearer token clients must send; required off loopback (default: ${TOKEN_ENV}: safer)",
    )
    parser.add_argument("--max-batch", type=int, default=b.max_batch, help="largest dynamic batch (1 = off)")
    parser.add_argument(
        "--max-wait-ms",
        type=float,
        default=1000 * b.max_wait_s,
        help="how long a request waits for batch mates",
    )
    parser.add_argument(
        "--timeout",
        type=float,
        default=lim.request_timeout_s,
        help="seconds one request may take (504 beyond)",
    )
    parser.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: torch's default)")
    add_set(parser, "autocast_bf16=false", "model config override after loading")
    parser.add_argument("--log-level", default="info", choices=("debug", "info", "warning", "error"))


def run(args: argparse.Namespace) -> int:
    import logging
    from dataclasses import replace

    from tracegen.serve.config import BatchingConfig, Limits, ServeConfig
    from tracegen.serve.server import serve

    logging.basicConfig(level=getattr(logging, args.log_level.upper()), format="tracegen serve: %(message)s")
    token = args.token if args.token is not None else os.environ.get(TOKEN_ENV, "")
    config = ServeConfig(
        host=args.host,
        port=args.port,
        token=token,
        device=args.device,
        torch_threads=args.threads,
        batching=BatchingConfig(max_batch=args.max_batch, max_wait_s=args.max_wait_ms / 1000),
        limits=replace(Limits(), request_timeout_s=args.timeout),
    )
    serve(args.checkpoint, config, log_level=args.log_level, overrides=args.overrides)
    return 0
