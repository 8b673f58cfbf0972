"""``tracegen train``: pretrain TraceGen on forged datasets (one CPU, one GPU, or ``torchrun`` for many).

tracegen train --data DS1 DS2 --weights 1 0.5 --out runs/tiny --config tiny --set steps=2000
torchrun --nproc_per_node 2 -m tracegen train --data DS --out runs/ddp
"""

from __future__ import annotations

import argparse
import os

from tracegen.commands.common import add_config, add_out, add_set

RESUME_MUST_MATCH = (
    "model",
    "model_overrides",
    "init_from",
    "data.paths",
    "data.weights",
    "data.val_paths",
    "data.val_fraction",
    "data.split_salt",
    "seed",
    "batch_size",
    "grad_accum",
    "optim",
    "schedule",
)
"""Settings a resumed run must share with the run it continues (``steps`` may grow)."""


def add_common(parser: argparse.ArgumentParser) -> None:
    """Arguments shared by ``train`` and ``warmup`` (each becomes a config override)."""
    parser.add_argument(
        "--data", nargs="+", required=True, metavar="DIR", help="forged dataset(s) or authors' layout"
    )
    add_out(parser, "run directory (checkpoints, logs)", metavar="RUN_DIR")
    parser.add_argument("--weights", nargs="+", type=float, metavar="W", help="mixing weight per --data path")
    parser.add_argument("--val-data", nargs="+", metavar="DIR", help="separate validation dataset(s)")
    parser.add_argument("--val-fraction", type=float, help="share of episodes held out for validation")
    parser.add_argument("--steps", type=int, help="optimiser steps")
    parser.add_argument("--batch-size", type=int, help="samples per process per micro-batch")
    parser.add_argument("--grad-accum", type=int, help="micro-batches per optimiser step")
    parser.add_argument("--lr", type=float, help="peak learning rate")
    parser.add_argument(
        "--precision",
        choices=["auto", "bf16", "fp32"],
        help="auto (default: bf16 autocast where the device has native bf16, else fp32), bf16 or fp32",
    )
    parser.add_argument("--seed", type=int)
    parser.add_argument("--feature-cache", metavar="DIR", help="on-disk cache of frozen-encoder features")
    parser.add_argument("--workers", type=int, help="data-loader worker processes")
    parser.add_argument("--device", help="auto (default), cpu, cuda, cuda:N")
    parser.add_argument(
        "--hflip", type=float, metavar="P", help="horizontal-flip probability (trace mirrored)"
    )
    parser.add_argument(
        "--tensorboard", action="store_true", help="also log to TensorBoard (needs tensorboard)"
    )
    parser.add_argument("--wandb", action="store_true", help="also log to Weights & Biases (needs wandb)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument(
        "--resume",
        nargs="?",
        const=True,
        default=False,
        metavar="CKPT",
        help="continue the run in --out (or from checkpoint CKPT) exactly where it stopped",
    )
    parser.add_argument(
        "--overwrite", action="store_true", help="replace an existing, non-empty --out run directory"
    )
    add_set(parser, "optim.lr=3e-4", "any training config field")


def common_overrides(args: argparse.Namespace) -> list[str]:
    """The ``key=value`` overrides the shared arguments stand for (``--set`` last, so it wins)."""
    out = [f"data.paths={list(args.data)}"]
    pairs = {
        "data.weights": list(args.weights) if args.weights else None,
        "data.val_paths": list(args.val_data) if args.val_data else None,
        "data.val_fraction": args.val_fraction,
        "steps": args.steps,
        "batch_size": args.batch_size,
        "grad_accum": args.grad_accum,
        "optim.lr": args.lr,
        "precision": args.precision,
        "seed": args.seed,
        "feature_cache": args.feature_cache,
        "data.num_workers": _capped(args.workers),
        "device": args.device,
        "data.augment.hflip_prob": args.hflip,
    }
    out += [f"{k}={v}" for k, v in pairs.items() if v is not None]
    if args.tensorboard:
        out.append("tensorboard=true")
    if args.wandb:
        out.append("wandb=true")
    if args.no_progress:
        out.append("progress=false")
    return out + list(args.overrides)


def _capped(workers: int | None) -> int | None:
    from tracegen.rundir import cap_workers

    return cap_workers(workers) if workers is not None and workers > 0 else workers


def run_training(args: argparse.Namespace, config, extra_inputs: tuple[str, ...] = ()):
    """Apply the run-directory rules, then train; a fresh run that fails before its first checkpoint
    leaves no run directory behind (one with checkpoints stays, for --resume)."""
    import shutil
    from pathlib import Path

    from tracegen.train.checkpoint import latest_checkpoint
    from tracegen.train.distributed import init_from_env, shutdown
    from tracegen.train.trainer import train

    out = Path(args.out)
    existed = out.exists()
    fresh = not args.resume and not (out.is_dir() and any(out.iterdir()))
    prepare_run_dir(args, config, extra_inputs)
    ctx = init_from_env(config.device)
    try:
        result = train(config, args.out, resume=args.resume, ctx=ctx)
    except Exception:
        if fresh and ctx.is_main and out.is_dir() and latest_checkpoint(out) is None:
            for path in [out] if not existed else list(out.iterdir()):
                if path.is_dir() and not path.is_symlink():
                    shutil.rmtree(path)
                else:
                    path.unlink()
        raise
    finally:
        shutdown()
    if ctx.is_main:
        report(result)
    return 0


def prepare_run_dir(args: argparse.Namespace, config, extra_inputs: tuple[str, ...] = ()) -> None:
    """The run-directory rules (``tracegen.rundir``) for --out; on --resume, the settings must match
    those recorded in ``train_config.json`` (:data:`RESUME_MUST_MATCH`)."""
    from pathlib import Path

    from tracegen import rundir
    from tracegen.config import to_dict
    from tracegen.errors import InputError

    if int(os.environ.get("RANK", "0")) != 0:
        return  # rank 0 checks (and clears with --overwrite); torchrun stops every rank if it fails
    inputs = [*args.data, *(args.val_data or []), *extra_inputs]
    mode = rundir.prepare_output(args.out, resume=bool(args.resume), overwrite=args.overwrite, inputs=inputs)
    saved_path = Path(args.out) / "train_config.json"
    if mode == rundir.RESUME and args.resume is True and saved_path.is_file():
        from tracegen.io import read_json

        saved = read_json(saved_path, "training config")
        if not isinstance(saved, dict):
            raise InputError(f"{saved_path}: training config must be a JSON object")
        rundir.require_same(str(args.out), rundir.differences(saved, to_dict(config), RESUME_MUST_MATCH))


def report(result) -> None:
    import sys

    lines = [f"trained {result.step} steps -> {result.run_dir}"]
    if result.final_dir is not None:
        lines.append(
            f"checkpoint: {result.final_dir} (loads with TraceGen.from_pretrained; predict/sim eval take it)"
        )
    if result.best_dir is not None:
        lines.append(f"best: {result.best_dir} (val {result.best_metric:.4g})")
    print("\n".join(lines), file=sys.stderr)


def configure(parser: argparse.ArgumentParser) -> None:
    add_config(parser, "tiny", "training preset (tiny, paper, warmup) or a YAML file")
    parser.add_argument(
        "--model", metavar="PRESET|PATH", help="model preset, config file or checkpoint (architecture)"
    )
    parser.add_argument("--init-from", metavar="CKPT", help="start from this checkpoint's weights")
    add_common(parser)


def run(args: argparse.Namespace) -> int:
    from tracegen.train.config import load_train_config

    overrides = common_overrides(args)
    if args.model:
        overrides.insert(0, f"model={args.model}")
    if args.init_from:
        overrides.insert(0, f"init_from={args.init_from}")
    config = load_train_config(args.config, overrides)
    return run_training(args, config)
