"""TraceForge on Ray: one Ray task per episode, streamed with a bounded number of tasks in flight.

The driver (the process that called :func:`tracegen.forge.pipeline.run_forge`) submits at most
``tasks_per_worker * workers`` episodes at a time and writes each result as it arrives, so the
driver's memory and the object store hold a bounded number of episodes whatever the number of
sources (10k measured in ``docs/scale.md``). A task whose worker process dies (killed, out of
memory, node lost) is rerun by Ray up to ``max_retries`` times; only a finished task's result
reaches the writer, so a retried episode is written once. An episode whose worker still dies after
the retries becomes one failed episode (named in the summary; a resumed run retries it).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

from tracegen.errors import BackendUnavailableError, InputError, TracegenError

RAY_MISSING = (
    "engine 'ray' needs Ray, which is not installed: pip install 'ray[data]' (extra tracegen[dist]); "
    "or run on local processes with --workers N"
)


@dataclass(frozen=True)
class RayEngineConfig:
    """How episodes are scheduled on Ray.

    address: a running cluster (``ray://head:10001``, ``head:6379`` or ``auto``); None starts a fresh
        local instance with ``workers`` CPUs (and stops it at the end of the run).
    workers: CPUs of the local instance, and the unit of the in-flight bound.
    tasks_per_worker: episodes submitted but not yet received, per worker (bounds memory).
    cpus_per_task: Ray CPUs each episode task reserves (OpenCV runs one thread per task).
    max_retries: reruns of a task whose worker process died.
    """

    address: str | None = None
    workers: int = 1
    tasks_per_worker: int = 2
    cpus_per_task: float = 1.0
    max_retries: int = 3

    @property
    def max_in_flight(self) -> int:
        return max(1, self.tasks_per_worker * max(1, self.workers))


@dataclass
class RayRunStats:
    """What the scheduler saw: tasks submitted, the most in flight at once, worker deaths given up on."""

    submitted: int = 0
    received: int = 0
    max_in_flight: int = 0
    worker_deaths: list[str] = field(default_factory=list)


def import_ray() -> Any:
    """The ``ray`` module, or :class:`BackendUnavailableError` saying what to install."""
    try:
        import ray
    except ImportError:
        raise BackendUnavailableError(RAY_MISSING) from None
    if ray is None:  # a blocked import (sys.modules["ray"] = None) reads as "not installed"
        raise BackendUnavailableError(RAY_MISSING)
    return ray


def connect(ray: Any, config: RayEngineConfig) -> bool:
    """Join ``config.address`` or start a local instance; True if this call started it (so stops it)."""
    if ray.is_initialized():
        return False
    try:
        if config.address:
            ray.init(address=config.address)
        else:
            ray.init(address="local", num_cpus=max(1, config.workers), include_dashboard=False)
    except (ConnectionError, TimeoutError, ValueError) as err:
        where = config.address or "a local instance"
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise InputError(f"--ray-address {where}: cannot start or join Ray ({first})") from None
    return True


def iter_ray_results(
    fn: Callable[..., Any],
    tasks: Sequence[tuple[Any, ...]],
    config: RayEngineConfig,
    episode_ids: Sequence[str],
    on_death: Callable[[str, str], Any],
    stats: RayRunStats | None = None,
) -> Iterator[Any]:
    """``fn(*task)`` for every task as Ray tasks, results in completion order.

    The first element of every task is shared (the forge config) and put in the object store once.
    ``on_death(episode_id, message)`` builds the result of an episode whose worker kept dying.
    """
    ray = import_ray()
    stats = stats if stats is not None else RayRunStats()
    if not tasks:  # everything already done (a resumed run): no cluster to start
        return
    started = connect(ray, config)
    try:
        remote = ray.remote(num_cpus=config.cpus_per_task, max_retries=config.max_retries)(fn)
        shared = ray.put(tasks[0][0])
        queue = deque(range(len(tasks)))
        pending: dict[Any, int] = {}
        while queue or pending:
            while queue and len(pending) < config.max_in_flight:
                i = queue.popleft()
                pending[remote.remote(shared, *tasks[i][1:])] = i
                stats.submitted += 1
            stats.max_in_flight = max(stats.max_in_flight, len(pending))
            done, _ = ray.wait(list(pending), num_returns=1)
            i = pending.pop(done[0])
            stats.received += 1
            yield _get(ray, done[0], episode_ids[i], on_death, stats)
    finally:
        if started:
            ray.shutdown()


def _get(ray: Any, ref: Any, episode_id: str, on_death: Callable[[str, str], Any], stats: RayRunStats) -> Any:
    errors = getattr(ray, "exceptions", None)
    died = tuple(
        getattr(errors, name)
        for name in ("WorkerCrashedError", "NodeDiedError", "OutOfMemoryError")
        if errors is not None and hasattr(errors, name)
    )
    task_error = getattr(errors, "RayTaskError", ()) if errors is not None else ()
    try:
        return ray.get(ref)
    except died as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        message = f"the Ray worker died running this episode, after retries ({type(err).__name__}: {first})"
        stats.worker_deaths.append(episode_id)
        return on_death(episode_id, message)
    except task_error as err:  # an error the episode raised on purpose: raise it as itself
        cause = getattr(err, "cause", None)
        if isinstance(cause, TracegenError):
            raise cause from None
        raise
