"""Policies by registry: built once per evaluation run, told about the episode and robot, never the env."""

from __future__ import annotations

import pytest

from tracegen.errors import InputError


class _Recorder:
    """A do-nothing policy that records what it is given."""

    built = 0
    name = "recorder"

    def __init__(self, options=None) -> None:
        type(self).built += 1
        self.options = options
        self.episodes = []

    def reset(self, episode) -> None:
        self.episodes.append(episode)

    def act(self, observation):
        return None


def test_sim_eval_builds_its_policy_once_and_never_hands_it_the_env(tiny_config):
    from tracegen.sim.env import SimEnv
    from tracegen.sim.eval import evaluate
    from tracegen.sim.policy import POLICIES, EpisodeInfo, PolicyOptions, make_policy, register_policy

    made = []

    def factory(options):
        made.append(_Recorder(options))
        return made[-1]

    register_policy("recorder", factory)
    try:
        options = PolicyOptions(checkpoint="ckpt")
        result = evaluate(
            "ball", "recorder", 3, 5, tiny_config, render=False, progress=False, options=options
        )
        assert len(made) == 1 and made[0].options is options  # once per run, with the options given
        episodes = made[0].episodes
        assert [e.seed for e in episodes] == [5, 6, 7] and result.successes == [False] * 3
        assert all(isinstance(e, EpisodeInfo) and not isinstance(e, SimEnv) for e in episodes)
        assert episodes[0].task == "ball" and episodes[0].robot.spec.name == "fr3"
        assert episodes[0].fps == tiny_config.physics.fps
        assert type(make_policy("recorder")).__name__ == "_Recorder"
    finally:
        POLICIES.pop("recorder", None)


def test_the_tracegen_policy_reads_its_checkpoint_from_the_options_not_the_environment(monkeypatch):
    from tracegen.sim.policy import PolicyOptions, make_policy

    monkeypatch.setenv("TRACEGEN_CHECKPOINT", "/no/such/folder")  # ignored
    with pytest.raises(InputError, match="checkpoint"):
        make_policy("tracegen")
    with pytest.raises(InputError, match="not both"):
        make_policy("tracegen", PolicyOptions(checkpoint="a", server="http://127.0.0.1:1"))
    with pytest.raises(InputError, match="register_policy"):
        from tracegen.sim.policy import register_policy

        register_policy("a:b", lambda options: None)
