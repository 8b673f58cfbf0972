"""TraceForge streaming over very many sources on Ray (issue 19): tasks in flight and driver memory stay
bounded at ``--sources`` synthetic sources (``tracegen.forge.synthetic_sources``: one released-layout
episode referenced under distinct names, one row each, so the scheduler and writer are what is measured).

The driver's resident memory is sampled every ``--sample-s`` seconds while the run goes; the report gives
it after the first 10 % of the episodes and at the end (flat = bounded), the most tasks in flight, the
shards written and episodes/min.

    nice -n 19 .venv/bin/python benchmarks/forge_many_sources.py --sources 10000 --workers 2
"""

from __future__ import annotations

import argparse
import os
import tempfile
import threading
import time
from dataclasses import replace
from pathlib import Path


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--sources", type=int, default=10_000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--rows-per-shard", type=int, default=512)
    parser.add_argument("--sample-s", type=float, default=0.5)
    args = parser.parse_args()
    import psutil

    from tracegen.forge.config import tiny_config
    from tracegen.forge.pipeline import run_forge
    from tracegen.forge.ray_engine import RayRunStats
    from tracegen.forge.synthetic_sources import synthetic_refs, write_released_episode
    from tracegen.forge.writer import read_card
    from tracegen.trace import TraceSpec

    work = Path(tempfile.mkdtemp(prefix="many_sources_"))
    refs = synthetic_refs(write_released_episode(work / "episode"), args.sources)
    config = replace(tiny_config(), trace=TraceSpec(grid_size=4, horizon=8))
    config = replace(config, writer=replace(config.writer, rows_per_shard=args.rows_per_shard))
    stats = RayRunStats()
    me = psutil.Process()
    samples: list[tuple[float, int, float]] = []  # (seconds, episodes received, driver RSS MB)
    done = threading.Event()

    def sample() -> None:
        start = time.perf_counter()
        while not done.is_set():
            samples.append((time.perf_counter() - start, stats.received, me.memory_info().rss / 2**20))
            done.wait(args.sample_s)

    load = os.getloadavg()[0]
    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    start = time.perf_counter()
    summary = run_forge(refs, work / "ds", config, engine="ray", workers=args.workers, ray_stats=stats)
    wall = time.perf_counter() - start
    done.set()
    sampler.join()
    tenth = next((s for s in samples if s[1] >= args.sources // 10), samples[-1])
    card = read_card(work / "ds")
    print(
        f"{args.sources} sources on Ray ({args.workers} workers), "
        f"load average {load:.2f} -> {os.getloadavg()[0]:.2f}"
    )
    print(f"wall {wall:.1f} s (Ray start included), {60 * args.sources / wall:.0f} episodes/min")
    print(f"written {summary.episodes_written}, failed {len(summary.failed)}, shards {len(card['shards'])}")
    print(
        f"most tasks in flight {stats.max_in_flight} (bound {2 * args.workers}), submitted {stats.submitted}"
    )
    print(
        f"driver RSS: {tenth[2]:.0f} MB after {tenth[1]} episodes, "
        f"{samples[-1][2]:.0f} MB after {samples[-1][1]}, max {max(s[2] for s in samples):.0f} MB"
    )


if __name__ == "__main__":
    main()
