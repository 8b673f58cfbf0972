"""Evaluate a policy over N seeded episodes per task: success rate with a Wilson 95 % interval."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

from tracegen.sim.config import SimConfig
from tracegen.sim.env import SimEnv
from tracegen.sim.policy import Policy, make_policy, rollout
from tracegen.sim.tasks import make_task


def wilson_interval(successes: int, trials: int, z: float = 1.959964) -> tuple[float, float]:
    """Wilson score interval (low, high) of a binomial proportion (95 % for the default z)."""
    if trials <= 0:
        return 0.0, 1.0
    p = successes / trials
    denom = 1 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denom
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


@dataclass
class TaskEvaluation:
    """Per-task results: episode successes, per-subtask success counts, frames per episode."""

    task: str
    policy: str
    seeds: list[int]
    successes: list[bool] = field(default_factory=list)
    subtask_successes: list[tuple[bool, ...]] = field(default_factory=list)
    frames: list[int] = field(default_factory=list)

    @property
    def rate(self) -> float:
        return sum(self.successes) / max(1, len(self.successes))

    @property
    def interval(self) -> tuple[float, float]:
        return wilson_interval(sum(self.successes), len(self.successes))

    def subtask_rates(self) -> list[float]:
        if not self.subtask_successes:
            return []
        n = len(self.subtask_successes)
        return [sum(s[k] for s in self.subtask_successes) / n for k in range(len(self.subtask_successes[0]))]


def evaluate_episode(
    task_name: str,
    policy: str | Callable[[], Policy],
    seed: int,
    config: SimConfig | None,
    render: bool,
    save_dir: str = "",
) -> tuple[str, bool, tuple[bool, ...], int]:
    """One seeded episode: (policy name, success, per-subtask success, frames).

    ``save_dir``: also record the rollout and write it as an episode folder ``<task>_<policy>_<seed>``.
    """
    pol = make_policy(policy) if isinstance(policy, str) else policy()
    save = bool(save_dir)
    with SimEnv(make_task(task_name), seed, config, render=render or save, record=save) as env:
        r = rollout(env, pol)
        if save:
            from pathlib import Path

            from tracegen.sim.episode import write_episode

            name = f"{task_name}_{pol.name}_{seed:06d}".replace("/", "_").replace(":", "_")
            write_episode(env, Path(save_dir) / name, r, extra={"policy": pol.name})
    return pol.name, r.success, r.subtasks, env.frame + 1


def _evaluate_job(args: tuple) -> tuple[str, bool, tuple[bool, ...], int]:
    return evaluate_episode(*args)


def evaluate(
    task_name: str,
    policy: str | Callable[[], Policy],
    episodes: int,
    seed: int = 0,
    config: SimConfig | None = None,
    render: bool = True,
    progress: bool = True,
    workers: int = 1,
    save_dir: str = "",
) -> TaskEvaluation:
    """Run ``episodes`` seeded episodes (seeds seed, seed+1, ...) of a task with a policy.

    ``policy`` is a name for :func:`make_policy` or a zero-argument factory; ``workers`` > 1 runs
    episodes in spawned processes (names only, since factories may not pickle); ``save_dir`` writes every
    rollout as an episode folder (with ground truth) for inspection.
    """
    import multiprocessing as mp

    from tqdm import tqdm

    from tracegen.errors import InputError

    make_task(task_name)
    if workers > 1 and not isinstance(policy, str):
        raise InputError("evaluate: workers > 1 needs the policy as a name ('expert', 'module:factory')")
    seeds = list(range(seed, seed + episodes))
    jobs = [(task_name, policy, s, config, render, str(save_dir)) for s in seeds]
    bar = tqdm(total=len(seeds), desc=f"eval {task_name}", disable=not progress, leave=False)
    outcomes = []
    if workers > 1 and len(jobs) > 1:
        with mp.get_context("spawn").Pool(workers) as pool:
            for out in pool.imap(_evaluate_job, jobs):
                outcomes.append(out)
                bar.update()
    else:
        for job in jobs:
            outcomes.append(_evaluate_job(job))
            bar.update()
    bar.close()
    result = TaskEvaluation(task_name, outcomes[0][0] if outcomes else str(policy), seeds)
    for _, ok, subtasks, frames in outcomes:
        result.successes.append(ok)
        result.subtask_successes.append(subtasks)
        result.frames.append(frames)
    return result


def format_table(results: list[TaskEvaluation]) -> str:
    """A plain-text success table (task, policy, successes, rate, Wilson 95 %, per-subtask rates)."""
    lines = [f"{'task':<9} {'policy':<10} {'success':>9} {'rate':>6}  {'wilson95':<13} subtasks"]
    for r in results:
        lo, hi = r.interval
        subs = r.subtask_rates()
        sub = " ".join(f"{x:.2f}" for x in subs) if len(subs) > 1 else ""
        lines.append(
            f"{r.task:<9} {r.policy:<10} {sum(r.successes):>4}/{len(r.successes):<4} {r.rate:>6.2f}  "
            f"[{lo:.2f}, {hi:.2f}]  {sub}"
        )
    return "\n".join(lines)
