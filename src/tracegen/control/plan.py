"""The whole trace -> robot motion pipeline: depth rescaling, end-effector path, timing, IK, gripper events.

:func:`plan_from_trace` is what ``tracegen execute`` and the TraceGen policy call. It returns an
:class:`ExecutionPlan`: the :class:`RobotTrajectory` to run plus every intermediate (rescaled trace,
selected points, base-frame path, timing, IK errors) and a JSON-able report, so a user can see where a
failed execution went wrong.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tracegen.control.config import ControlConfig
from tracegen.control.depth_rescale import RescaleResult, rescale_trace
from tracegen.control.ee_path import EEPath, ee_path_from_trace
from tracegen.control.gripper import gripper_plan
from tracegen.control.timing import (
    TimedPath,
    interpolate_poses,
    joint_time_scale,
    sample_times,
    time_parameterize,
)
from tracegen.control.trajectory import GripperEvent, RobotTrajectory
from tracegen.errors import InputError
from tracegen.robots.ik import IKPath, MinkIK
from tracegen.trace import Trace


@dataclass(frozen=True)
class RobotState:
    """The robot at the query frame: arm angles (n,) in radians and gripper opening in [0, 1]."""

    q: np.ndarray
    opening: float = 1.0


@dataclass
class ExecutionPlan:
    """A planned execution of one trace (see the module docstring)."""

    trajectory: RobotTrajectory
    trace: Trace
    ee_path: EEPath
    timed_path: TimedPath
    ik: IKPath
    rescale: RescaleResult | None
    report: dict[str, Any] = field(default_factory=dict)


def _segment_to(pose_from: np.ndarray, pose_to: np.ndarray) -> np.ndarray:
    return np.stack([pose_from, pose_to])


def plan_from_trace(
    trace: Trace,
    T_base_cam: np.ndarray,
    ik: MinkIK,
    state: RobotState | None = None,
    config: ControlConfig | None = None,
    sensor_depth: np.ndarray | None = None,
    reference_depth: np.ndarray | None = None,
    home_q: np.ndarray | None = None,
) -> ExecutionPlan:
    """Turn ``trace`` into a joint trajectory for the robot ``ik`` models.

    T_base_cam: (4, 4) query camera -> robot base.  state: the robot at the query frame; when None
    (e.g. a trace predicted from a human video), the robot starts at ``home_q`` (default: the middle
    of the joint range is not a pose, so ``home_q`` is required then), approaches the start of the
    dominant moving cluster top-down and follows it.  sensor_depth / reference_depth: (H, W) metres
    for depth rescaling (see :func:`tracegen.control.depth_rescale.rescale_trace`); no rescaling
    without ``sensor_depth`` or with ``method="none"``.
    """
    cfg = config or ControlConfig()
    notes: list[str] = []
    rescale = None
    if sensor_depth is not None and cfg.depth_rescale.method != "none":
        rescale = rescale_trace(trace, reference_depth, sensor_depth, cfg.depth_rescale)
        trace = rescale.trace
    if state is None:
        if home_q is None:
            raise InputError("plan: pass the robot state at the query frame or a home configuration")
        q_start, opening0, T_tcp0 = np.asarray(home_q, float), cfg.gripper.open_opening, None
    else:
        q_start, opening0 = np.asarray(state.q, float), float(state.opening)
        T_tcp0 = ik.fk(q_start)
    path = ee_path_from_trace(trace, T_base_cam, T_tcp0, cfg.selection, cfg.path)
    notes += path.notes
    poses = path.poses
    if T_tcp0 is None:
        poses = np.concatenate([ik.fk(q_start)[None], poses])
        notes.append("approach from the home configuration to the path start")
    offset = 1 if T_tcp0 is None else 0  # the approach waypoint, if any, comes first
    starts_closed = opening0 < 0.5
    g = cfg.gripper
    gp = gripper_plan(path.positions[:, 2], starts_closed, g)
    if gp.end_index < len(path.poses) - 1:
        notes.append(f"path cut at waypoint {gp.end_index} of {len(path.poses) - 1}: release, then lift")
    # Rest-to-rest segments between gripper events; each event sits in a pause of 2 * hold_s.
    cuts = sorted(
        {0, gp.end_index + offset} | ({gp.grasp_index + offset} if gp.grasp_index is not None else set())
    )
    segments: list[tuple[float, TimedPath]] = []
    events: list[GripperEvent] = []
    clock = 0.0
    for a, b in itertools.pairwise(cuts):
        seg = time_parameterize(poses[a : b + 1], cfg.timing)
        segments.append((clock, seg))
        clock += seg.duration_s
        if gp.grasp_index is not None and b == gp.grasp_index + offset:
            events.append(GripperEvent(clock + g.hold_s, "close", g.closed_opening))
            clock += 2 * g.hold_s
    if len(cuts) == 1:  # a one-waypoint path
        segments.append((0.0, time_parameterize(poses[:1], cfg.timing)))
    timed = time_parameterize(poses[: gp.end_index + offset + 1], cfg.timing)
    initial = g.open_opening if gp.grasp_index is not None else opening0
    if gp.release_index is not None:
        end = poses[gp.end_index + offset]
        events.append(GripperEvent(clock + g.hold_s, "open", g.open_opening))
        clock += 2 * g.hold_s
        lifted = end.copy()
        lifted[2, 3] += g.release_lift_m  # straight up in the base frame
        segments.append((clock, time_parameterize(_segment_to(end, lifted), cfg.timing)))

    times, targets = _sample_segments(segments, cfg.timing.control_dt_s)
    solved = ik.solve_path(targets, q_start)
    if cfg.ik.on_unreachable == "hold" and not solved.all_reachable:
        solved = _hold_unreachable(solved, q_start)
        notes.append(
            f"{len(solved.unreachable)} unreachable sample(s): holding the last reachable pose there"
        )
    k, r_v, r_a = joint_time_scale(times, solved.q, cfg.timing)
    if k > 1.0:
        notes.append(
            f"slowed down x{k:.2f} for the joint limits (peak ratios: velocity {r_v:.2f}, accel {r_a:.2f})"
        )
        times = times * k
        events = [GripperEvent(e.time_s * k, e.action, e.opening) for e in events]
    settle = max(cfg.timing.settle_s, 0.0)
    if settle > 0:
        times = np.append(times, times[-1] + settle)
        solved = _append_hold(solved)
        targets = np.concatenate([targets, targets[-1:]])
    trajectory = RobotTrajectory(
        times=times,
        q=solved.q,
        joint_names=list(ik.arm_joints),
        gripper_events=events,
        initial_opening=initial,
        tcp_targets=targets,
        position_error_m=solved.position_error_m,
        rotation_error_rad=solved.rotation_error_rad,
        reachable=solved.reachable,
        meta={"notes": notes},
    )
    report = {
        "selection": path.selection.method,
        "selected_points": path.selection.count,
        "orientation": path.orientation,
        "path_length_m": round(path.length_m, 4),
        "duration_s": round(trajectory.duration_s, 3),
        "waypoints": len(path.poses),
        "samples": trajectory.num_samples,
        "unreachable_samples": int((~solved.reachable).sum()),
        "max_position_error_m": float(solved.position_error_m.max()),
        "time_scale": round(k, 3),
        "depth_rescale": None
        if rescale is None
        else {"method": cfg.depth_rescale.method, "global_ratio": rescale.global_ratio},
        "gripper_events": [e.to_json() for e in events],
        "notes": notes,
    }
    trajectory.meta["report"] = report
    return ExecutionPlan(trajectory, trace, path, timed, solved, rescale, report)


def _sample_segments(segments: list[tuple[float, TimedPath]], dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Sample consecutive (start time, timed segment) pairs on one grid of period ``dt``; the gaps
    between segments hold the previous segment's last pose."""
    start, last = segments[-1]
    grid = sample_times(start + last.duration_s, dt)
    poses = np.empty((len(grid), 4, 4))
    for i, t in enumerate(grid):
        offset, seg = segments[0]
        for candidate in segments:
            if t >= candidate[0] - 1e-9:
                offset, seg = candidate
        poses[i] = interpolate_poses(seg, np.array([t - offset]))[0]
    return grid, poses


def _hold_unreachable(path: IKPath, q_start: np.ndarray) -> IKPath:
    """Replace the joint angles of unreachable samples by the last reachable ones (flags unchanged)."""
    q = path.q.copy()
    last = np.asarray(q_start, dtype=np.float64)
    for i, ok in enumerate(path.reachable):
        if ok:
            last = q[i]
        else:
            q[i] = last
    return IKPath(
        q, path.position_error_m, path.rotation_error_rad, path.reachable, path.iterations, path.solve_time_s
    )


def _append_hold(path: IKPath) -> IKPath:
    def last(a: np.ndarray) -> np.ndarray:
        return np.concatenate([a, a[-1:]])

    return IKPath(
        last(path.q),
        last(path.position_error_m),
        last(path.rotation_error_rad),
        last(path.reachable),
        last(path.iterations),
        np.append(path.solve_time_s, 0.0),
    )
