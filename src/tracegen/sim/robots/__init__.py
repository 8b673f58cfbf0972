"""Robot builders. ``robot_builder("fr3")`` gives the built-in FR3; a path gives a user MJCF/URDF robot."""

from __future__ import annotations

from tracegen.errors import InputError
from tracegen.sim.robots.base import RobotBuilder, RobotHandle, RobotSpec
from tracegen.sim.robots.bimanual import BimanualBuilder
from tracegen.sim.robots.fr3 import FR3Builder
from tracegen.sim.robots.small_arm import SmallArmBuilder
from tracegen.sim.robots.ur5e import UR5eBuilder

# The human-hand stand-in is not here: it needs its own environment (tracegen.sim.robots.hand.HandEnv).
ROBOTS: dict[str, type[RobotBuilder]] = {
    "fr3": FR3Builder,
    "ur5e": UR5eBuilder,
    "small_arm": SmallArmBuilder,
    "bimanual": BimanualBuilder,
}


def robot_builder(name: str = "fr3", path: str = "") -> RobotBuilder:
    """The builder for a named robot, or a :class:`MjcfRobotBuilder` when ``path`` is given."""
    if path:
        from tracegen.sim.robots.mjcf import MjcfRobotBuilder

        return MjcfRobotBuilder(path)
    if name not in ROBOTS:
        raise InputError(
            f"robot {name!r}: unknown (known: {', '.join(sorted(ROBOTS))}); or pass a model path"
        )
    return ROBOTS[name]()


__all__ = ["ROBOTS", "FR3Builder", "RobotBuilder", "RobotHandle", "RobotSpec", "robot_builder"]
