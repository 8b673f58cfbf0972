"""The policy interface of ``tracegen sim eval``, the policy registry and the two reference policies.

A policy is told, once per episode, what a real robot's controller knows (:class:`EpisodeInfo`: the
task's name, the seed, the control rate and the robot's description and robot-only model), never the
environment. It maps an :class:`~tracegen.sim.env.Observation` (RGB, depth, K, ``T_base_cam``,
instruction, joint state, gripper command) to a :class:`~tracegen.sim.trajectory.JointTrajectory`, or
``None`` when it is done with the current subtask. :func:`rollout` calls it until it returns ``None``
(at most ``max_calls`` per subtask), running each returned trajectory, then lets the scene settle and
checks success. Privileged references (the scripted expert) say so (``privileged = True``) and are
also given the environment through ``attach``.

Policies are built by name from :data:`POLICIES` (:func:`make_policy`, with :class:`PolicyOptions`
such as a checkpoint), once per evaluation run; :func:`register_policy` adds one.
"""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

from tracegen.errors import InputError
from tracegen.robots import RobotModel
from tracegen.sim.config import SimConfig
from tracegen.sim.env import Observation, SimEnv
from tracegen.sim.tasks.base import SuccessResult
from tracegen.sim.trajectory import JointTrajectory


@dataclass(frozen=True)
class EpisodeInfo:
    """What a policy is told at the start of an episode (nothing about objects).

    task / seed: the episode's task name and seed.  fps: frames per second of the trajectories it
    returns (one row per frame).  robot: the robot's description and robot-only model (for IK).
    sim_config: the simulator's config, for privileged references that re-simulate the episode.
    """

    task: str
    seed: int
    fps: float
    robot: RobotModel
    sim_config: SimConfig


def episode_info(env: SimEnv) -> EpisodeInfo:
    """The :class:`EpisodeInfo` of ``env``'s episode."""
    return EpisodeInfo(env.task.name, env.seed, env.config.physics.fps, env.robot_alone, env.config)


@runtime_checkable
class Policy(Protocol):
    """observe -> act. ``reset`` is called once per episode with its :class:`EpisodeInfo`."""

    name: str

    def reset(self, episode: EpisodeInfo) -> None: ...

    def act(self, observation: Observation) -> JointTrajectory | None: ...


class ExpertPolicy:
    """The task's scripted expert (privileged: it reads object poses from the simulator)."""

    name = "expert"
    privileged = True

    def __init__(self) -> None:
        self._env: SimEnv | None = None
        self._done_subtasks: set[int] = set()

    def reset(self, episode: EpisodeInfo) -> None:
        self._env = None
        self._done_subtasks = set()

    def attach(self, env: SimEnv) -> None:
        """Privileged access to the episode's simulator (called by :func:`rollout` after ``reset``)."""
        self._env = env

    def act(self, observation: Observation) -> JointTrajectory | None:
        if self._env is None:
            raise InputError("ExpertPolicy.act called before reset and attach")
        if observation.subtask in self._done_subtasks:
            return None
        self._done_subtasks.add(observation.subtask)
        return self._env.task.expert(self._env, observation.subtask)


class NoMotionPolicy:
    """Does nothing: the reference that success checks must reject."""

    name = "no_motion"

    def reset(self, episode: EpisodeInfo) -> None:
        return None

    def act(self, observation: Observation) -> JointTrajectory | None:
        return None


@dataclass(frozen=True)
class PolicyOptions:
    """Settings a policy factory may read (all optional; factories ignore what they do not use).

    checkpoint: a TraceGen checkpoint folder.  server: or a ``tracegen serve`` URL, with ``token``.
    replan_every: re-plan every k frames (0: never).  device: the torch device a local checkpoint runs on.
    track_only: a local checkpoint predicts only the end-effector's track (no decoder; see
        :class:`tracegen.control.policy.ModelPredictor`).
    """

    checkpoint: str = ""
    server: str = ""
    token: str | None = None
    replan_every: int = 0
    device: str = "cpu"
    track_only: bool = False


PolicyFactory = Callable[[PolicyOptions], Any]
"""Builds a policy from :class:`PolicyOptions` (a zero-argument callable works too)."""

POLICIES: dict[str, PolicyFactory | str] = {
    "expert": lambda options: ExpertPolicy(),
    "no_motion": lambda options: NoMotionPolicy(),
    "ground_truth": "tracegen.control.policy:ground_truth_policy",
    "tracegen": "tracegen.control.policy:tracegen_policy",
}
"""The policy registry: name -> factory, or ``"module:factory"`` for policies outside the simulator
package (imported when first used)."""


def register_policy(name: str, factory: PolicyFactory | str) -> None:
    """Add (or replace) a named policy: a factory of :class:`PolicyOptions` or ``"module:factory"``."""
    if not name or ":" in name:
        raise InputError(f"register_policy: a policy name has no ':' and is not empty, got {name!r}")
    POLICIES[name] = factory


def _import_factory(path: str) -> Callable[..., Any]:
    module_name, attr = path.split(":", 1)
    try:
        factory = getattr(importlib.import_module(module_name), attr)
    except (ImportError, AttributeError) as err:
        raise InputError(f"policy {path!r}: cannot import ({err})") from None
    if not callable(factory):
        raise InputError(f"policy {path!r}: {attr} is a {type(factory).__name__}, not a factory function")
    return factory


def policy_factory(name: str) -> Callable[..., Any]:
    """The factory behind a registered name or ``package.module:factory`` (checked without building)."""
    entry = POLICIES.get(name, name)
    if callable(entry):
        return entry
    if ":" not in entry:
        raise InputError(f"policy {name!r}: not one of {sorted(POLICIES)} nor 'module:factory'")
    return _import_factory(entry)


def _takes_options(factory: Callable[..., Any]) -> bool:
    try:
        params = inspect.signature(factory).parameters.values()
    except (TypeError, ValueError):  # builtins without a signature
        return False
    return any(p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD, p.VAR_POSITIONAL) for p in params)


def make_policy(name: str, options: PolicyOptions | None = None) -> Policy:
    """Build a registered policy (``expert``, ``no_motion``, ``ground_truth``, ``tracegen``, ...) or
    ``package.module:factory`` with ``options``. Factories without parameters are called bare."""
    factory = policy_factory(name)
    policy = factory(options or PolicyOptions()) if _takes_options(factory) else factory()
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
    policy.reset(episode_info(env))
    if getattr(policy, "privileged", False):
        policy.attach(env)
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
        opening=env.opening,
    )
