"""Dynamic batching: requests that arrive close together and can share a model call run as one batch.

The :class:`DynamicBatcher` lives on the server's event loop. ``submit`` queues a job and awaits its
result; one loop task takes the oldest waiting job, gathers the waiting jobs with the same key (up to
``max_batch``; it waits at most ``max_wait_s`` after the oldest arrived for more), and runs them with
``run_batch`` on a single worker thread (the model is never entered twice at once, and the event loop
keeps serving I/O meanwhile). A batch that fails is retried one job at a time, so one bad request
cannot fail its neighbours. Jobs whose caller gave up (timeout, disconnect) are dropped unrun.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import Callable, Hashable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

from tracegen.errors import TracegenError


class QueueFullError(TracegenError):
    """More jobs are waiting than the server accepts (HTTP 503)."""


@dataclass
class _Job:
    item: Any
    key: Hashable
    future: asyncio.Future
    submitted: float = field(default_factory=time.monotonic)


class DynamicBatcher:
    """See the module docstring. ``run_batch(items) -> results`` (same length and order)."""

    def __init__(
        self,
        run_batch: Callable[[Sequence[Any]], Sequence[Any]],
        max_batch: int,
        max_wait_s: float,
        max_queue: int,
        executor: ThreadPoolExecutor | None = None,
    ) -> None:
        self.run_batch = run_batch
        self.max_batch = max_batch
        self.max_wait_s = max_wait_s
        self.max_queue = max_queue
        self.executor = executor or ThreadPoolExecutor(max_workers=1, thread_name_prefix="tracegen-model")
        self._pending: list[_Job] = []
        self._wakeup = asyncio.Event()
        self._task: asyncio.Task | None = None
        self.batches_run = 0
        self.jobs_run = 0

    @property
    def queued(self) -> int:
        return len(self._pending)

    def start(self) -> None:
        """Start the loop task on the running event loop."""
        if self._task is None:
            self._task = asyncio.get_running_loop().create_task(self._loop())

    async def stop(self) -> None:
        """Cancel the loop task and every waiting job; the worker thread finishes its batch."""
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None
        for job in self._pending:
            job.future.cancel()
        self._pending.clear()
        self.executor.shutdown(wait=False, cancel_futures=True)

    def submit(self, item: Any, key: Hashable) -> asyncio.Future:
        """Queue ``item``; the returned future resolves to its result (cancel it to withdraw the job)."""
        if len(self._pending) >= self.max_queue:
            raise QueueFullError(f"server busy: {len(self._pending)} requests waiting; retry later")
        job = _Job(item, key, asyncio.get_running_loop().create_future())
        self._pending.append(job)
        self._wakeup.set()
        return job.future

    def _take(self) -> list[_Job] | float:
        """The next batch, or the seconds to wait for more jobs before taking it."""
        self._pending = [j for j in self._pending if not j.future.done()]
        if not self._pending:
            return float("inf")
        oldest = self._pending[0]
        group = [j for j in self._pending if j.key == oldest.key][: self.max_batch]
        wait = oldest.submitted + self.max_wait_s - time.monotonic()
        if len(group) < self.max_batch and wait > 0:
            return wait
        ids = {id(j) for j in group}
        self._pending = [j for j in self._pending if id(j) not in ids]
        return group

    async def _loop(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            taken = self._take()
            if isinstance(taken, float):
                self._wakeup.clear()
                with contextlib.suppress(asyncio.TimeoutError):
                    await asyncio.wait_for(self._wakeup.wait(), None if taken == float("inf") else taken)
                continue
            await self._run(loop, taken)

    async def _run(self, loop: asyncio.AbstractEventLoop, jobs: list[_Job]) -> None:
        try:
            results = await loop.run_in_executor(self.executor, self.run_batch, [j.item for j in jobs])
        except Exception as err:
            if len(jobs) == 1:
                if not jobs[0].future.done():
                    jobs[0].future.set_exception(err)
                return
            for job in jobs:  # isolate the failing request
                if not job.future.done():
                    await self._run(loop, [job])
            return
        self.batches_run += 1
        self.jobs_run += len(jobs)
        for job, result in zip(jobs, results, strict=True):
            if not job.future.done():
                job.future.set_result(result)
