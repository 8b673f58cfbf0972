"""Generate demonstration episodes with the scripted expert: parallel workers, resumable, atomic."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from tracegen.errors import InputError
from tracegen.sim.config import SimConfig


@dataclass(frozen=True)
class GenerateResult:
    """Counts of one ``generate`` call and the episode folders it wrote or found."""

    written: int
    skipped: int
    failed_expert: int
    episodes: tuple[str, ...]


def episode_name(task: str, seed: int) -> str:
    return f"{task}_{seed:06d}"


def generate_one(
    task: str, seed: int, out: str, config: SimConfig, camera: str = "fixed"
) -> tuple[str, bool]:
    """Run the expert on one seeded episode and write it; returns (folder, expert succeeded)."""
    from tracegen.sim.camera import CAMERA_RIGS
    from tracegen.sim.env import SimEnv
    from tracegen.sim.episode import write_episode
    from tracegen.sim.policy import ExpertPolicy, rollout
    from tracegen.sim.tasks import make_task

    folder = Path(out) / episode_name(task, seed)
    rig = CAMERA_RIGS[camera](config.camera)
    with SimEnv(make_task(task), seed, config, camera=rig) as env:
        result = rollout(env, ExpertPolicy())
        write_episode(env, folder, result)
    return str(folder), bool(result.success)


def _worker(args: tuple) -> tuple[str, bool]:
    return generate_one(*args)


def generate(
    task: str,
    episodes: int,
    seed: int,
    out: str | Path,
    config: SimConfig | None = None,
    workers: int = 1,
    camera: str = "fixed",
    progress: bool = True,
) -> GenerateResult:
    """Write ``episodes`` episodes (seeds seed..seed+episodes-1) under ``out``; finished ones are skipped."""
    import multiprocessing as mp

    from tqdm import tqdm

    from tracegen.sim.camera import CAMERA_RIGS
    from tracegen.sim.episode import episode_done
    from tracegen.sim.tasks import make_task

    make_task(task)  # validate the name before starting workers
    if camera not in CAMERA_RIGS:
        raise InputError(f"camera {camera!r}: unknown (known: {', '.join(CAMERA_RIGS)})")
    if episodes < 1 or workers < 1:
        raise InputError(f"episodes and workers must be >= 1, got {episodes} and {workers}")
    config = config or SimConfig()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    todo, skipped, names = [], 0, []
    for s in range(seed, seed + episodes):
        folder = out / episode_name(task, s)
        names.append(str(folder))
        if episode_done(folder):
            skipped += 1
        else:
            todo.append((task, s, str(out), config, camera))
    failed = 0
    bar = tqdm(total=len(todo), desc=f"sim generate {task}", unit="ep", disable=not progress)
    if workers == 1 or len(todo) <= 1:
        for job in todo:
            failed += not _worker(job)[1]
            bar.update()
    else:
        # spawn: each worker gets its own GL context (forking an EGL context is unsafe).
        with mp.get_context("spawn").Pool(workers) as pool:
            for _, ok in pool.imap_unordered(_worker, todo):
                failed += not ok
                bar.update()
    bar.close()
    return GenerateResult(len(todo), skipped, failed, tuple(names))
