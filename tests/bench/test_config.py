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
