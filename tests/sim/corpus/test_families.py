"""Every task family: the expert succeeds, doing nothing fails, instructions follow the three styles."""

from __future__ import annotations

import numpy as np
import pytest

from tracegen.sim.corpus.embodiments import embodiment
from tracegen.sim.families import FAMILIES, make_family
from tracegen.sim.policy import ExpertPolicy, NoMotionPolicy, rollout


@pytest.mark.parametrize("family", FAMILIES)
def test_expert_succeeds_and_no_motion_fails(family, tiny_config):
    draw = embodiment("ur5e").draw(np.random.default_rng(0))
    results = {}
    for policy in (ExpertPolicy(), NoMotionPolicy()):
        env = draw.env_class(
            make_family(family, draw.reach), 1, tiny_config, robot=draw.builder, render=False
        )
        results[policy.name] = rollout(env, policy)
    assert results["expert"].success, results["expert"].detail
    assert not results["no_motion"].success, results["no_motion"].detail


@pytest.mark.parametrize("family", FAMILIES)
def test_instructions_have_the_three_styles(family):
    task = make_family(family)
    for seed in range(12):
        rng = np.random.default_rng(seed)
        layout = task.sample_layout(rng)
        direct, steps, casual = task.instructions(layout, rng)
        assert len(direct.split()) <= 10 and len(steps.split()) <= 20 and len(casual.split()) <= 15, direct
        assert casual.endswith("?") and not direct.endswith("?")
        assert len({direct, steps, casual}) == 3
