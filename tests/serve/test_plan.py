"""The ``plan`` endpoint: the trajectory equals planning the returned medoid trace in-process with
tracegen.control, and unreachable waypoints are reported."""

import numpy as np
import pytest

pytest.importorskip("mujoco")
pytest.importorskip("mink")

SIZE = 48


def scene(distance_m=0.0):
    """A camera above-front of the FR3 looking at the table (optionally pushed ``distance_m`` away),
    a flat-ish depth map, K and the robot's home pose."""
    from tracegen import geometry
    from tracegen.robots.fr3 import FR3_HOME_Q
    from tracegen.sim.camera import look_at_pose

    K = geometry.intrinsics_from_fov(SIZE, SIZE, np.deg2rad(55))
    eye = np.array([1.2 + distance_m, 0.0, 0.7])
    T_base_cam = look_at_pose(eye, np.array([0.45 + distance_m, 0.0, 0.0]))
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (SIZE, SIZE, 3), dtype=np.uint8)
    depth = rng.uniform(0.9, 1.1, (SIZE, SIZE)).astype(np.float32)
    return rgb, depth, K, T_base_cam, np.asarray(FR3_HOME_Q, float)


def test_plan_matches_in_process_planning_of_the_medoid(client):
    from tracegen.control.execute import build_ik
    from tracegen.control.plan import RobotState, plan_from_trace

    rgb, depth, K, T_base_cam, q0 = scene()
    got = client.plan(rgb, "pick", depth, K, T_base_cam, q=q0, opening=1.0, samples=2, seed=1)
    traj = got.trajectory
    assert traj.q.shape == (traj.num_samples, 7) and len(traj.joint_names) == 7
    assert np.all(np.diff(traj.times) > 0) and got.ee_poses.shape[1:] == (4, 4)
    assert got.report["samples"] == traj.num_samples
    local = plan_from_trace(
        got.prediction.trace, T_base_cam, build_ik("fr3"), RobotState(q0, 1.0), sensor_depth=depth
    )
    np.testing.assert_allclose(traj.q, local.trajectory.q, atol=1e-9)
    assert [e.to_json() for e in traj.gripper_events] == local.report["gripper_events"]


def test_unreachable_waypoints_are_reported(client):
    rgb, depth, K, T_base_cam, _ = scene(distance_m=3.0)  # the scene is 3 m beyond the arm's reach
    got = client.plan(rgb, "pick", depth, K, T_base_cam, seed=1)
    assert got.unreachable and got.report["unreachable_samples"] == len(got.unreachable)
    first = got.unreachable[0]
    assert not got.trajectory.reachable[first["index"]]
    assert first["time_s"] == pytest.approx(got.trajectory.times[first["index"]])
    assert max(u["position_error_m"] for u in got.unreachable) > 1.0


def test_plan_rejects_a_joint_vector_of_the_wrong_length(client):
    from tracegen.client import RequestRejectedError

    rgb, depth, K, T_base_cam, _ = scene()
    with pytest.raises(RequestRejectedError) as info:
        client.plan(rgb, "pick", depth, K, T_base_cam, q=np.zeros(3))
    assert info.value.status == 422 and info.value.field == "q"
