"""The paper's tasks (block, ball, brush, clothes) and the appendix's long-horizon sorting task."""

from __future__ import annotations

from tracegen.errors import InputError
from tracegen.sim.tasks.base import SuccessResult, Task


def task_registry() -> dict[str, type[Task]]:
    """Name -> task class."""
    from tracegen.sim.tasks.ball import BallTask
    from tracegen.sim.tasks.block import BlockTask
    from tracegen.sim.tasks.brush import BrushTask
    from tracegen.sim.tasks.clothes import ClothesTask
    from tracegen.sim.tasks.sorting import SortingTask

    registry: dict[str, type[Task]] = {
        "block": BlockTask,
        "ball": BallTask,
        "brush": BrushTask,
        "clothes": ClothesTask,
        "sorting": SortingTask,
    }
    return registry


def make_task(name: str) -> Task:
    """A task by name; raises InputError listing the known names."""
    registry = task_registry()
    if name not in registry:
        raise InputError(f"task {name!r}: unknown (known: {', '.join(sorted(registry))})")
    return registry[name]()


__all__ = ["SuccessResult", "Task", "make_task", "task_registry"]
