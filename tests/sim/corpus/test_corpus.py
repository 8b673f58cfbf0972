"""Corpus generation: held-out layouts never appear, plans are stable prefixes, runs resume, the split's
warm-up layouts differ from the evaluation layouts and its scenes are restyled."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from tracegen.errors import ConfigError, InputError
from tracegen.sim.colors import COLORS
from tracegen.sim.corpus.checks import check_corpus
from tracegen.sim.corpus.config import SplitConfig, corpus_config, parse_weights
from tracegen.sim.corpus.embodiments import EMBODIMENTS, embodiment
from tracegen.sim.corpus.generate import generate_corpus, plan_corpus
from tracegen.sim.corpus.split import (
    LayoutIndex,
    RestyledTask,
    evaluation_layouts,
    layout_distance,
    task_layout,
    warmup_seeds,
)
from tracegen.sim.families import FAMILIES, make_family
from tracegen.sim.families.base import TARGET_COLORS
from tracegen.sim.families.held_out import rgb_too_close, violations


@pytest.fixture(scope="module")
def tiny_corpus(tmp_path_factory):
    out = tmp_path_factory.mktemp("corpus")
    # Short families keep the test fast; every embodiment and camera stays in the mix.
    config = replace(corpus_config("tiny"), seed=4, tasks=parse_weights("push=1,stack=1,place_region=1"))
    result = generate_corpus(out, 3, config, workers=1, progress=False)
    return out, config, result


def test_generated_corpus_has_no_held_out_layout_and_a_summary(tiny_corpus):
    out, _, result = tiny_corpus
    assert result.written == 3 and result.dropped == 0
    assert check_corpus(out) == []
    summary = (out / "summary.md").read_text()
    for title in ("| embodiment |", "| camera |", "| task |"):
        assert title in summary
    metas = [json.loads(p.read_text()) for p in out.glob("*/meta.json")]
    assert all(m["corpus"]["family"] == m["task"] and m["task"] in FAMILIES for m in metas)


def test_check_flags_an_episode_with_a_held_out_target(tiny_corpus, tmp_path):
    import shutil

    out, _, _ = tiny_corpus
    src = sorted(p for p in out.iterdir() if p.is_dir())[0]
    bad = tmp_path / "bad"
    shutil.copytree(src, bad / src.name)
    scene_path = bad / src.name / "sim" / "scene.json"
    scene = json.loads(scene_path.read_text())
    scene["layout"]["objects"].append(
        {"role": "target", "type": "region", "color": "purple", "rgb": [0.5, 0.2, 0.7]}
    )
    scene_path.write_text(json.dumps(scene))
    problems = check_corpus(bad)
    assert len(problems) == 2 and "purple" in problems[0]


def test_rerun_resumes_and_plans_are_prefixes(tiny_corpus):
    out, config, _ = tiny_corpus
    again = generate_corpus(out, 3, config, workers=1, progress=False)
    assert again.skipped == 3 and again.written == 0
    assert plan_corpus(config, 3) == plan_corpus(config, 6)[:3]


def test_weights_shape_the_mix():
    config = replace(
        corpus_config("tiny"),
        embodiments=parse_weights("hand=1,ur5e=0"),
        cameras=parse_weights("egocentric=1"),
    )
    plans = plan_corpus(config, 30)
    assert {p.embodiment for p in plans} == {"hand"} and {p.camera for p in plans} == {"egocentric"}
    arms = replace(
        corpus_config("tiny"),
        embodiments=parse_weights("fr3=1"),
        cameras=parse_weights("egocentric=1,fixed=1"),
    )
    assert {p.camera for p in plan_corpus(arms, 30)} == {"fixed"}, "egocentric only for the hand"
    with pytest.raises(InputError, match="unknown 'r2d2'"):
        plan_corpus(replace(config, embodiments=(("r2d2", 1.0),)), 1)
    with pytest.raises(ConfigError):
        parse_weights("hand=lots")


def test_family_layouts_never_break_the_hold_out_rules():
    for name in EMBODIMENTS:
        reach = embodiment(name).draw(np.random.default_rng(0)).reach
        for fam in FAMILIES:
            task = make_family(fam, reach)
            for s in range(40):
                layout = task.sample_layout(np.random.default_rng(s))
                assert violations(fam, layout) == [], (name, fam, s)


def test_hold_out_rules_catch_evaluation_layouts():
    assert all(not rgb_too_close(COLORS[c]) for c in TARGET_COLORS), "palette stays clear of held-out colours"
    assert violations(
        "place_region",
        {"objects": [{"role": "target", "type": "region", "color": "lilac", "rgb": [0.52, 0.22, 0.68]}]},
    )
    assert violations(
        "place_region", {"objects": [{"role": "object", "type": "ball", "color": "teal", "rgb": [0, 0, 0]}]}
    )
    assert violations(
        "block", {"objects": [{"role": "object", "type": "cube", "color": "teal", "rgb": [0, 0, 0]}]}
    )
    from tracegen.sim.tasks import make_task

    layout = task_layout(make_task("block"), 0)
    layout["objects"] = [{"role": "target", "type": "region", "color": "purple", "rgb": [0.5, 0.2, 0.7]}]
    assert violations("place_region", layout)


def test_warmup_layouts_differ_from_every_evaluation_layout():
    config = SplitConfig(eval_seed_count=200, robot_demos=5)
    for task in config.tasks:
        evals = evaluation_layouts(task, config.eval_seed_count)
        seeds = warmup_seeds(task, config, evals)
        assert len(seeds) == 5 and min(seeds) >= config.eval_seed_count
        from tracegen.sim.tasks import make_task

        for s in seeds:
            layout = task_layout(make_task(task), s)
            assert min(layout_distance(layout, e) for e in evals) >= config.min_layout_distance_m
    a = evaluation_layouts("ball", 1)[0]
    assert layout_distance(a, a) == 0.0


def test_layout_index_nearest_matches_pairwise_layout_distance():
    """The vectorised nearest distance is the minimum of layout_distance over the indexed layouts (and inf
    for a layout whose structure none of them shares)."""
    from tracegen.sim.tasks import make_task

    for task in ("block", "brush", "clothes"):
        evals = evaluation_layouts(task, 60)
        index = LayoutIndex(evals)
        for seed in range(10_000_000, 10_000_020):
            layout = task_layout(make_task(task), seed)
            assert index.nearest(layout) == min(layout_distance(layout, e) for e in evals)
    assert LayoutIndex(evaluation_layouts("ball", 5)).nearest(evaluation_layouts("brush", 1)[0]) == float(
        "inf"
    )


def test_fifteen_brush_demos_are_found_far_from_the_full_evaluation_set():
    """The full bench's 15-demo split: brush layouts 2 cm from all 1000 evaluation layouts are rare (the
    search used to stop after 100 candidates per demo and fail); too small a search says so in one line."""
    config = SplitConfig(robot_demos=15)
    evals = evaluation_layouts("brush", config.eval_seed_count)
    seeds = warmup_seeds("brush", config, evals)
    assert len(seeds) == 15 and seeds == sorted(set(seeds))
    index = LayoutIndex(evals)
    from tracegen.sim.tasks import make_task

    assert all(index.nearest(task_layout(make_task("brush"), s)) >= 0.02 for s in seeds)
    assert warmup_seeds("brush", SplitConfig(robot_demos=5), evals) == seeds[:5]
    with pytest.raises(InputError, match=r"cannot find 15 brush layouts .* among 1500 candidates"):
        warmup_seeds("brush", SplitConfig(robot_demos=15, max_candidates_per_demo=100), evals)


def test_split_scene_is_restyled_and_layout_matches_env(tiny_config):
    from tracegen.sim.env import SimEnv
    from tracegen.sim.tasks import make_task

    plain = SimEnv(make_task("ball"), 3, tiny_config, render=False)
    styled = SimEnv(RestyledTask(make_task("ball"), 3), 3, tiny_config, render=False)
    assert styled.layout == plain.layout == task_layout(make_task("ball"), 3)
    g = styled.model.geom("backdrop").id
    assert not np.allclose(styled.model.geom_rgba[g], plain.model.geom_rgba[g])
    assert (
        sum(1 for i in range(styled.model.ngeom) if styled.model.geom(i).name.startswith("style/prop")) == 4
    )


def test_build_split_writes_hand_videos_and_fr3_warmup(tmp_path):
    from tracegen.sim.corpus.split import build_split
    from tracegen.sim.episode import read_episode

    config = SplitConfig(
        tasks=("block",),
        human_videos=1,
        robot_demos=1,
        eval_seed_count=50,
        sim_preset="tiny",
        resolution=(64, 48),
    )
    card = build_split(tmp_path, config, progress=False)
    human = read_episode(tmp_path / "human" / card["human"]["block"][0]["episode"])
    robot = read_episode(tmp_path / "robot_warmup" / card["robot_warmup"]["block"][0]["episode"])
    assert human.meta["embodiment"] == "hand" and human.meta["camera"] == "handheld" and human.meta["success"]
    assert human.rgb.shape[1:3] == (48, 64)
    assert np.linalg.norm(human.T_world_cam[-1, :3, 3] - human.T_world_cam[0, :3, 3]) > 0.005, (
        "hand-held camera moves"
    )
    assert robot.meta["embodiment"] == "fr3" and robot.meta["camera"] == "fixed" and robot.meta["success"]
    assert robot.meta["split"]["min_distance_to_eval_m"] >= config.min_layout_distance_m
    assert json.loads((tmp_path / "split.json").read_text())["name"] == "human_to_robot"


def test_episodes_that_never_fit_are_dropped_with_their_reason(tmp_path, monkeypatch):
    import tracegen.sim.families as families

    real_make_family = families.make_family

    def unreachable_family(name, *args, **kwargs):
        task = real_make_family(name, *args, **kwargs)

        def sample_layout(rng):
            raise InputError("layout out of reach (test)")

        object.__setattr__(task, "sample_layout", sample_layout)
        return task

    monkeypatch.setattr(families, "make_family", unreachable_family)
    config = replace(corpus_config("tiny"), seed=4, tasks=parse_weights("push=1"), max_attempts=2)
    result = generate_corpus(tmp_path / "c", 1, config, workers=1, progress=False)
    assert (result.written, result.dropped) == (0, 1)
    assert result.rows[0]["dropped_reason"] == "layout out of reach (test)"
