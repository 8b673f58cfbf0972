"""mink IK on the FR3 alone: reachable targets within tolerance, unreachable ones flagged, limits held."""

import numpy as np
import pytest

from tracegen.geometry import rotation_angle


def test_fk_matches_the_published_dh_kinematics(fr3_ik):
    from tracegen.robots.fr3 import fr3_tcp_pose

    q = np.array([0.3, -0.4, 0.2, -2.0, 0.1, 1.8, 0.5])
    np.testing.assert_allclose(fr3_ik.fk(q), fr3_tcp_pose(q), atol=1e-12)


def test_reachable_targets_are_reached_within_tolerance(fr3_ik):
    rng = np.random.default_rng(0)
    home = fr3_ik.fk(np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]))
    q0 = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
    for _ in range(5):
        # Targets sampled as FK of nearby configurations are reachable by construction.
        q_goal = np.clip(q0 + rng.uniform(-0.4, 0.4, 7), fr3_ik.q_min, fr3_ik.q_max)
        target = fr3_ik.fk(q_goal)
        sol = fr3_ik.solve(target, q0)
        assert sol.reachable, (sol.position_error_m, sol.rotation_error_rad)
        assert sol.position_error_m < 1e-3 and sol.rotation_error_rad < 1e-2
        assert (sol.q >= fr3_ik.q_min - 1e-9).all() and (sol.q <= fr3_ik.q_max + 1e-9).all()
    assert home[2, 3] > 0.2


def test_unreachable_waypoints_are_flagged_not_hidden(fr3_ik):
    q0 = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
    start = fr3_ik.fk(q0)
    targets = np.repeat(start[None], 3, axis=0)
    targets[1, :3, 3] = [1.6, 0.0, 0.3]  # 1.6 m away: beyond the FR3's ~0.86 m reach
    path = fr3_ik.solve_path(targets, q0)
    assert path.reachable.tolist() == [True, False, True]
    assert path.unreachable.tolist() == [1]
    assert path.position_error_m[1] > 0.5
    assert (path.q >= fr3_ik.q_min - 1e-9).all() and (path.q <= fr3_ik.q_max + 1e-9).all()


def test_a_smooth_cartesian_line_gives_a_smooth_joint_path(fr3_ik):
    q0 = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
    start = fr3_ik.fk(q0)
    targets = np.repeat(start[None], 25, axis=0)
    targets[:, 1, 3] += np.linspace(0, 0.25, 25)
    targets[:, 2, 3] -= np.linspace(0, 0.15, 25)
    path = fr3_ik.solve_path(targets, q0)
    assert path.all_reachable
    step = np.abs(np.diff(path.q, axis=0)).max()
    assert step < 0.1  # ~1 cm Cartesian steps never jump joint branches
    for T, q in zip(targets, path.q, strict=True):
        reached = fr3_ik.fk(q)
        assert np.linalg.norm(reached[:3, 3] - T[:3, 3]) < 1e-3
        assert rotation_angle(reached[:3, :3].T @ T[:3, :3]) < 1e-2


def test_bad_joint_vectors_raise(fr3_ik):
    from tracegen.errors import InputError

    with pytest.raises(InputError, match="7 finite joint angles"):
        fr3_ik.solve(np.eye(4), np.zeros(6))
