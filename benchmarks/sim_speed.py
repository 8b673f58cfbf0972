"""Simulation speed on this machine: render fps at 256x256 and episodes per minute per task.

Run: MUJOCO_GL=egl nice -n 10 .venv/bin/python benchmarks/sim_speed.py --episodes 3
Episodes/minute counts the whole ``tracegen sim generate`` path: build, expert rollout with RGB + depth +
segmentation at every frame, and writing the episode folder.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time

os.environ.setdefault("MUJOCO_GL", "egl")

from tracegen.sim.config import sim_config
from tracegen.sim.env import SimEnv
from tracegen.sim.generate import generate_one
from tracegen.sim.tasks import make_task

TASKS = ("block", "ball", "brush", "clothes", "sorting")


def render_fps(frames: int) -> dict[str, float]:
    import mujoco

    config = sim_config("default")  # 256 x 256
    with SimEnv(make_task("block"), 0, config) as env:
        r = env.renderer
        out = {}
        for name, kw in (
            ("rgb", {"depth": False, "labels": False}),
            ("depth", {"rgb": False, "labels": False}),
            ("segmentation", {"rgb": False, "depth": False}),
            ("rgb+depth+seg", {}),
        ):
            r.render(env.data, **kw)
            t0 = time.perf_counter()
            for _ in range(frames):
                mujoco.mj_step(env.model, env.data)
                r.render(env.data, **kw)
            out[name] = frames / (time.perf_counter() - t0)
    return out


def physics_rate(task: str, steps: int = 2000) -> float:
    import mujoco

    with SimEnv(make_task(task), 0, sim_config("default"), render=False, record=False) as env:
        t0 = time.perf_counter()
        for _ in range(steps):
            mujoco.mj_step(env.model, env.data)
        return steps / (time.perf_counter() - t0)


def cloth_variants(seeds: int) -> None:
    """Seconds per clothes episode (physics + expert, no rendering) for cloth resolutions / self-collision."""
    from tracegen.sim.policy import ExpertPolicy, rollout
    from tracegen.sim.tasks.clothes import ClothesTask

    print(f"{'cloth':<14} {'s/episode (median)':>19} {'expert success':>15}")
    for count, mode in (((7, 7), "auto"), ((9, 9), "auto"), ((9, 9), "none")):
        times, ok = [], 0
        for seed in range(seeds):
            t0 = time.perf_counter()
            with SimEnv(
                ClothesTask(count, mode), seed, sim_config("default"), render=False, record=False
            ) as env:
                ok += rollout(env, ExpertPolicy()).success
            times.append(time.perf_counter() - t0)
        label = f"{count[0]}x{count[1]} {mode}"
        print(f"{label:<14} {statistics.median(times):>19.2f} {ok:>11}/{seeds}", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--frames", type=int, default=100)
    args = parser.parse_args()
    fps = render_fps(args.frames)
    print("render fps at 256x256: " + ", ".join(f"{k} {v:.1f}" for k, v in fps.items()), flush=True)
    config = sim_config("default")
    print(f"{'task':<8} {'eps/min':>8} {'s/episode (median)':>19} {'frames':>7} {'physics steps/s':>16}")
    with tempfile.TemporaryDirectory() as tmp:
        for task in TASKS:
            times, frames = [], []
            for seed in range(args.episodes):
                t0 = time.perf_counter()
                folder, _ = generate_one(task, seed, tmp, config)
                times.append(time.perf_counter() - t0)
                import json

                with open(os.path.join(folder, "meta.json")) as f:
                    frames.append(json.load(f)["num_frames"])
            med = statistics.median(times)
            print(
                f"{task:<8} {60 / med:>8.1f} {med:>19.2f} {int(statistics.median(frames)):>7} "
                f"{physics_rate(task):>16.0f}",
                flush=True,
            )
    cloth_variants(args.episodes)


if __name__ == "__main__":
    main()
