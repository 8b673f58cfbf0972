"""A TraceForge run: episodes -> Parquet shards, on one process, local worker processes
(``workers``) or Ray (``engine="ray"``); finished episodes are kept for ``resume``.

Each episode goes through :class:`tracegen.forge.forger.EpisodeForger`; a failing episode is reported
in the :class:`~tracegen.forge.summary.ForgeSummary` and the run goes on.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Iterator, Sequence
from pathlib import Path

from tracegen.errors import ConfigError, InputError
from tracegen.forge.config import ForgeConfig
from tracegen.forge.episode import EpisodeRef
from tracegen.forge.forger import EpisodeForger, forge_task
from tracegen.forge.ray_engine import RayEngineConfig, RayRunStats, iter_ray_results
from tracegen.forge.summary import EpisodeResult, ForgeSummary
from tracegen.forge.writer import DatasetWriter


def _iter_results(
    config: ForgeConfig,
    todo: Sequence[EpisodeRef],
    cache_dir: str | None,
    workers: int,
    engine: str,
    ray_address: str | None,
    ray_stats: RayRunStats | None = None,
) -> Iterator[EpisodeResult]:
    tasks = [(config, ref, cache_dir) for ref in todo]
    if engine == "ray":
        yield from _iter_ray(tasks, workers, ray_address, ray_stats)
        return
    if engine != "local":
        raise ConfigError(f"engine {engine!r}: expected local or ray")
    if workers <= 1 or len(tasks) <= 1:
        forger = EpisodeForger(config, cache_dir)
        for _, ref, _ in tasks:
            yield forger.forge(ref)
        return
    import multiprocessing

    # forkserver: workers fork from a clean single-threaded server that imported the pipeline once, so
    # they start fast (no per-worker torch/OpenCV import) without forking a multi-threaded parent.
    method = "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn"
    context = multiprocessing.get_context(method)
    if method == "forkserver":
        context.set_forkserver_preload(["tracegen.forge.forger"])
    with context.Pool(processes=workers) as pool:
        yield from pool.imap_unordered(forge_task, tasks, chunksize=1)


def _iter_ray(
    tasks: list[tuple[ForgeConfig, EpisodeRef, str | None]],
    workers: int,
    address: str | None,
    stats: RayRunStats | None = None,
) -> Iterator[EpisodeResult]:
    """Episodes as Ray tasks (:mod:`tracegen.forge.ray_engine`): bounded in flight, killed workers retried."""
    config = RayEngineConfig(address=address, workers=max(1, workers))
    ids = [ref.episode_id for _, ref, _ in tasks]

    def died(episode_id: str, message: str) -> EpisodeResult:
        return EpisodeResult(episode_id, error=message)

    yield from iter_ray_results(_forge_task_parts, tasks, config, ids, died, stats)


def _forge_task_parts(config: ForgeConfig, ref: EpisodeRef, cache_dir: str | None) -> EpisodeResult:
    return forge_task((config, ref, cache_dir))


def run_forge(
    refs: Sequence[EpisodeRef],
    output: str | Path,
    config: ForgeConfig | None = None,
    workers: int = 1,
    engine: str = "local",
    ray_address: str | None = None,
    resume: bool = True,
    progress: bool = False,
    ray_stats: RayRunStats | None = None,
) -> ForgeSummary:
    """Forge ``refs`` into the dataset at ``output`` (created or resumed); returns the summary.
    ``ray_stats`` (engine ``ray``) is filled with what the scheduler saw (tasks in flight, deaths)."""
    config = config or ForgeConfig()
    output = Path(output)
    ids = Counter(r.episode_id for r in refs)
    dupes = sorted(k for k, v in ids.items() if v > 1)
    if dupes:
        raise InputError(f"duplicate episode id(s) {dupes[:3]}: give each source a distinct --source-name")
    sources = sorted(
        {(r.source, r.path if r.kind == "lerobot" else str(Path(r.path).parent), r.kind) for r in refs}
    )
    writer = DatasetWriter(
        output,
        config.trace,
        forge_config=config,
        sources=[{"name": n, "path": p, "kind": k} for n, p, k in sources],
        rows_per_shard=config.writer.rows_per_shard,
        compression=config.writer.compression,
        resume=resume,
    )
    done = writer.done_episodes
    todo = [r for r in refs if r.episode_id not in done]
    summary = ForgeSummary(
        str(output),
        episodes_total=len(refs),
        episodes_resumed=len(refs) - len(todo),
        engine=engine,
        workers=workers,
        damaged_shards=list(writer.damaged),
    )
    cache_dir = config.instructions.cache_dir or str(output / ".vlm_cache")
    start = time.perf_counter()
    results = _iter_results(config, todo, cache_dir, workers, engine, ray_address, ray_stats)
    if progress:
        from tqdm import tqdm

        results = tqdm(results, total=len(todo), desc="forge", unit="episode")
    received = 0
    try:
        for result in results:
            received += 1
            summary.add(result)
            if result.error is not None:
                writer.add_failure(result.episode_id, result.error)
            else:
                writer.add(result.episode_id, result.rows, result.rejected)
    except BaseException:
        # Keep finished episodes for --resume (e.g. on Ctrl-C), but a run that failed before any
        # episode finished (missing backend, bad config) leaves no dataset behind.
        if received:
            writer.close()
        raise
    else:
        writer.close()
    finally:
        summary.seconds = time.perf_counter() - start
    return summary
