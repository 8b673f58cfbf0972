"""Why a TraceGen rollout fails: per episode, where the planned tool path ends against where the expert
goes, whether the gripper opened, and the task's own success detail — beside the ground-truth trace.

    python benchmarks/closed_loop_diagnostics.py --checkpoint RUN/final --tasks block,ball,brush \
        --episodes 10 --seed 100000 --set render.width=128 --set render.height=128

Columns (world frame, cm): ``end`` = distance in the table plane from the plan's last TCP target (or, with
a gripper event, the TCP where the gripper opens) to the expert's goal point (block: region centre;
ball: box centre; brush: the sweep's end point;
clothes: the middle of the cloth's far edge; ``reach`` = the share of the near-to-far-edge
fold the end covers), ``start`` (brush) = distance from where the plan's lowest
stretch (within 1 cm of its lowest TCP height) begins to the expert's point behind the trash, ``low`` = the
plan's lowest TCP height (world z), ``peak`` = its highest, ``opened`` = whether the plan opens the
gripper, then the task's success detail.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

LOW_STRETCH_M = 0.01
"""The plan's lowest stretch: TCP targets within this height of its lowest (a sweep along the table)."""


def expert_points(task, layout: dict) -> dict[str, np.ndarray]:
    """The expert's goal (and, for brush, start) points in the table plane (world, m); clothes: where the
    expert lays the near edge down (the middle of the far edge); none for sorting (success and heights
    only)."""
    if task.name == "block":
        return {"goal": np.asarray(layout["regions"][0]["center"], float)}
    if task.name == "ball":
        return {"goal": np.asarray(layout["box_center"], float)}
    if task.name == "brush":
        d = np.asarray(layout["direction"], float)
        trash = np.asarray(layout["trash_pos"], float)
        behind = trash - d * (task.head_half[0] + task.trash_half + 0.025)
        end = np.asarray(layout["pan_center"], float) - d * (task.head_half[0] + 2 * task.trash_half)
        return {"goal": end, "start": behind}
    if task.name == "clothes":
        return {"goal": task.edge_point(layout, task.count[1] - 1), "near": task.edge_point(layout, 0)}
    return {}


def plan_points(plan, T_world_base: np.ndarray) -> dict[str, object]:
    """The plan's TCP path in the world: its end (or where it opens), the bottom of its first dip."""
    traj = plan.trajectory
    T = traj.tcp_targets
    pos = (T_world_base[:3, :3] @ T[:, :3, 3].T).T + T_world_base[:3, 3]
    times = np.asarray(traj.times)
    opens = [e for e in traj.gripper_events if e.action == "open"]
    if opens:
        i = int(np.searchsorted(times, opens[0].time_s).clip(0, len(times) - 1))
        end = pos[i]
    else:
        end = pos[-1]
    z = pos[:, 2]
    low = int(np.flatnonzero(z < z.min() + LOW_STRETCH_M)[0])  # where the lowest stretch begins
    return {
        "end": end,
        "first_low": pos[low],
        "opened": bool(opens),
        "lowest_z": float(z.min()),
        "highest_z": float(z.max()),
        "path": pos,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--checkpoint", required=True)
    parser.add_argument("--tasks", default="block,ball,brush")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--seed", type=int, default=100_000)
    parser.add_argument("--samples", type=int, default=4)
    parser.add_argument("--steps", type=int, default=10)
    parser.add_argument("--sampler", default="heun")
    parser.add_argument("--set", action="append", default=[], dest="overrides")
    parser.add_argument(
        "--policies", default="tracegen,gt_trace", help="comma-separated: tracegen, gt_trace (the reference)"
    )
    parser.add_argument("--json", default="")
    args = parser.parse_args()

    from tracegen.control.policy import ExpertTracePredictor, ModelPredictor, TracePolicy
    from tracegen.model import TraceGen
    from tracegen.sim.config import sim_config
    from tracegen.sim.env import SimEnv
    from tracegen.sim.policy import rollout
    from tracegen.sim.tasks import make_task

    sim_cfg = sim_config("default", args.overrides)
    model = TraceGen.from_pretrained(args.checkpoint)
    makers = {
        "tracegen": lambda: TracePolicy(
            ModelPredictor(model, args.samples, args.steps, args.sampler, None, seed=0)
        ),
        "gt_trace": lambda: TracePolicy(ExpertTracePredictor()),
    }
    unknown = set(args.policies.split(",")) - set(makers)
    if unknown:
        raise SystemExit(
            f"closed_loop_diagnostics: unknown --policies {sorted(unknown)}; known: {sorted(makers)}"
        )
    policies = {name: makers[name]() for name in args.policies.split(",")}
    rows = []
    for name in args.tasks.split(","):
        task = make_task(name)
        for seed in range(args.seed, args.seed + args.episodes):
            row: dict[str, object] = {"task": name, "seed": seed}
            for pname, pol in policies.items():
                with SimEnv(make_task(name), seed, sim_cfg, render=True) as env:
                    ref = expert_points(task, env.layout)
                    r = rollout(env, pol)
                    plan = pol.plans[0]
                    pts = plan_points(plan, env.T_world_base())
                    row[f"{pname}_ok"] = bool(r.success)
                    row[f"{pname}_end_cm"] = (
                        100 * float(np.linalg.norm(pts["end"][:2] - ref["goal"]))
                        if "goal" in ref
                        else float("nan")
                    )
                    if "start" in ref:
                        row[f"{pname}_start_cm"] = 100 * float(
                            np.linalg.norm(pts["first_low"][:2] - ref["start"])
                        )
                    if "near" in ref:  # the share of the fold the plan's end covers (1 = the far edge)
                        fold = ref["goal"] - ref["near"]
                        row[f"{pname}_reach"] = float((pts["end"][:2] - ref["near"]) @ fold / (fold @ fold))
                    row[f"{pname}_opened"] = pts["opened"]
                    row[f"{pname}_end_z_cm"] = 100 * float(pts["end"][2])
                    row[f"{pname}_low_z_cm"] = 100 * pts["lowest_z"]
                    row[f"{pname}_peak_z_cm"] = 100 * pts["highest_z"]
                    row[f"{pname}_detail"] = {
                        k: v for k, v in r.final.detail.items() if not isinstance(v, list)
                    }
            rows.append(row)
            cells = [f"{name:<6} {seed}"]
            for pname in policies:
                cells.append(
                    f"{pname}: {'OK ' if row[f'{pname}_ok'] else 'no '} end {row[f'{pname}_end_cm']:5.1f} cm"
                    + (f" start {row[f'{pname}_start_cm']:5.1f}" if f"{pname}_start_cm" in row else "")
                    + (f" reach {row[f'{pname}_reach']:4.2f}" if f"{pname}_reach" in row else "")
                    + f" z {row[f'{pname}_end_z_cm']:5.1f} low {row[f'{pname}_low_z_cm']:5.1f}"
                    + f" peak {row[f'{pname}_peak_z_cm']:5.1f}"
                    + f" open {int(row[f'{pname}_opened'])}"
                    + f" {row[f'{pname}_detail']}"
                )
            print(" | ".join(cells), flush=True)
    for name in args.tasks.split(","):
        sel = [r for r in rows if r["task"] == name]
        for pname in policies:
            ends = np.array([r[f"{pname}_end_cm"] for r in sel])
            ok = sum(bool(r[f"{pname}_ok"]) for r in sel)
            low = np.median([r[f"{pname}_low_z_cm"] for r in sel])
            peak = np.median([r[f"{pname}_peak_z_cm"] for r in sel])
            line = (
                f"{name:<6} {pname:<9} {ok}/{len(sel)}  end median {np.median(ends):.1f} cm, low {low:.1f} cm"
                f", peak {peak:.1f} cm"
            )
            if f"{pname}_start_cm" in sel[0]:
                line += f", start median {np.median([r[f'{pname}_start_cm'] for r in sel]):.1f} cm"
            if f"{pname}_reach" in sel[0]:
                line += f", reach median {np.median([r[f'{pname}_reach'] for r in sel]):.2f}"
            print(line)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1, default=str)


if __name__ == "__main__":
    sys.exit(main())
