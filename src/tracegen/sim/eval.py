"""Evaluate a policy over N seeded episodes per task: success rate with a Wilson 95 % interval.

The policy is built once per run (once per worker process with ``workers`` > 1) and ``reset`` per episode.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

from tracegen.sim.config import SimConfig
from tracegen.sim.env import SimEnv
from tracegen.sim.policy import Policy, PolicyOptions, make_policy, rollout
from tracegen.sim.tasks import make_task


def wilson_interval(successes: int, trials: int, z: float = 1.959964) -> tuple[float, float]:
    """Wilson score interval (low, high) of a binomial proportion (95 % for the default z)."""
    if trials <= 0:
        return 0.0, 1.0
    p = successes / trials
    denom = 1 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denom
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denom
    # the interval always holds p; floating point can put a bound 1e-16 on the wrong side (k = 0 or n)
    return min(p, max(0.0, centre - half)), max(p, min(1.0, centre + half))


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


def build_policy(policy: str | Callable[[], Policy] | Policy, options: PolicyOptions | None = None) -> Policy:
    """A policy instance from a registered name (with ``options``), a zero-argument factory or an instance."""
    if isinstance(policy, str):
        return make_policy(policy, options)
    if isinstance(policy, Policy) and not isinstance(policy, type):
        return policy
    return policy()


def evaluate_episode(
    task_name: str,
    policy: str | Callable[[], Policy] | Policy,
    seed: int,
    config: SimConfig | None,
    render: bool,
    save_dir: str = "",
    options: PolicyOptions | None = None,
) -> tuple[str, bool, tuple[bool, ...], int]:
    """One seeded episode: (policy name, success, per-subtask success, frames).

    ``policy``: an instance (reused: ``reset`` per episode), or a name / factory built for this episode.
    ``save_dir``: also record the rollout and write it as an episode folder ``<task>_<policy>_<seed>``.
    """
    pol = build_policy(policy, options)
    save = bool(save_dir)
    with SimEnv(make_task(task_name), seed, config, render=render or save, record=save) as env:
        r = rollout(env, pol)
        if save:
            from pathlib import Path

            from tracegen.sim.episode import write_episode

            name = f"{task_name}_{pol.name}_{seed:06d}".replace("/", "_").replace(":", "_")
            write_episode(env, Path(save_dir) / name, r, extra={"policy": pol.name})
    return pol.name, r.success, r.subtasks, env.frame + 1


_WORKER_POLICY: Policy | None = None
"""The policy of an evaluation worker process, built once by :func:`_init_worker`."""


def _init_worker(name: str, options: PolicyOptions | None) -> None:
    global _WORKER_POLICY
    _WORKER_POLICY = make_policy(name, options)


def _evaluate_job(args: tuple) -> tuple[str, bool, tuple[bool, ...], int]:
    task_name, _, seed, config, render, save_dir = args
    return evaluate_episode(task_name, _WORKER_POLICY, seed, config, render, save_dir)


def evaluate(
    task_name: str,
    policy: str | Callable[[], Policy] | Policy,
    episodes: int,
    seed: int = 0,
    config: SimConfig | None = None,
    render: bool = True,
    progress: bool = True,
    workers: int = 1,
    save_dir: str = "",
    options: PolicyOptions | None = None,
) -> TaskEvaluation:
    """Run ``episodes`` seeded episodes (seeds seed, seed+1, ...) of a task with a policy.

    ``policy`` is a registered name for :func:`make_policy` (built with ``options``), a zero-argument
    factory or a policy instance; it is built once for the run and ``reset`` per episode. ``workers`` > 1
    runs episodes in spawned processes that each build the policy once (names only, since factories may
    not pickle); ``save_dir`` writes every rollout as an episode folder (with ground truth).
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
        ctx = mp.get_context("spawn")
        with ctx.Pool(workers, initializer=_init_worker, initargs=(policy, options)) as pool:
            for out in pool.imap(_evaluate_job, jobs):
                outcomes.append(out)
                bar.update()
    else:
        built = build_policy(policy, options)
        for task, _, s, cfg, rend, save in jobs:
            outcomes.append(evaluate_episode(task, built, s, cfg, rend, save))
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
