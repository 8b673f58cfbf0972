"""The task interface: randomised layout, scene objects, instructions, scripted expert, success check."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tracegen.sim.trajectory import JointTrajectory


@dataclass(frozen=True)
class SuccessResult:
    """Outcome read from simulator state: overall success, per-subtask flags, and the measured quantities."""

    success: bool
    subtasks: tuple[bool, ...]
    detail: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        # Checks compute with numpy; keep plain Python types so results serialise to JSON.
        object.__setattr__(self, "success", bool(self.success))
        object.__setattr__(self, "subtasks", tuple(bool(x) for x in self.subtasks))
        object.__setattr__(self, "detail", {k: _plain(v) for k, v in self.detail.items()})


def _plain(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return value


class Task(ABC):
    """One manipulation task. Subclasses set ``name``, ``starts_grasped`` and implement the abstract methods.

    starts_grasped: the episode begins with the object already in the gripper (the paper's comparison
        protocol for placing tasks); tasks with subtasks run :meth:`before_subtask` (a scripted grasp).
    subtask_names: labels of consecutive subtasks (a single-step task has one).
    settle_s: physics time run after reset before frame 0, so objects rest.
    """

    name: str = "task"
    starts_grasped: bool = False
    subtask_names: tuple[str, ...] = ("main",)
    settle_s: float = 0.3
    expert_max_calls: int = 1

    @property
    def num_subtasks(self) -> int:
        return len(self.subtask_names)

    @abstractmethod
    def sample_layout(self, rng: np.random.Generator) -> dict[str, Any]:
        """A JSON-able random layout (object positions, colours, sizes)."""

    @abstractmethod
    def build(self, spec, layout: dict[str, Any]) -> list:
        """Add the task's objects to ``spec``; return the grasp-assist :class:`GraspGroup` list."""

    @abstractmethod
    def reset(self, env) -> None:
        """Put objects and robot in their start state (after compile; ``env.layout`` holds the layout)."""

    @abstractmethod
    def instructions(self, layout: dict[str, Any], rng: np.random.Generator) -> tuple[str, str, str]:
        """Three phrasings: direct imperative (<= 10 words), step-by-step (<= 20), casual request (<= 15)."""

    def subtask_instructions(
        self, layout: dict[str, Any], subtask: int, instructions: tuple[str, str, str]
    ) -> tuple[str, str, str]:
        """Instructions of one subtask (single-step tasks: the episode's instructions)."""
        return instructions

    def before_subtask(self, env, subtask: int) -> None:
        """Scripted set-up run before the policy acts on ``subtask`` (e.g. the appendix's scripted grasp)."""
        return None

    @abstractmethod
    def expert(self, env, subtask: int) -> JointTrajectory:
        """The scripted expert's trajectory for ``subtask`` from the current state (privileged state)."""

    @abstractmethod
    def success(self, env) -> SuccessResult:
        """Success from simulator state."""

    def subtask_success(self, env, subtask: int) -> bool:
        """Whether ``subtask`` is achieved now (single-step tasks: overall success)."""
        return self.success(env).success
