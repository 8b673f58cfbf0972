"""Wiring between the sim suite and its neighbours: corpus verb, robot registry, policy aliases, layouts."""

import os

import pytest

from tracegen.cli import main


def test_sim_corpus_is_a_sub_verb_of_tracegen_sim(capsys):
    with pytest.raises(SystemExit) as info:
        main(["sim", "corpus", "--help"])
    assert info.value.code == 0
    assert "--episodes" in capsys.readouterr().out


def test_every_arm_of_the_corpus_is_in_the_robot_registry():
    from tracegen.robots import ROBOTS, robot_builder

    assert {"fr3", "ur5e", "small_arm", "bimanual"} <= set(ROBOTS)
    assert type(robot_builder("ur5e")).__name__ == "UR5eBuilder"


def test_policy_aliases_resolve_to_the_trace_execution_policies():
    from tracegen.errors import InputError
    from tracegen.sim.policy import make_policy

    assert type(make_policy("ground_truth")).__name__ == "TracePolicy"
    with pytest.raises(InputError, match="--checkpoint"):
        make_policy("tracegen")


def test_eval_checkpoint_flag_selects_the_tracegen_policy(monkeypatch, tmp_path, capsys):
    monkeypatch.delenv("TRACEGEN_CHECKPOINT", raising=False)
    missing = tmp_path / "no_such_checkpoint"
    code = main(
        [
            "sim",
            "eval",
            "--task",
            "block",
            "--episodes",
            "1",
            "--config",
            "tiny",
            "--checkpoint",
            str(missing),
        ]
    )
    assert code == 1  # the policy tried to load the checkpoint it was given
    assert "TRACEGEN_CHECKPOINT" not in os.environ  # passed as an option, not through the environment
    assert str(missing) in capsys.readouterr().err
    assert main(["sim", "eval", "--task", "block", "--policy", "expert", "--checkpoint", "x"]) == 1


def test_split_layouts_reproduce_the_environment_layouts():
    from tracegen.sim.corpus.split import task_layout
    from tracegen.sim.env import task_rng
    from tracegen.sim.tasks import make_task

    task = make_task("block")
    assert task_layout(task, 3) == task.sample_layout(task_rng("block", 3))
    assert task_layout(task, 3) != task_layout(task, 4)
