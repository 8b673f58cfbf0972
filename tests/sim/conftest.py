"""Shared fixtures of the simulation tests: tiny 64x64 renders, EGL, one recorded episode per task."""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
pytest.importorskip("mujoco")


@pytest.fixture(scope="session")
def tiny_config():
    from tracegen.sim.config import sim_config

    return sim_config("tiny")


@pytest.fixture(scope="session")
def recorded_block(tiny_config):
    """A rendered, recorded expert episode of ``block`` (seed 0) and its rollout result."""
    from tracegen.sim.env import SimEnv
    from tracegen.sim.policy import ExpertPolicy, rollout
    from tracegen.sim.tasks import make_task

    env = SimEnv(make_task("block"), 0, tiny_config)
    result = rollout(env, ExpertPolicy())
    env.close()
    return env, result
