"""``tracegen demo``: the whole loop end to end on embedded defaults, offline."""

from __future__ import annotations

import argparse


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="outputs/demo", help="output folder (default: outputs/demo)")


def run(args: argparse.Namespace) -> int:
    from tracegen.demo import run_demo

    summary = run_demo(args.out)
    width = max(len(k) for k in summary)
    for key, value in summary.items():
        print(f"{key:<{width}}  {value}")
    print(f"wrote {args.out}/report.md")
    return 0
