"""The policy interface of ``tracegen sim eval`` and the two reference policies.

A policy maps an :class:`~tracegen.sim.env.Observation` (RGB, depth, K, ``T_base_cam``, instruction,
joint state) to a :class:`~tracegen.sim.trajectory.JointTrajectory`, or ``None`` when it is done with
the current subtask. :func:`rollout` calls it until it returns ``None`` (at most ``max_calls`` per
subtask), running each returned trajectory, then lets the scene settle and checks success.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

from tracegen.errors import InputError
from tracegen.sim.env import Observation, SimEnv
from tracegen.sim.tasks.base import SuccessResult
from tracegen.sim.trajectory import JointTrajectory


@runtime_checkable
class Policy(Protocol):
    """observe -> act. ``reset`` is called once per episode with the env (policies must not read privileged
    state from it unless they are privileged references such as the scripted expert)."""

    name: str

    def reset(self, env: SimEnv) -> None: ...

    def act(self, observation: Observation) -> JointTrajectory | None: ...


class ExpertPolicy:
    """The task's scripted expert (privileged: it reads object poses from the simulator)."""

    name = "expert"

    def __init__(self) -> None:
        self._env: SimEnv | None = None
        self._done_subtasks: set[int] = set()

    def reset(self, env: SimEnv) -> None:
        self._env = env
        self._done_subtasks = set()

    def act(self, observation: Observation) -> JointTrajectory | None:
        if self._env is None:
            raise InputError("ExpertPolicy.act called before reset")
        if observation.subtask in self._done_subtasks:
            return None
        self._done_subtasks.add(observation.subtask)
        return self._env.task.expert(self._env, observation.subtask)


class NoMotionPolicy:
    """Does nothing: the reference that success checks must reject."""

    name = "no_motion"

    def reset(self, env: SimEnv) -> None:
        return None

    def act(self, observation: Observation) -> JointTrajectory | None:
        return None


BUILTIN_POLICIES = {"expert": ExpertPolicy, "no_motion": NoMotionPolicy}
POLICY_ALIASES = {
    "ground_truth": "tracegen.control.policy:ground_truth_policy",
    "tracegen": "tracegen.control.policy:tracegen_policy",
}
"""Short names for policies that live outside the simulator package."""


def policy_factory(name: str) -> Callable[[], Any]:
    """The factory behind a policy name (checked without building the policy); see :func:`make_policy`."""
    if name in BUILTIN_POLICIES:
        return BUILTIN_POLICIES[name]
    name = POLICY_ALIASES.get(name, name)
    if ":" not in name:
        raise InputError(f"policy {name!r}: not one of {sorted(BUILTIN_POLICIES)} nor 'module:factory'")
    module_name, attr = name.split(":", 1)
    try:
        factory = getattr(importlib.import_module(module_name), attr)
    except (ImportError, AttributeError) as err:
        raise InputError(f"policy {name!r}: cannot import ({err})") from None
    if not callable(factory):
        raise InputError(f"policy {name!r}: {attr} is a {type(factory).__name__}, not a factory function")
    return factory


def make_policy(name: str) -> Policy:
    """A built-in policy, an alias (``ground_truth``, ``tracegen``) or ``package.module:factory``."""
    policy = policy_factory(name)()
    if not isinstance(policy, Policy):
        raise InputError(
            f"policy {name!r}: factory returned {type(policy).__name__}, which lacks reset/act/name"
        )
    return policy


@dataclass
class RolloutResult:
    """Success of one episode, per-subtask success measured right after each subtask, and the frame count."""

    success: bool
    subtasks: tuple[bool, ...]
    final: SuccessResult
    num_frames: int
    detail: dict[str, Any] = field(default_factory=dict)


def rollout(env: SimEnv, policy: Policy, max_calls: int = 4, settle_s: float = 0.6) -> RolloutResult:
    """Run ``policy`` on every subtask of ``env.task`` (scripted set-up first), then check success."""
    task = env.task
    policy.reset(env)
    flags = []
    for k in range(task.num_subtasks):
        env.subtask = k
        start = env.frame
        task.before_subtask(env, k)
        for _ in range(max_calls):
            trajectory = policy.act(env.observe() if env.renderer is not None else _blind_observation(env))
            if trajectory is None:
                break
            env.execute(trajectory)
        env.hold(settle_s)
        flags.append(task.subtask_success(env, k))
        if task.num_subtasks > 1 and env.record:
            end = env.frame + 1 if k == task.num_subtasks - 1 else env.frame
            env.recording.events.append((f"subtask:{task.subtask_names[k]}", start, end))
    final = task.success(env)
    return RolloutResult(final.success, tuple(flags), final, env.recording.num_frames, final.detail)


def _blind_observation(env: SimEnv) -> Observation:
    """An observation without images, for rendering-free evaluation of state-based policies."""
    import numpy as np

    from tracegen import geometry

    T_world_cam = env.camera.pose_at(env.frame)
    instr = env.task.subtask_instructions(env.layout, env.subtask, env.instructions)
    return Observation(
        rgb=np.zeros((0, 0, 3), np.uint8),
        depth=np.zeros((0, 0), np.float32),
        K=env.camera.intrinsics(env.config.render.width, env.config.render.height),
        T_base_cam=geometry.invert_transform(env.T_world_base()) @ T_world_cam,
        T_world_cam=T_world_cam,
        instruction=instr[0],
        instructions=instr,
        q=env.robot.q(env.data),
        gripper_width=env.robot.gripper_width(env.data),
        frame=env.frame,
        subtask=env.subtask,
    )
