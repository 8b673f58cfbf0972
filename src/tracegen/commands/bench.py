"""``tracegen bench paper|warmup|human|ablation|sorting|forge|speed``: the paper's experiments, simulated."""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

from tracegen.commands.common import add_config, add_out, add_set

CHOICES = ("paper", "warmup", "human", "ablation", "sorting", "forge", "speed")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "experiments",
        nargs="+",
        metavar="EXPERIMENT",
        help=f"one or more of: {', '.join(CHOICES)} (paper = all)",
    )
    add_out(parser, "output folder (default: outputs/bench)", required=False, default="outputs/bench")
    add_config(
        parser,
        "quick",
        "budget: quick (<= 20 min here), full (the paper's counts where the machine allows), smoke, or YAML",
        aliases=("--budget",),
    )
    parser.add_argument("--tasks", help="comma-separated evaluation tasks (default: the budget's)")
    parser.add_argument("--rollouts", type=int, help="closed-loop episodes per task and condition")
    parser.add_argument("--workers", type=int, help="parallel processes for simulation and forging")
    add_set(parser, "pretrain_steps=600", "any BenchConfig field")
    parser.add_argument(
        "--resume", action="store_true", help="continue in an existing folder: finished stages are reused"
    )
    parser.add_argument("--overwrite", action="store_true", help="replace an existing folder")


def run(args: argparse.Namespace) -> int:
    from tracegen.bench.cache import STAGE_FILE
    from tracegen.bench.config import resolve_config
    from tracegen.bench.run import expand_experiments, previous_settings, run_bench
    from tracegen.rundir import cap_workers, differences, prepare_output

    names = expand_experiments(args.experiments)
    overrides = []
    if args.tasks:
        overrides.append(f"tasks=[{', '.join(repr(t) for t in args.tasks.split(','))}]")
    if args.rollouts is not None:
        overrides.append(f"rollouts={args.rollouts}")
    if args.workers is not None:
        overrides.append(f"workers={cap_workers(args.workers)}")
    config = resolve_config(args.config, [*overrides, *args.overrides])
    mode = prepare_output(args.out, resume=args.resume, overwrite=args.overwrite)
    if mode == "resume":
        saved = previous_settings(args.out)
        if saved is not None:
            from dataclasses import asdict

            changed = differences(saved.get("config", {}), asdict(config))
            if changed:
                print(
                    f"tracegen bench: settings changed since the last run ({'; '.join(changed[:4])}); "
                    "only the stages they touch are redone",
                    file=sys.stderr,
                )
    out = Path(args.out)
    try:
        run_bench(out, names, config, budget=str(args.config), progress=sys.stderr.isatty())
    except BaseException:
        # a fresh run that finished no stage leaves nothing behind; otherwise --resume continues it
        if mode != "resume" and out.is_dir() and not any(out.glob(f"stages/*/{STAGE_FILE}")):
            shutil.rmtree(out, ignore_errors=True)
        raise
    return 0
