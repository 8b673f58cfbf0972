"""Closed loop in the simulator: EE-point selection finds the gripper in rendered scenes, and executing the
ground-truth trace through tracegen.control succeeds on a sim task seed (the no-motion policy does not)."""

import numpy as np
import pytest

pytest.importorskip("mujoco")
pytest.importorskip("mink")

SEED = 3


@pytest.fixture(scope="module")
def sim_config():
    from tracegen.sim.config import sim_config

    return sim_config("default", ["render.width=96", "render.height=96"])


@pytest.fixture(scope="module")
def expert_episode(sim_config):
    """The expert's block episode (seed SEED) recorded with images, and its ground truth."""
    from tracegen.sim.env import SimEnv
    from tracegen.sim.ground_truth import SimGroundTruth
    from tracegen.sim.policy import ExpertPolicy, rollout
    from tracegen.sim.tasks import make_task

    with SimEnv(make_task("block"), SEED, sim_config) as env:
        q0 = env.robot.q(env.data)
        obs = env.observe()
        rollout(env, ExpertPolicy())
        gt = SimGroundTruth.from_env(env)
        body_names = [env.model.body(b).name for b in range(env.model.nbody)]
    return {"gt": gt, "q0": q0, "obs": obs, "bodies": body_names}


def test_gripper_selection_lands_on_the_rendered_gripper(expert_episode):
    from tracegen.control.ee_path import select_ee_points
    from tracegen.robots.ik import MinkIK
    from tracegen.trace import sample_depth_at

    gt, obs = expert_episode["gt"], expert_episode["obs"]
    trace = gt.trace(0)
    ik = MinkIK.fr3()
    sel = select_ee_points(trace, obs.T_base_cam, ik.fk(expert_episode["q0"]))
    assert sel.method == "gripper" and sel.count >= 2
    pix = trace.to_pixels()[sel.indices, 0]
    labels = sample_depth_at(gt.labels[0].astype(float), pix).astype(int)
    bodies = [expert_episode["bodies"][gt.geom_bodyid[g]] if 0 <= g < gt.ngeom else "" for g in labels]
    on_gripper = [b in ("fr3/hand", "fr3/finger1", "fr3/finger2", "fr3/link7", "block") for b in bodies]
    assert np.mean(on_gripper) >= 0.75, bodies


def test_ground_truth_trace_execution_succeeds_and_no_motion_fails(sim_config):
    from tracegen.control.policy import ExpertTracePredictor, TracePolicy
    from tracegen.sim.env import SimEnv
    from tracegen.sim.policy import NoMotionPolicy, rollout
    from tracegen.sim.tasks import make_task

    policy = TracePolicy(ExpertTracePredictor())
    with SimEnv(make_task("block"), SEED, sim_config, record=False) as env:
        result = rollout(env, policy)
    assert result.success, result.detail
    plan = policy.plans[0]
    assert plan.report["unreachable_samples"] == 0
    assert [e["action"] for e in plan.report["gripper_events"]] == ["open"]
    with SimEnv(make_task("block"), SEED, sim_config, record=False) as env:
        assert not rollout(env, NoMotionPolicy()).success


def test_replanning_executes_k_frames_per_prediction_then_the_rest(sim_config):
    from tracegen.control.policy import ExpertTracePredictor, PolicyConfig, TracePolicy
    from tracegen.sim.env import SimEnv
    from tracegen.sim.policy import episode_info
    from tracegen.sim.tasks import make_task

    class CountingPredictor(ExpertTracePredictor):
        calls = 0

        def predict(self, observation):
            CountingPredictor.calls += 1
            return super().predict(observation)

    policy = TracePolicy(CountingPredictor(), PolicyConfig(replan_every_frames=4, max_replans=2))
    with SimEnv(make_task("block"), SEED, sim_config, record=False) as env:
        policy.reset(episode_info(env))
        lengths = []
        for _ in range(5):
            traj = policy.act(env.observe())
            if traj is None:
                break
            lengths.append(traj.num_steps)
            env.execute(traj)
    assert lengths[:2] == [4, 4] and lengths[2] > 4  # two re-plans of 4 frames, then the whole last plan
    assert len(lengths) == 3 and CountingPredictor.calls == 3  # then done: act returns None
    # Each re-plan starts from where the robot is now, not where the first plan started.
    first, third = (policy.plans[i].ee_path.poses[0][:3, 3] for i in (0, 2))
    assert np.linalg.norm(third - first) > 0.01
