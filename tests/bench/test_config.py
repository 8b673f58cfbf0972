"""tracegen.bench.config: budgets resolve, overrides apply, bad values are refused by name."""

from __future__ import annotations

import pytest

from tracegen.bench.config import BUDGETS, resolve_config
from tracegen.bench.run import expand_experiments
from tracegen.errors import ConfigError, InputError


def test_every_budget_resolves_and_full_runs_the_papers_ten_rollouts_on_four_tasks():
    for name in BUDGETS:
        resolve_config(name)
    full = resolve_config("full")
    assert full.rollouts == 10 and full.tasks == ("block", "ball", "brush", "clothes")
    assert full.demo_counts == (5, 15) and full.human_videos == 5
    assert resolve_config("quick").rollouts < full.rollouts


def test_overrides_replace_fields():
    cfg = resolve_config("smoke", ["rollouts=3", "tasks=[ball]"])
    assert cfg.rollouts == 3 and cfg.tasks == ("ball",)


@pytest.mark.parametrize(
    ("override", "needle"),
    [
        ("rollouts=0", "rollouts"),
        ("tasks=[sorting]", "bench.tasks"),
        ("demo_counts=[0]", "demo_counts"),
        ("eval_seed=1000", "evaluation seeds 1000..1000"),
        ("references=[oracle]", "references"),
        ("robot_objective=video", "robot_objective"),
        ("robot_warmup_steps=0", "robot_warmup_steps"),
    ],
)
def test_bad_values_are_refused_naming_the_field(override, needle):
    with pytest.raises(ConfigError, match=needle):
        resolve_config("smoke", [override])


def test_paper_expands_to_every_experiment_in_order_and_unknown_names_are_refused():
    assert expand_experiments(["paper"]) == ("warmup", "human", "ablation", "sorting", "forge", "speed")
    assert expand_experiments(["speed", "warmup"]) == ("warmup", "speed")
    with pytest.raises(InputError, match="'tables'"):
        expand_experiments(["tables"])


def _recorded_keys(tmp_path, overrides, robot: bool):
    """The stage keys of one pretraining and one warm-up (robot: on FR3 demonstrations) under
    ``overrides`` of the smoke budget, recorded instead of built."""
    from types import SimpleNamespace

    from tracegen.bench.stages import Stages

    keys: dict[str, list] = {}

    class Recorder:
        def run(self, name, key, build, code=()):
            keys.setdefault(name, []).append(key)
            record = {"checkpoint": str(tmp_path / "ckpt"), "dataset": str(tmp_path / "data")}
            return SimpleNamespace(digest=name, record=record, path=tmp_path)

    stages = Stages(Recorder(), resolve_config("smoke", overrides))
    pre = stages.pretrain(("hand",), 0)
    stages.warmup(pre, pre, [pre], 0, robot=robot)
    return keys["pretrain_hand"][0], keys["warmup_pretrained"][0]


def test_fr3_warmups_train_the_end_effector_objective_and_hand_videos_the_whole_loss(tmp_path):
    """Warm-ups on FR3 demonstrations (which log the end-effector) train robot_objective for
    robot_warmup_steps with robot_model_overrides; hand videos (no end-effector track) the whole loss for
    warmup_steps; robot_objective=trace puts the FR3 warm-ups back on the whole loss."""
    sizes = ["warmup_steps=3", "robot_warmup_steps=7"]
    _, robot = _recorded_keys(tmp_path, sizes, robot=True)
    _, human = _recorded_keys(tmp_path, sizes, robot=False)
    _, whole = _recorded_keys(tmp_path, [*sizes, "robot_objective=trace"], robot=True)
    assert robot["config"]["objective"] == "end_effector" and robot["config"]["steps"] == 7
    assert robot["config"]["model_overrides"] == ["fusion.ee_end_at_goal=true", "fusion.goal_noise=0.0"]
    for cfg, steps in ((human["config"], 3), (whole["config"], 7)):
        assert cfg.get("objective", "trace") == "trace" and cfg["steps"] == steps
        assert not cfg.get("model_overrides")


def test_warmup_overrides_reach_the_warmups_and_leave_the_pretraining_key_alone(tmp_path):
    """bench.warmup_overrides change the warm-up runs (their config and stage key) and not the pretraining
    stage, so a tuned warm-up reuses a cached pretrained model."""
    pre_a, warm_a = _recorded_keys(tmp_path, [], robot=False)
    pre_b, warm_b = _recorded_keys(tmp_path, ['warmup_overrides=["optim.lr=3e-4"]'], robot=False)
    assert pre_a == pre_b
    assert warm_a != warm_b
    assert warm_b["config"]["optim"]["lr"] == 3e-4 and warm_a["config"]["optim"]["lr"] != 3e-4
