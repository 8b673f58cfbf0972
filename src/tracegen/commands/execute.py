"""``tracegen execute``: a trace -> end-effector path in the robot base -> joint trajectory (JSON + npz)."""

from __future__ import annotations

import argparse

from tracegen.commands.common import add_config, add_out, add_set


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("trace", help="trace file (.npz) from `tracegen predict` (needs depth and K)")
    parser.add_argument(
        "--T-base-cam", dest="T_base_cam", required=True, help="JSON with the 4x4 camera -> base pose"
    )
    add_out(parser, "output stem: writes OUT.json and OUT.npz", metavar="STEM")
    parser.add_argument("--q0", help="joint angles at the query frame: 'a,b,...' or a JSON file (else: home)")
    parser.add_argument("--opening", type=float, default=1.0, help="gripper opening at the query frame (0-1)")
    parser.add_argument("--depth", help="sensor depth (PNG/NPY) for depth rescaling")
    parser.add_argument("--reference-depth", help="the depth the model was given, if not the sensor's")
    parser.add_argument("--depth-unit", help="unit of the depth files: m, mm, 0.1mm, cm or metres per unit")
    add_config(parser, "default", "control preset (default, tiny) or a YAML file")
    add_set(parser, "depth_rescale.method=median")
    parser.add_argument("--robot", default="fr3", help="built-in robot (fr3)")
    parser.add_argument("--robot-path", default="", help="a user MJCF/URDF robot instead")
    parser.add_argument(
        "--strict", action="store_true", help="fail (write nothing) if a waypoint is unreachable"
    )
    parser.add_argument("--overwrite", action="store_true", help="replace existing OUT.json / OUT.npz")


def run(args: argparse.Namespace) -> int:
    import os

    os.environ.setdefault("MUJOCO_GL", "egl")
    from tracegen.control.config import control_config
    from tracegen.control.execute import execute_files

    config = control_config(args.config, args.overrides)
    plan = execute_files(
        args.trace,
        args.T_base_cam,
        args.out,
        args.q0,
        args.opening,
        args.depth,
        args.depth_unit,
        args.reference_depth,
        config,
        args.robot,
        args.robot_path,
        args.strict,
        args.overwrite,
    )
    r = plan.report
    print(
        f"{r['selection']} selection ({r['selected_points']} points), path {r['path_length_m']:.3f} m, "
        f"{r['samples']} samples over {r['duration_s']:.2f} s, {len(r['gripper_events'])} gripper event(s)"
    )
    if r["unreachable_samples"]:
        print(f"warning: {r['unreachable_samples']} sample(s) unreachable (listed in {args.out}.json)")
    for note in r["notes"]:
        print(f"note: {note}")
    print(f"wrote {args.out}.json and {args.out}.npz")
    return 0
