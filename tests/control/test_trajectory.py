"""Trajectory files: JSON and npz round trips, explicit gripper events, the simulator's per-frame form."""

import json

import numpy as np
import pytest

from tracegen.control.trajectory import GripperEvent, RobotTrajectory
from tracegen.errors import InputError


def _trajectory() -> RobotTrajectory:
    times = np.linspace(0, 2.0, 21)
    q = np.stack([np.sin(times + j) for j in range(7)], axis=1)
    reachable = np.ones(21, bool)
    reachable[5] = False
    return RobotTrajectory(
        times,
        q,
        [f"j{i}" for i in range(7)],
        [GripperEvent(0.5, "close", 0.0), GripperEvent(1.5, "open", 1.0)],
        initial_opening=1.0,
        tcp_targets=np.repeat(np.eye(4)[None], 21, axis=0),
        position_error_m=np.full(21, 1e-4),
        rotation_error_rad=np.zeros(21),
        reachable=reachable,
        meta={"robot": "fr3"},
    )


@pytest.mark.parametrize("suffix", [".json", ".npz"])
def test_round_trip_through_either_file(tmp_path, suffix):
    traj = _trajectory()
    json_path, npz_path = traj.save(tmp_path / "plan")
    assert json_path.is_file() and npz_path.is_file()
    back = RobotTrajectory.load(tmp_path / f"plan{suffix}")
    np.testing.assert_allclose(back.q, traj.q)
    np.testing.assert_allclose(back.times, traj.times)
    assert back.gripper_events == traj.gripper_events
    assert back.unreachable_indices.tolist() == [5]
    assert back.meta == {"robot": "fr3"}


def test_json_is_self_describing_for_a_real_controller(tmp_path):
    json_path, _ = _trajectory().save(tmp_path / "plan")
    data = json.loads(json_path.read_text())
    assert data["format"] == "tracegen.joint_trajectory"
    assert data["gripper_events"][0] == {"time_s": 0.5, "action": "close", "opening": 0.0}
    assert data["unreachable_samples"] == [5]
    assert len(data["q"]) == 21 and len(data["q"][0]) == 7


def test_gripper_opening_follows_the_events():
    traj = _trajectory()
    np.testing.assert_allclose(traj.opening_at(np.array([0.0, 0.49, 0.5, 1.0, 1.6])), [1, 1, 0, 0, 1])


def test_simulator_form_has_one_row_per_frame():
    pytest.importorskip("mujoco")
    sim = _trajectory().to_sim(fps=10.0, settle_rows=3)
    assert sim.q.shape == (20 + 3, 7)
    np.testing.assert_allclose(sim.q[-1], _trajectory().q[-1])
    assert sim.opening[4] == 0.0 and sim.opening[3] == 1.0  # row 4 ends at t = 0.5 s


def test_inconsistent_trajectories_are_refused(tmp_path):
    with pytest.raises(InputError, match="strictly increasing"):
        RobotTrajectory(np.array([0.0, 0.0]), np.zeros((2, 7)), [f"j{i}" for i in range(7)])
    with pytest.raises(InputError, match="joint_names"):
        RobotTrajectory(np.array([0.0]), np.zeros((1, 7)), ["a"])
    bad = tmp_path / "x.json"
    bad.write_text('{"format": "other"}')
    with pytest.raises(InputError, match="not a tracegen joint trajectory"):
        RobotTrajectory.load(bad)


def test_truncated_trajectory_files_are_refused_in_one_line(tmp_path):
    json_path, npz_path = _trajectory().save(tmp_path / "t")
    data = json.loads(json_path.read_text())
    del data["initial_opening"]
    json_path.write_text(json.dumps(data))
    with pytest.raises(InputError, match="lacks \\['initial_opening'\\]"):
        RobotTrajectory.load(json_path)
    with np.load(npz_path, allow_pickle=False) as f:
        kept = {k: f[k] for k in f.files if k != "meta_json"}
    np.savez(npz_path, **kept)
    with pytest.raises(InputError, match="not a tracegen joint trajectory"):
        RobotTrajectory.load(npz_path)


def test_gripper_plan_releases_at_the_last_low_point_and_cuts_the_retreat():
    from tracegen.control.config import GripperConfig
    from tracegen.control.gripper import gripper_plan

    # block / ball: carried high, lowered, released, retreat up.
    z = np.array([0.25, 0.2, 0.14, 0.14, 0.08, 0.03, 0.031, 0.1, 0.2])
    plan = gripper_plan(z, starts_closed=True)
    assert plan.release_index == 5 and plan.end_index == 5 and plan.grasp_index is None
    # clothes: starts low (holding the near edge), lifted, laid down far away: the later low point wins.
    z = np.array([0.028, 0.09, 0.12, 0.07, 0.03, 0.028, 0.15])
    assert gripper_plan(z, starts_closed=True).release_index == 5
    # clothes in a window that ends when the edge is laid down (no retreat): not released where it starts
    # (the start is a low point followed by a rise), but at the end.
    z = np.array([0.028, 0.047, 0.065, 0.083, 0.089, 0.079, 0.056, 0.04, 0.032, 0.03, 0.03])
    plan = gripper_plan(z, starts_closed=True)
    assert plan.release_index == 10 and plan.end_index == 10
    # starting open: grasp at the first low point, then place.
    z = np.array([0.2, 0.05, 0.15, 0.15, 0.04, 0.2])
    plan = gripper_plan(z, starts_closed=False)
    assert (plan.grasp_index, plan.release_index) == (1, 4)
    # no rise at the end: release at the end; keep mode never releases.
    z = np.array([0.2, 0.1, 0.05])
    assert gripper_plan(z, True).release_index == 2
    assert gripper_plan(z, True, GripperConfig(mode="keep")).release_index is None
