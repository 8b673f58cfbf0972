"""Scripted-expert and no-motion success per task over N seeds (issue 4's >= 95 % check).

Run: MUJOCO_GL=egl nice -n 10 .venv/bin/python benchmarks/sim_success.py --episodes 50
State-based policies need no images, so episodes run without rendering (same physics, same seeds).
"""

from __future__ import annotations

import argparse
import json
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

from tracegen.sim.config import sim_config
from tracegen.sim.eval import evaluate, format_table

TASKS = ("block", "ball", "brush", "clothes", "sorting")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--seed", type=int, default=1000, help="first seed (kept apart from the test seeds)")
    parser.add_argument("--tasks", default=",".join(TASKS))
    parser.add_argument("--json", default="")
    args = parser.parse_args()
    config = sim_config("default")
    results, rows = [], []
    for task in args.tasks.split(","):
        for policy in ("expert", "no_motion"):
            t0 = time.perf_counter()
            r = evaluate(task, policy, args.episodes, args.seed, config, render=False, progress=False)
            dt = time.perf_counter() - t0
            results.append(r)
            rows.append(
                {
                    "task": task,
                    "policy": policy,
                    "successes": sum(r.successes),
                    "episodes": len(r.successes),
                    "rate": r.rate,
                    "wilson95": r.interval,
                    "subtask_rates": r.subtask_rates(),
                    "failed_seeds": [s for s, ok in zip(r.seeds, r.successes, strict=True) if not ok][:20],
                    "seconds": dt,
                }
            )
            print(f"{task}/{policy}: {sum(r.successes)}/{len(r.successes)} in {dt:.0f} s", flush=True)
    print(format_table(results))
    for row in rows:
        if row["policy"] == "expert" and row["rate"] < 1.0:
            print(f"{row['task']}: expert failed on seeds {row['failed_seeds']}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
