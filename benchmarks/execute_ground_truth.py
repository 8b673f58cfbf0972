"""Execute the GROUND-TRUTH traces of simulated episodes through tracegen.control (isolates control from
prediction) and compare with the scripted expert, per task.

For each task and seed the scripted expert runs once to produce the exact ground-truth trace of every
subtask (queried where the policy would start acting); a fresh episode with the same seed is then run by
the trace policy (EE-point selection -> base-frame path -> timing -> mink IK -> gripper events).

    .venv/bin/python benchmarks/execute_ground_truth.py --episodes 10 --tasks block,ball,brush,clothes,sorting
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import replace

os.environ.setdefault("MUJOCO_GL", "egl")


def main() -> None:
    from tracegen.control.config import ControlConfig, PathConfig
    from tracegen.control.policy import ExpertTracePredictor, PolicyConfig, TracePolicy
    from tracegen.sim.config import sim_config
    from tracegen.sim.eval import evaluate, format_table

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", default="block,ball,brush,clothes,sorting")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--seed", type=int, default=1000, help="first seed (held out from demo data)")
    parser.add_argument("--sim", default="default", help="sim preset")
    parser.add_argument(
        "--set", dest="overrides", action="append", default=["render.width=128", "render.height=128"]
    )
    parser.add_argument("--orientation", default="fixed,kabsch", help="path orientation modes to compare")
    parser.add_argument("--json", default="", help="write the results here")
    args = parser.parse_args()
    config = sim_config(args.sim, args.overrides)
    results, rows = [], []
    for task in args.tasks.split(","):
        start = time.perf_counter()
        expert = evaluate(task, "expert", args.episodes, args.seed, config, progress=False)
        results.append(expert)
        row = {"task": task, "episodes": args.episodes, "expert": expert.rate}
        for orientation in args.orientation.split(","):
            control = replace(ControlConfig(), path=replace(PathConfig(), orientation=orientation))
            policy_config = PolicyConfig(control=control)

            def factory(pc=policy_config, o=orientation):
                return TracePolicy(ExpertTracePredictor(), pc, name=f"gt/{o}")

            gt = evaluate(task, factory, args.episodes, args.seed, config, progress=False)
            results.append(gt)
            row[f"gt_trace_{orientation}"] = gt.rate
        row["seconds"] = round(time.perf_counter() - start, 1)
        rows.append(row)
        print(json.dumps(row), flush=True)
    print()
    print(format_table(results))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
