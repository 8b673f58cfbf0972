"""Episodes per minute of cross-embodiment corpus generation here, and hours for 10k / 100k episodes.

    MUJOCO_GL=egl nice -n 10 .venv/bin/python benchmarks/corpus_speed.py --episodes 24 --workers 2

Writes a throwaway corpus to a temporary folder (deleted afterwards), prints the summary table, the
per-embodiment median seconds per episode, the measured episodes/min, and the estimates: this machine
(measured with ``--workers``), and a 64-core machine assuming per-core speed as measured with one worker
per core (generation is embarrassingly parallel: one process per episode, no shared state).
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import tempfile
from collections import defaultdict

os.environ.setdefault("MUJOCO_GL", "egl")


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--episodes", type=int, default=24)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--preset", default="default")
    p.add_argument("--cores-big", type=int, default=64)
    p.add_argument("--keep", default="", help="keep the corpus in this folder instead of a temporary one")
    args = p.parse_args()
    from tracegen.sim.corpus.checks import check_corpus
    from tracegen.sim.corpus.config import corpus_config
    from tracegen.sim.corpus.generate import generate_corpus
    from tracegen.sim.corpus.summary import write_summary

    out = args.keep or tempfile.mkdtemp(prefix="corpus_bench_")
    try:
        res = generate_corpus(out, args.episodes, corpus_config(args.preset), args.workers, progress=True)
        print(write_summary(out))
        per = defaultdict(list)
        for r in res.rows:
            per[r["embodiment"]].append(r["seconds"])
        print("| embodiment | episodes | median s/episode (one worker's wall time) |\n|---|---:|---:|")
        for name, secs in sorted(per.items()):
            print(f"| {name} | {len(secs)} | {statistics.median(secs):.2f} |")
        epm = res.episodes_per_minute
        per_core = 60.0 / statistics.mean(r["seconds"] for r in res.rows) if res.rows else 0.0
        print(f"\nwritten {res.written}, dropped {res.dropped}, held-out violations {len(check_corpus(out))}")
        print(f"measured: {epm:.1f} episodes/min with {args.workers} workers ({res.seconds:.0f} s wall)")
        print(f"per worker process: {per_core:.1f} episodes/min")
        for n in (10_000, 100_000):
            here = n / max(epm, 1e-9) / 60
            big = n / max(per_core * args.cores_big, 1e-9) / 60
            cores = args.cores_big
            print(
                f"{n:>7d} episodes: {here:.1f} h here ({args.workers} workers); {big:.1f} h on {cores} cores"
            )
    finally:
        if not args.keep:
            shutil.rmtree(out, ignore_errors=True)


if __name__ == "__main__":
    main()
