"""Moved to :mod:`tracegen.robots.fr3`; re-exported for callers that have not switched yet."""

from tracegen.robots.fr3 import FR3_HOME_Q, FR3_Q_MAX, FR3_Q_MIN, FR3Builder, fr3_flange_pose, fr3_tcp_pose

__all__ = ["FR3_HOME_Q", "FR3_Q_MAX", "FR3_Q_MIN", "FR3Builder", "fr3_flange_pose", "fr3_tcp_pose"]
