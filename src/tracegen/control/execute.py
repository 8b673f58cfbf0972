"""``tracegen execute`` as a library: a trace file + the camera's pose in the robot base -> a joint
trajectory (``STEM.json`` + ``STEM.npz``) for a real controller, with explicit gripper events.

All inputs are read and checked before planning; with ``strict=True`` unreachable waypoints are an
error and nothing is written; otherwise they are listed in the files and the report.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tracegen.control.config import ControlConfig
from tracegen.control.inputs import check_depth_matches, parse_vector, read_depth, read_transform
from tracegen.control.plan import ExecutionPlan, RobotState, plan_from_trace
from tracegen.errors import InputError
from tracegen.trace import Trace
from tracegen.validate import depth_plausible, intrinsics_for_image


def build_ik(robot: str = "fr3", robot_path: str = "", config: ControlConfig | None = None):
    """mink IK on the robot alone (:func:`tracegen.robots.robot_model`): a built-in robot by name, or a
    user MJCF/URDF (``robot_path``); ``.description`` is the robot's :class:`~tracegen.robots.RobotSpec`."""
    from tracegen.robots import robot_model
    from tracegen.robots.ik import MinkIK

    cfg = config or ControlConfig()
    alone = robot_model(robot, robot_path)
    return MinkIK.from_robot_model(alone, cfg.ik)


def check_output_stem(out_stem: str | Path, overwrite: bool = False) -> None:
    """Refuse an output stem that names a folder (``DIR/`` would write hidden ``DIR/.json``) or whose
    files already exist (unless ``overwrite``)."""
    text = str(out_stem)
    stem = Path(text)
    if text.endswith(("/", "\\")) or stem.is_dir() or stem.name in ("", ".", ".."):
        raise InputError(f"--out {text}: expected a file stem (writes STEM.json and STEM.npz), not a folder")
    if stem.suffix in (".json", ".npz"):
        stem = stem.with_suffix("")
    from tracegen.rundir import check_writable_parent

    check_writable_parent(stem, "--out")
    existing = [p for p in (stem.with_suffix(".json"), stem.with_suffix(".npz")) if p.exists()]
    if existing and not overwrite:
        raise InputError(f"--out {text}: {existing[0]} already exists; pass --overwrite to replace it")


def execute_files(
    trace_path: str | Path,
    T_base_cam_path: str | Path,
    out_stem: str | Path,
    q0: str | None = None,
    opening: float = 1.0,
    depth: str | Path | None = None,
    depth_unit: str | float | None = None,
    reference_depth: str | Path | None = None,
    config: ControlConfig | None = None,
    robot: str = "fr3",
    robot_path: str = "",
    strict: bool = False,
    overwrite: bool = False,
) -> ExecutionPlan:
    """Plan the trace in ``trace_path`` and write ``out_stem``.json / .npz (see the module docstring).

    q0: the robot's joint angles at the query frame (``"a,b,..."`` or a JSON file); without it the robot
    starts at its home pose, approaches the dominant moving cluster top-down and follows it.
    depth / reference_depth: sensor depth (and the depth the model saw) for depth rescaling, in
    ``depth_unit``.
    """
    cfg = config or ControlConfig()
    check_output_stem(out_stem, overwrite)
    trace = Trace.load(trace_path)
    if not trace.has_depth:
        raise InputError(f"{trace_path}: the trace has no depth (2D-only); execution needs a 3D trace")
    if trace.meta.K is None:
        raise InputError(f"{trace_path}: missing K: the trace carries no intrinsics; re-run predict with --K")
    T_base_cam = read_transform(T_base_cam_path, "T_base_cam")
    w, h = trace.meta.image_size
    intrinsics_for_image(trace.meta.K, w, h, name=f"{trace_path}: K")
    sensor = ref = None
    if depth is not None:
        sensor = read_depth(depth, depth_unit)
        check_depth_matches(sensor, w, h, name=str(depth))
        depth_plausible(sensor, f"{depth} (unit {depth_unit})")
    if reference_depth is not None:
        if depth is None:
            raise InputError("--reference-depth needs --depth (the sensor depth to rescale to)")
        ref = read_depth(reference_depth, depth_unit)
        check_depth_matches(ref, w, h, name=str(reference_depth))
        depth_plausible(ref, f"{reference_depth} (unit {depth_unit})")
    if not 0.0 <= opening <= 1.0:
        raise InputError(f"opening: expected a value in [0, 1], got {opening}")
    ik = build_ik(robot, robot_path, cfg)
    state = None if q0 is None else RobotState(parse_vector(q0, ik.num_joints, "q0"), opening)
    home = np.asarray(ik.description.home_q, float) if state is None else None
    plan = plan_from_trace(
        trace, T_base_cam, ik, state, cfg, sensor_depth=sensor, reference_depth=ref, home_q=home
    )
    bad = plan.trajectory.unreachable_indices
    if strict and len(bad):
        traj = plan.trajectory
        raise InputError(
            f"{len(bad)} of {traj.num_samples} waypoints are unreachable (first at "
            f"{traj.times[bad[0]]:.2f} s, error {traj.position_error_m[bad[0]]:.3f} m); "
            "nothing written (drop --strict to write them flagged)"
        )
    plan.trajectory.meta.update({"trace": str(trace_path), "robot": robot_path or robot})
    plan.trajectory.save(out_stem)
    return plan
