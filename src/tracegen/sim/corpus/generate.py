"""Generate the cross-embodiment corpus: a seeded plan, parallel workers, resumable, atomic episodes.

:func:`plan_corpus` draws every episode's (embodiment, camera, task, resolution, seed) from the config's
weights with one seeded generator, so a rerun with the same config and ``--episodes`` plans the same
episodes and :func:`generate_corpus` skips the finished ones. Each episode is an RGB-D episode folder
(docs/data-format.md §2) written atomically by the suite's writer, with a ``corpus`` block in its
``meta.json``. At the end ``corpus.json`` (config, counts) and ``summary.md`` (counts by embodiment,
camera and task) are (re)written from the folders on disk.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from tracegen.errors import InputError
from tracegen.io import atomic_write_text
from tracegen.sim.corpus.config import CorpusConfig

CORPUS_FORMAT = "tracegen.sim_corpus"
CORPUS_VERSION = 1
SEED_STRIDE = 1_000_003


@dataclass(frozen=True)
class EpisodePlan:
    """One planned episode: folder name, embodiment, camera kind, task family, image size, seed."""

    index: int
    name: str
    embodiment: str
    camera: str
    task: str
    width: int
    height: int
    seed: int


def _pick(rng: np.random.Generator, weights, allowed=None) -> str:
    pairs = [(n, float(w)) for n, w in weights if allowed is None or n in allowed]
    total = sum(w for _, w in pairs)
    if total <= 0:
        raise InputError(f"no choice with positive weight among {[n for n, _ in pairs]}")
    p = np.array([w for _, w in pairs]) / total
    return pairs[int(rng.choice(len(pairs), p=p))][0]


def validate_names(config: CorpusConfig) -> None:
    """Raise InputError naming an unknown embodiment, camera or task in the weights."""
    from tracegen.sim.cameras_extra import CORPUS_CAMERA_RIGS
    from tracegen.sim.corpus.embodiments import EMBODIMENTS
    from tracegen.sim.families import FAMILIES

    known = {"embodiments": EMBODIMENTS, "cameras": ("fixed", *CORPUS_CAMERA_RIGS), "tasks": FAMILIES}
    for field_name, names in known.items():
        for name, _ in getattr(config, field_name):
            if name not in names:
                raise InputError(f"corpus {field_name}: unknown {name!r} (known: {', '.join(names)})")


def plan_corpus(config: CorpusConfig, episodes: int) -> list[EpisodePlan]:
    """The first ``episodes`` planned episodes (a prefix of the same infinite plan for any count)."""
    validate_names(config)
    out = []
    for i in range(episodes):
        rng = np.random.default_rng(np.random.SeedSequence([config.seed, i, 0xC0]))
        emb = _pick(rng, config.embodiments)
        cams = None if emb in config.egocentric_for else [n for n, _ in config.cameras if n != "egocentric"]
        cam = _pick(rng, config.cameras, cams)
        task = _pick(rng, config.tasks)
        w, h = config.resolutions[int(rng.integers(len(config.resolutions)))]
        seed = int(rng.integers(0, 2**31 - 1))
        out.append(EpisodePlan(i, f"{i:06d}_{emb}_{task}_{cam}", emb, cam, task, int(w), int(h), seed))
    return out


def make_camera(kind: str, follow_body: str, sim_config=None):
    """A corpus camera rig by kind (``fixed``: wide random static poses, ``handheld``, ``egocentric``, which
    follows ``follow_body``). ``sim_config`` is unused (kept for call compatibility)."""
    from tracegen.sim.camera import FixedCameraRig
    from tracegen.sim.cameras_extra import (
        CORPUS_FIXED_CAMERA,
        EgocentricCameraRig,
        GazeConfig,
        HandheldCameraRig,
    )

    if kind == "fixed":
        return FixedCameraRig(CORPUS_FIXED_CAMERA)
    if kind == "handheld":
        return HandheldCameraRig()
    if kind == "egocentric":
        return EgocentricCameraRig(gaze=GazeConfig(follow_body=follow_body))
    raise InputError(f"camera {kind!r}: unknown (known: fixed, handheld, egocentric)")


def generate_episode(plan: EpisodePlan, out: str, config: CorpusConfig) -> dict[str, Any]:
    """Run the expert on one planned episode (redrawing failures) and write it; returns its summary row."""
    from tracegen.sim.config import RenderConfig, sim_config
    from tracegen.sim.corpus.embodiments import embodiment
    from tracegen.sim.episode import write_episode
    from tracegen.sim.families import make_family
    from tracegen.sim.policy import ExpertPolicy, rollout

    base = sim_config(config.sim_preset)
    sim = replace(base, render=replace(base.render, width=plan.width, height=plan.height))
    RenderConfig(**asdict(sim.render))  # validates the size
    folder = Path(out) / plan.name
    start = time.perf_counter()
    attempt = 0
    reason = ""
    for attempt in range(config.max_attempts):
        seed = plan.seed + attempt * SEED_STRIDE
        draw = embodiment(plan.embodiment).draw(np.random.default_rng(np.random.SeedSequence([seed, 0xE3])))
        camera = make_camera(plan.camera, draw.follow_body, sim)
        task = make_family(plan.task, draw.reach)
        try:
            env = draw.env_class(task, seed, sim, camera=camera, robot=draw.builder)
        except InputError as err:
            # This seed's layout does not fit the embodiment's reach (or is out of IK reach): redraw,
            # and keep the reason in case every attempt fails.
            reason = str(err)
            continue
        with env:
            result = rollout(env, ExpertPolicy())
            last = attempt + 1 == config.max_attempts
            reason = "" if result.success else "the scripted expert failed"
            if result.success or last:
                if not result.success and not config.keep_failed:
                    break
                extra = {
                    "corpus": {
                        "index": plan.index,
                        "embodiment": plan.embodiment,
                        "embodiment_variant": draw.variant,
                        "camera": plan.camera,
                        "family": plan.task,
                        "attempt": attempt,
                        "plan_seed": plan.seed,
                        "human": plan.embodiment == "hand",
                    }
                }
                write_episode(env, folder, result, extra)
                break
    return {
        "name": plan.name,
        "embodiment": plan.embodiment,
        "camera": plan.camera,
        "task": plan.task,
        "written": folder.is_dir(),
        "attempts": attempt + 1,
        "dropped_reason": "" if folder.is_dir() else reason,
        "seconds": time.perf_counter() - start,
    }


def _worker(args: tuple) -> dict[str, Any]:
    return generate_episode(*args)


@dataclass(frozen=True)
class CorpusResult:
    """Counts of one :func:`generate_corpus` call; ``rows`` are the summary rows of the episodes run now."""

    planned: int
    written: int
    skipped: int
    dropped: int
    seconds: float
    rows: tuple[dict[str, Any], ...]

    @property
    def episodes_per_minute(self) -> float:
        return 60.0 * self.written / self.seconds if self.seconds > 0 else 0.0


def generate_corpus(
    out: str | Path,
    episodes: int,
    config: CorpusConfig | None = None,
    workers: int = 1,
    progress: bool = True,
) -> CorpusResult:
    """Plan ``episodes`` episodes and write the missing ones under ``out`` with ``workers`` processes."""
    import multiprocessing as mp

    from tqdm import tqdm

    from tracegen.sim.corpus.summary import write_summary
    from tracegen.sim.episode import episode_done

    config = config or CorpusConfig()
    if episodes < 1 or workers < 1:
        raise InputError(f"episodes and workers must be >= 1, got {episodes} and {workers}")
    plans = plan_corpus(config, episodes)  # validates the names before anything is written
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    todo = [p for p in plans if not episode_done(out / p.name)]
    skipped = len(plans) - len(todo)
    rows = []
    start = time.perf_counter()
    bar = tqdm(total=len(todo), desc="sim corpus", unit="ep", disable=not progress)
    jobs = [(p, str(out), config) for p in todo]
    if workers == 1 or len(jobs) <= 1:
        for job in jobs:
            rows.append(_worker(job))
            bar.update()
    else:
        # spawn: each worker gets its own GL context (forking an EGL context is unsafe).
        with mp.get_context("spawn").Pool(workers) as pool:
            for row in pool.imap_unordered(_worker, jobs):
                rows.append(row)
                bar.update()
    bar.close()
    seconds = time.perf_counter() - start
    written = sum(r["written"] for r in rows)
    card = {
        "format": CORPUS_FORMAT,
        "version": CORPUS_VERSION,
        "config": asdict(config),
        "planned": len(plans),
        "held_out": "see tracegen.sim.families.held_out",
    }
    atomic_write_text(out / "corpus.json", json.dumps(card, indent=1))
    write_summary(out)
    return CorpusResult(len(plans), written, skipped, len(rows) - written, seconds, tuple(rows))
