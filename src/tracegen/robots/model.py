"""A robot alone (no scene): the compiled MuJoCo model an IK solver needs, built by the robot's builder.

The robot's base is at the model's origin with no yaw, which is where the simulator's scene puts it
too, so the model's ``T_base_tcp`` equals the scene's. Only kinematics are used (no physics options).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from tracegen.robots.base import RobotBuilder, RobotSpec

ROBOT_PREFIX = "fr3/"
"""Name prefix of the robot's elements (the simulator's scene uses the same one)."""


def robot_only_spec():
    """An empty ``MjSpec`` in radians (the unit every builder writes joint ranges in)."""
    import mujoco

    spec = mujoco.MjSpec()
    spec.modelname = "tracegen_robot"
    spec.compiler.degree = False
    return spec


@dataclass(frozen=True)
class RobotModel:
    """A robot description and its compiled robot-only ``MjModel`` (base at the origin)."""

    spec: RobotSpec
    model: Any

    @property
    def num_joints(self) -> int:
        return self.spec.n_arm


def robot_model(robot: RobotBuilder | str = "fr3", path: str = "") -> RobotModel:
    """Build and compile a robot alone: a builder, a name from ``ROBOTS`` or a user MJCF/URDF ``path``."""
    if isinstance(robot, str):
        from tracegen.robots import robot_builder

        robot = robot_builder(robot, path)
    spec = robot_only_spec()
    description = robot.build(spec, ROBOT_PREFIX, (0.0, 0.0, 0.0), 0.0)
    return RobotModel(description, spec.compile())
