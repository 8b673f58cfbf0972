"""Embodiments: built kinematics match their DH tables, every embodiment reaches scripted targets, and the
hand stand-in moves irregularly yet ends on its targets."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from tracegen.robots.chain import dh_chain_pose
from tracegen.sim.corpus.embodiments import EMBODIMENTS, embodiment
from tracegen.sim.families import make_family
from tracegen.sim.trajectory import Waypoint


@pytest.mark.parametrize(
    "module, rows_name, gripper_name",
    [
        ("tracegen.robots.ur5e", "UR5E_DH", "UR5E_GRIPPER"),
        ("tracegen.robots.small_arm", "SMALL_ARM_DH", "SMALL_ARM_GRIPPER"),
    ],
)
def test_built_arm_matches_its_dh_table(module, rows_name, gripper_name, tiny_config):
    import importlib

    mod = importlib.import_module(module)
    rows, gripper = getattr(mod, rows_name), getattr(mod, gripper_name)
    name = module.rsplit(".", 1)[1]
    draw = embodiment(name).draw(np.random.default_rng(0))
    env = draw.env_class(make_family("push", draw.reach), 0, tiny_config, robot=draw.builder, render=False)
    rng = np.random.default_rng(1)
    data = mujoco.MjData(env.model)
    for _ in range(5):
        q = rng.uniform(env.robot.q_min, env.robot.q_max)
        data.qpos[env.robot.arm_qpos] = q
        mujoco.mj_kinematics(env.model, data)
        T_world_base = np.eye(4)
        T_world_base[:3, :3] = data.xmat[env.robot.base_body].reshape(3, 3)
        T_world_base[:3, 3] = data.xpos[env.robot.base_body]
        expected = T_world_base @ dh_chain_pose(rows, q, gripper.tcp_offset)
        np.testing.assert_allclose(data.site_xpos[env.robot.tcp_site], expected[:3, 3], atol=1e-9)
        np.testing.assert_allclose(
            data.site_xmat[env.robot.tcp_site].reshape(3, 3), expected[:3, :3], atol=1e-9
        )


@pytest.mark.parametrize("name", sorted(EMBODIMENTS))
def test_each_embodiment_reaches_scripted_targets(name, tiny_config):
    draw = embodiment(name).draw(np.random.default_rng(3))
    env = draw.env_class(make_family("push", draw.reach), 0, tiny_config, robot=draw.builder, render=False)
    r = draw.reach
    targets = [
        (r.x[0] + 0.02, r.y[0] + 0.02, 0.05),
        (r.x[1] - 0.02, r.y[1] - 0.02, 0.12),
        (float(np.mean(r.x)), float(np.mean(r.y)), r.max_z - 0.02),
    ]
    for k, target in enumerate(targets):
        env.execute(env.plan([Waypoint(target, 0.3 * k - 0.3, 1.0, 1.5, f"reach{k}")]))
        env.hold(0.4)
        err = np.linalg.norm(env.tcp_pose()[:3, 3] - np.asarray(target))
        assert err < 0.01, f"{name}: TCP {err * 1000:.1f} mm from target {target}"
        z_axis = env.tcp_pose()[:3, 2]
        assert z_axis[2] < -0.99, f"{name}: the tool must point down"


def test_hand_motion_is_irregular_but_ends_on_target(tiny_config):
    from tracegen.sim.hand_env import HandEnv

    wps = [Waypoint((0.5, 0.1, 0.1), 0.2, 1.0, 1.2, "a"), Waypoint((0.4, -0.1, 0.05), 0.0, 0.0, 1.2, "b")]
    plans = []
    for exact in (True, False, False):
        env = HandEnv(make_family("push"), 5, tiny_config, render=False, exact=exact)
        plans.append(env.plan(wps))
    exact_plan, human, again = plans
    np.testing.assert_allclose(human.q, again.q)  # deterministic for a seed
    assert human.num_steps != exact_plan.num_steps, "speed variation / pauses change the timing"
    for label, end in (("a", (0.5, 0.1, 0.1)), ("b", (0.4, -0.1, 0.05))):
        _, _, e = next(ev for ev in human.events if ev[0] == label)
        np.testing.assert_allclose(human.q[e - 1, :3], end, atol=1e-6)
    # The path is not the straight minimum-jerk line: it bows and corrects.
    seg = human.q[: next(ev for ev in human.events if ev[0] == "a")[2], :3]
    start = seg[0]
    line = np.asarray((0.5, 0.1, 0.1)) - start
    off = np.linalg.norm(np.cross(seg - start, line / np.linalg.norm(line)), axis=1)
    assert off.max() > 0.003
    speeds = np.linalg.norm(np.diff(human.q[:, :3], axis=0), axis=1)
    assert speeds.std() > 0.2 * speeds.mean(), "speed must vary along the path"


def test_hand_runs_an_evaluation_task_expert(tiny_config):
    from tracegen.sim.hand_env import HandEnv
    from tracegen.sim.policy import ExpertPolicy, NoMotionPolicy, rollout
    from tracegen.sim.tasks import make_task

    env = HandEnv(make_task("block"), 0, tiny_config, render=False)
    assert rollout(env, ExpertPolicy()).success
    env = HandEnv(make_task("block"), 0, tiny_config, render=False)
    assert not rollout(env, NoMotionPolicy()).success
