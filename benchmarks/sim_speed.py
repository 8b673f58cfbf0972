"""Simulation speed on this machine: render fps at 256x256 and episodes per minute per task.

Run: MUJOCO_GL=egl nice -n 10 .venv/bin/python benchmarks/sim_speed.py --episodes 3
The CPU is shared with other jobs, so both wall-clock and CPU-time rates are printed (CPU time counts
all threads of this process, including llvmpipe's render threads). Episodes/minute counts the whole
``tracegen sim generate`` path: build, expert rollout with RGB + depth + segmentation at every frame,
and writing the episode folder.
"""

from __future__ import annotations

import argparse
import json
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


def render_fps(frames: int, repeats: int = 5) -> dict[str, float]:
    """Median over ``repeats`` runs of ``frames`` renders (the CPU is shared, so single runs are noisy)."""
    import mujoco

    config = sim_config("default")  # 256 x 256
    modes = (
        ("rgb", {"depth": False, "labels": False}),
        ("depth", {"rgb": False, "labels": False}),
        ("segmentation", {"rgb": False, "depth": False}),
        ("rgb+depth+seg", {}),
    )
    with SimEnv(make_task("block"), 0, config) as env:
        r = env.renderer
        out = {}
        for name, kw in modes:
            r.render(env.data, **kw)
            rates = []
            cpu_rates = []
            for _ in range(repeats):
                t0, c0 = time.perf_counter(), time.process_time()
                for _ in range(frames):
                    mujoco.mj_step(env.model, env.data)
                    r.render(env.data, **kw)
                rates.append(frames / (time.perf_counter() - t0))
                cpu_rates.append(frames / (time.process_time() - c0))
            out[name] = (statistics.median(rates), statistics.median(cpu_rates))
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

    print(f"{'cloth':<14} {'wall s/episode':>15} {'CPU s/episode':>14} {'expert success':>15}")
    for count, mode in (((7, 7), "auto"), ((9, 9), "auto"), ((9, 9), "none")):
        times, cpu, ok = [], [], 0
        for seed in range(seeds):
            t0, c0 = time.perf_counter(), time.process_time()
            with SimEnv(
                ClothesTask(count, mode), seed, sim_config("default"), render=False, record=False
            ) as env:
                ok += rollout(env, ExpertPolicy()).success
            times.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
        label = f"{count[0]}x{count[1]} {mode}"
        print(
            f"{label:<14} {statistics.median(times):>15.2f} {statistics.median(cpu):>14.2f} {ok:>11}/{seeds}",
            flush=True,
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--frames", type=int, default=40)
    args = parser.parse_args()
    print(f"load average at start: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores", flush=True)
    fps = render_fps(args.frames)
    print("render fps at 256x256 (wall / per CPU-second):")
    for k, (wall, cpu) in fps.items():
        print(f"  {k:<14} {wall:6.1f} / {cpu:6.1f}", flush=True)
    config = sim_config("default")
    print(
        f"{'task':<8} {'eps/min wall':>12} {'eps/min per CPU':>15} {'wall s/ep':>10} {'CPU s/ep':>9} "
        f"{'frames':>7} {'physics steps/s':>16}"
    )
    with tempfile.TemporaryDirectory() as tmp:
        for task in TASKS:
            times, cpu, frames = [], [], []
            for seed in range(args.episodes):
                t0, c0 = time.perf_counter(), time.process_time()
                folder, _ = generate_one(task, seed, tmp, config)
                times.append(time.perf_counter() - t0)
                cpu.append(time.process_time() - c0)
                with open(os.path.join(folder, "meta.json")) as f:
                    frames.append(json.load(f)["num_frames"])
            wall, cpu_s = statistics.median(times), statistics.median(cpu)
            print(
                f"{task:<8} {60 / wall:>12.1f} {60 / cpu_s:>15.1f} {wall:>10.2f} {cpu_s:>9.2f} "
                f"{int(statistics.median(frames)):>7} {physics_rate(task):>16.0f}",
                flush=True,
            )
    cloth_variants(args.episodes)


if __name__ == "__main__":
    main()
