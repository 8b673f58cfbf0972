"""``tracegen demo``: simulate -> forge -> train tiny -> predict on unseen layouts -> execute -> report."""

from __future__ import annotations

import argparse

from tracegen.commands.common import add_config, add_out, add_set


def configure(parser: argparse.ArgumentParser) -> None:
    add_out(parser, "output folder (default: outputs/demo)", required=False, default="outputs/demo")
    add_config(
        parser,
        "default",
        "demo preset: default (~20 min on a 2-core CPU with bf16 units, AMX; its training runs fp32 and ~3x "
        "slower without them), smoke (seconds), or YAML",
        aliases=("--preset",),
    )
    parser.add_argument("--tasks", help="comma-separated tasks (default: block,ball,brush)")
    parser.add_argument("--train-steps", type=int, help="training steps of the tiny model")
    parser.add_argument("--train-episodes", type=int, help="simulated training episodes per task")
    parser.add_argument("--eval-episodes", type=int, help="unseen evaluation episodes per task")
    parser.add_argument("--workers", type=int, help="parallel processes for simulation and forging")
    add_set(parser, "replan_every_frames=10", "any DemoConfig field")


def run(args: argparse.Namespace) -> int:
    from tracegen.demo import demo_config, run_demo
    from tracegen.rundir import cap_workers

    if args.workers is not None:
        args.workers = cap_workers(args.workers)
    overrides = []
    if args.tasks:
        overrides.append(f"tasks=[{', '.join(repr(t) for t in args.tasks.split(','))}]")
    for key, value in (
        ("train_steps", args.train_steps),
        ("train_episodes", args.train_episodes),
        ("eval_episodes", args.eval_episodes),
        ("workers", args.workers),
    ):
        if value is not None:
            overrides.append(f"{key}={value}")
    config = demo_config(args.config, [*overrides, *args.overrides])
    run_demo(args.out, config)
    return 0
