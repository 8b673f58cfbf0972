"""Every task: the expert succeeds, doing nothing fails, and near-misses built on purpose are rejected."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from tracegen.sim.env import SimEnv
from tracegen.sim.policy import ExpertPolicy, NoMotionPolicy, make_policy, rollout
from tracegen.sim.tasks import make_task

SEEDS = {"block": (0, 1, 2), "ball": (0, 1, 2), "brush": (0, 1, 2), "clothes": (0,), "sorting": (0, 1)}


@pytest.mark.parametrize("task", list(SEEDS))
def test_expert_succeeds_and_no_motion_fails(task, tiny_config):
    for seed in SEEDS[task]:
        with SimEnv(make_task(task), seed, tiny_config, render=False, record=False) as env:
            assert rollout(env, ExpertPolicy()).success, f"{task} seed {seed}: expert failed"
        with SimEnv(make_task(task), seed, tiny_config, render=False, record=False) as env:
            result = rollout(env, NoMotionPolicy())
            assert not result.success and not any(result.subtasks), f"{task} seed {seed}: no-motion succeeded"


def _settled(task, tiny_config, seed=0):
    env = SimEnv(make_task(task), seed, tiny_config, render=False, record=False)
    env.release_all()
    return env


def _place(env, body, pos):
    env.set_free_body(body, pos)
    mujoco.mj_forward(env.model, env.data)


def test_block_just_outside_the_purple_region_fails(tiny_config):
    with _settled("block", tiny_config) as env:
        region = env.layout["regions"][0]
        (cx, cy), (hx, _) = region["center"], region["half"]
        h = env.task.block_half
        _place(env, "block", [cx + hx + 0.004, cy, h])
        assert not env.task.success(env).success
        _place(env, "block", [cx + hx - 0.004, cy, h])
        assert env.task.success(env).success
        distractor = env.layout["regions"][1]["center"]
        _place(env, "block", [distractor[0], distractor[1], h])
        assert not env.task.success(env).success, "a distractor region must not count"


def test_block_held_over_the_region_fails_until_released(tiny_config):
    with _settled("block", tiny_config) as env:
        cx, cy = env.layout["regions"][0]["center"]
        _place(env, "block", [cx, cy, env.task.block_half])
        env.attach("block")
        assert not env.task.success(env).success


def test_ball_on_the_box_rim_fails(tiny_config):
    with _settled("ball", tiny_config) as env:
        T = env.body_pose("box")
        half, r = env.layout["box_inner_half"], env.task.ball_radius
        rim = (
            T[:3, :3] @ np.array([half + env.task.wall_thickness / 2, 0.0, env.task.wall_height + r])
            + T[:3, 3]
        )
        _place(env, "ball", rim)
        assert not env.task.success(env).success
        _place(env, "ball", T[:3, 3] + [0, 0, r + 0.004])
        assert env.task.success(env).success


def test_trash_just_outside_the_dustpan_fails(tiny_config):
    with _settled("brush", tiny_config) as env:
        T = env.body_pose("dustpan")
        hx = env.task.pan_half[0]
        h = env.task.trash_half
        outside = T[:3, :3] @ np.array([-hx - 0.005, 0.0, h]) + T[:3, 3]
        _place(env, "trash", outside)
        assert not env.task.success(env).success
        _place(env, "trash", T[:3, 3] + [0, 0, h])
        assert env.task.success(env).success


def test_sorting_object_on_the_wrong_paper_fails_its_subtask(tiny_config):
    with _settled("sorting", tiny_config) as env:
        red, green = env.layout["regions"]["red"], env.layout["regions"]["green"]
        _place(env, "left_trash", [green[0], green[1], env.task.trash_half[2]])
        assert not env.task.subtask_success(env, 0)
        _place(env, "left_trash", [red[0], red[1], env.task.trash_half[2]])
        assert env.task.subtask_success(env, 0)
        assert not env.task.success(env).success, "one of four placed is not a sorted episode"


def test_half_folded_cloth_fails(tiny_config):
    with SimEnv(make_task("clothes"), 0, tiny_config, render=False, record=False) as env:
        trajectory = env.task.expert(env, 0)
        cut = next(e for label, _, e in trajectory.events if label == "fold_over")
        from tracegen.sim.trajectory import JointTrajectory

        env.execute(JointTrajectory(trajectory.q[:cut], np.ones(cut)))  # let go mid-fold
        env.hold(0.6)
        assert not env.task.success(env).success


def test_same_seed_gives_the_same_episode(tiny_config):
    runs = []
    for _ in range(2):
        with SimEnv(make_task("ball"), 3, tiny_config) as env:
            rollout(env, ExpertPolicy())
            rec = env.recording
            runs.append(
                (np.stack(rec.qpos), np.stack([f.rgb for f in rec.frames]), env.instructions, env.layout)
            )
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    np.testing.assert_array_equal(runs[0][1], runs[1][1])
    assert runs[0][2:] == runs[1][2:]
    with SimEnv(make_task("ball"), 4, tiny_config, render=False) as env:
        assert env.layout != runs[0][3], "different seeds must give different layouts"


def test_instructions_follow_the_three_styles(tiny_config):
    limits = (10, 20, 15)
    for task in SEEDS:
        with SimEnv(make_task(task), 0, tiny_config, render=False, record=False) as env:
            sets = [env.instructions] + [
                env.task.subtask_instructions(env.layout, k, env.instructions)
                for k in range(env.task.num_subtasks)
            ]
            for texts in sets:
                assert len(texts) == 3 and len(set(texts)) == 3
                for text, limit in zip(texts, limits, strict=True):
                    assert len(text.split()) <= limit, f"{task}: {text!r} has more than {limit} words"


def test_make_policy_rejects_unknown_names():
    from tracegen.errors import InputError

    with pytest.raises(InputError, match="not one of"):
        make_policy("teleop")
    with pytest.raises(InputError, match="cannot import"):
        make_policy("no.such.module:factory")
