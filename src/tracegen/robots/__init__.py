"""Robots, apart from the simulator: descriptions (:class:`RobotSpec`), joint limits, home poses, the
robot-only MuJoCo model (:func:`robot_model`) and its mink IK (:mod:`tracegen.robots.ik`).

``robot_builder("fr3")`` gives the built-in FR3 (UR5e-like ``ur5e``, ``small_arm``, ``bimanual`` too); a
path gives a user MJCF/URDF robot. The hand stand-in is :class:`tracegen.robots.hand.HandBuilder`.
Executing a trace on a real robot needs this package and :mod:`tracegen.control`, never
:mod:`tracegen.sim`.
"""

from __future__ import annotations

from tracegen.errors import InputError
from tracegen.robots.base import RobotBuilder, RobotHandle, RobotSpec
from tracegen.robots.bimanual import BimanualBuilder
from tracegen.robots.fr3 import FR3Builder
from tracegen.robots.small_arm import SmallArmBuilder
from tracegen.robots.ur5e import UR5eBuilder

# The human-hand stand-in is not here: it is driven by mocap poses (tracegen.sim.hand_env.HandEnv), not IK.
ROBOTS: dict[str, type[RobotBuilder]] = {
    "fr3": FR3Builder,
    "ur5e": UR5eBuilder,
    "small_arm": SmallArmBuilder,
    "bimanual": BimanualBuilder,
}


def robot_builder(name: str = "fr3", path: str = "") -> RobotBuilder:
    """The builder for a named robot, or a :class:`MjcfRobotBuilder` when ``path`` is given."""
    if path:
        from tracegen.robots.mjcf import MjcfRobotBuilder

        return MjcfRobotBuilder(path)
    if name not in ROBOTS:
        raise InputError(
            f"robot {name!r}: unknown (known: {', '.join(sorted(ROBOTS))}); or pass a model path"
        )
    return ROBOTS[name]()


from tracegen.robots.model import RobotModel, robot_model, robot_only_spec  # noqa: E402

__all__ = [
    "ROBOTS",
    "FR3Builder",
    "RobotBuilder",
    "RobotHandle",
    "RobotModel",
    "RobotSpec",
    "robot_builder",
    "robot_model",
    "robot_only_spec",
]
