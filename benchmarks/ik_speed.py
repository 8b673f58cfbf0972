"""IK solve time and tracking error of tracegen.control's mink IK on the simulator's FR3, along typical paths.

Paths (TCP pointing down, from the home pose): a 30 cm line, a 10 cm-radius circle, a place motion
(carry high -> lower -> lift), and the ground-truth end-effector paths of simulated block episodes.
Each path is time-parameterised at the default limits and sampled at the control rate; we report per
waypoint solve time (median, 95th percentile), QP iterations, and the position/rotation error reached.

    .venv/bin/python benchmarks/ik_speed.py [--episodes 3]
"""

from __future__ import annotations

import argparse
import os

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")


def _paths(ik, home_q: np.ndarray) -> dict[str, np.ndarray]:
    start = ik.fk(home_q)
    start[:3, :3] = np.diag([1.0, -1.0, -1.0])
    out = {}
    n = 40
    line = np.repeat(start[None], n, axis=0)
    line[:, 1, 3] += np.linspace(0, 0.3, n)
    out["line_30cm"] = line
    circle = np.repeat(start[None], n, axis=0)
    a = np.linspace(0, 2 * np.pi, n)
    circle[:, 0, 3] += 0.1 * (np.cos(a) - 1)
    circle[:, 1, 3] += 0.1 * np.sin(a)
    out["circle_r10cm"] = circle
    place = np.repeat(start[None], n, axis=0)
    place[:, 0, 3] += np.linspace(0, 0.15, n)
    place[:, 2, 3] = np.concatenate(
        [np.linspace(start[2, 3], 0.14, n // 2), np.linspace(0.14, 0.03, n - n // 2)]
    )
    out["place"] = place
    return out


def main() -> None:
    from tracegen.control.config import TimingConfig
    from tracegen.control.timing import interpolate_poses, sample_times, time_parameterize
    from tracegen.robots.fr3 import FR3_HOME_Q
    from tracegen.robots.ik import MinkIK

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--episodes", type=int, default=3, help="simulated block episodes whose GT paths to add"
    )
    args = parser.parse_args()
    ik = MinkIK.fr3()
    home = np.asarray(FR3_HOME_Q)
    paths = _paths(ik, home)
    if args.episodes:
        paths.update(_ground_truth_paths(args.episodes))
    timing = TimingConfig()
    ik.solve(ik.fk(home), home)  # warm-up
    print(
        f"{'path':<16} {'waypoints':>9} {'median ms':>9} {'p95 ms':>7} {'iters':>5} {'max pos err mm':>14} "
        f"{'max rot err mrad':>16} {'unreachable':>11}"
    )
    all_times = []
    for name, poses in paths.items():
        timed = time_parameterize(poses, timing)
        targets = interpolate_poses(timed, sample_times(timed.duration_s, timing.control_dt_s))
        q0 = ik.solve(targets[0], home).q
        res = ik.solve_path(targets, q0)
        ms = 1e3 * res.solve_time_s
        all_times.append(ms)
        print(
            f"{name:<16} {len(targets):>9} {np.median(ms):>9.2f} {np.percentile(ms, 95):>7.2f} "
            f"{np.median(res.iterations):>5.0f} {1e3 * res.position_error_m.max():>14.3f} "
            f"{1e3 * res.rotation_error_rad.max():>16.3f} {len(res.unreachable):>11}"
        )
    ms = np.concatenate(all_times)
    print(f"all: {len(ms)} solves, median {np.median(ms):.2f} ms, p95 {np.percentile(ms, 95):.2f} ms")


def _ground_truth_paths(episodes: int) -> dict[str, np.ndarray]:
    """TCP paths extracted by tracegen.control from the exact GT traces of simulated block episodes."""
    from tracegen.control.ee_path import ee_path_from_trace
    from tracegen.control.policy import expert_ground_truth_traces
    from tracegen.robots.ik import MinkIK
    from tracegen.sim.config import sim_config
    from tracegen.sim.env import SimEnv
    from tracegen.sim.tasks import make_task

    config = sim_config("default", ["render.width=128", "render.height=128"])
    out = {}
    for seed in range(episodes):
        trace = expert_ground_truth_traces("block", seed, config)[0]
        with SimEnv(make_task("block"), seed, config, render=False, record=False) as env:
            ik = MinkIK.from_robot(env.model, env.robot_spec)
            obs_T_base_cam = np.linalg.inv(env.T_world_base()) @ env.camera.pose_at(0)
            T0 = ik.fk(env.robot.q(env.data))
        path = ee_path_from_trace(trace, obs_T_base_cam, T0)
        out[f"gt_block_{seed}"] = path.poses
    return out


if __name__ == "__main__":
    main()
