"""How rare warm-up layouts far from evaluation are: per task, how many of N candidate seeds of the
human -> robot split lie at least ``min_layout_distance_m`` from every evaluation layout, how many tries
``--demos`` of them take, and the search's time (what ``SplitConfig.max_candidates_per_demo`` must allow).

    .venv/bin/python benchmarks/split_search.py --candidates 6000 --demos 15
"""

from __future__ import annotations

import argparse
import time

from tracegen.sim.corpus.config import SplitConfig
from tracegen.sim.corpus.split import LayoutIndex, evaluation_layouts, task_layout
from tracegen.sim.tasks import make_task


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--candidates", type=int, default=6000, help="candidate seeds tried per task")
    parser.add_argument("--demos", type=int, default=15, help="report how many tries this many demos take")
    args = parser.parse_args()
    config = SplitConfig()
    print(f"| task | far of {args.candidates} | one in | tries for {args.demos} | seconds |")
    print("|---|---|---|---|---|")
    for name in config.tasks:
        start = time.perf_counter()
        index = LayoutIndex(evaluation_layouts(name, config.eval_seed_count))
        task = make_task(name)
        far = [
            s
            for s in range(config.seed_offset, config.seed_offset + args.candidates)
            if index.nearest(task_layout(task, s)) >= config.min_layout_distance_m
        ]
        tries = far[args.demos - 1] - config.seed_offset + 1 if len(far) >= args.demos else None
        ratio = f"{args.candidates / len(far):.0f}" if far else "-"
        print(
            f"| {name} | {len(far)} | {ratio} | {tries if tries is not None else 'not found'} | "
            f"{time.perf_counter() - start:.1f} |"
        )


if __name__ == "__main__":
    main()
