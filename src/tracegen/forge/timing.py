"""Seconds spent per forge stage, summed over an episode (and over a run by the summary)."""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Iterator
from typing import Any

STAGES = ("decode", "chunking", "tracking", "depth_pose", "lift_retarget", "instructions", "encode")
"""The stages a forge run times, in pipeline order."""


class StageTimer:
    """Seconds spent per stage (see ``STAGES``)."""

    def __init__(self) -> None:
        self.seconds: Counter[str] = Counter()

    def timed(self, stage: str, iterator: Iterator[Any]) -> Iterator[Any]:
        while True:
            start = time.perf_counter()
            try:
                item = next(iterator)
            except StopIteration:
                self.seconds[stage] += time.perf_counter() - start
                return
            self.seconds[stage] += time.perf_counter() - start
            yield item

    def add(self, stage: str, start: float) -> None:
        self.seconds[stage] += time.perf_counter() - start
