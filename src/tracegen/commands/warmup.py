"""``tracegen warmup``: few-shot fine-tune a pretrained checkpoint on a handful of demonstrations.

tracegen warmup --from runs/pretrain/best --data demos5 --out runs/warm
tracegen warmup --from scratch --model runs/pretrain/best --data demos5 --out runs/scratch
tracegen warmup --from CKPT --data demos5 --out runs/warm --adapt fusion-last
"""

from __future__ import annotations

import argparse

from tracegen.commands.train import add_common, common_overrides, run_training


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--from",
        dest="source",
        required=True,
        metavar="CKPT|scratch",
        help="pretrained checkpoint directory, or 'scratch' for the same architecture with random weights",
    )
    parser.add_argument("--model", metavar="PRESET|CKPT", help="architecture for --from scratch")
    parser.add_argument(
        "--adapt",
        default="all",
        choices=["all", "fusion-last", "end-effector"],
        help="what to train: everything trainable (default), the fusion layer + last decoder blocks + head, "
        "or end-effector: only the goal net and the end-effector head whose track the controller follows "
        "(demonstrations that log the end-effector; 1200 steps unless --steps)",
    )
    parser.add_argument(
        "--train-only", nargs="+", metavar="GLOB", help="train only parameters matching these globs"
    )
    parser.add_argument(
        "--train-last-blocks", type=int, metavar="K", help="also train the last K decoder blocks"
    )
    parser.add_argument("--freeze", nargs="+", metavar="GLOB", help="freeze parameters matching these globs")
    add_common(parser)


def run(args: argparse.Namespace) -> int:
    from tracegen.train.warmup import warmup_config

    overrides = common_overrides(args)
    if args.train_only:
        overrides.append(f"train_only={list(args.train_only)}")
    if args.train_last_blocks is not None:
        overrides.append(f"train_last_blocks={args.train_last_blocks}")
    if args.freeze:
        overrides.append(f"freeze={list(args.freeze)}")
    config = warmup_config(
        args.source, tuple(args.data), model=args.model, adapt=args.adapt, overrides=tuple(overrides)
    )
    return run_training(args, config, () if args.source == "scratch" else (args.source,))
