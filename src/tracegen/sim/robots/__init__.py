"""Moved to :mod:`tracegen.robots` (robots are their own package); this name re-exports it for callers
outside the simulator that have not switched yet (``serve/planning.py``, ``bench/forge_error.py``)."""

from tracegen.robots import ROBOTS, FR3Builder, RobotBuilder, RobotHandle, RobotSpec, robot_builder

__all__ = ["ROBOTS", "FR3Builder", "RobotBuilder", "RobotHandle", "RobotSpec", "robot_builder"]
