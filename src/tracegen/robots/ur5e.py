"""A UR5e-like 6-DoF arm built in code (standard DH) with a two-finger parallel gripper.

Kinematics source: Universal Robots, "DH parameters for calculations of kinematics and dynamics"
(universal-robots.com, UR5e row): d1 = 0.1625, a2 = -0.425, a3 = -0.3922, d4 = 0.1333, d5 = 0.0997,
d6 = 0.0996 m; alpha = (pi/2, 0, 0, pi/2, -pi/2, 0); joint ranges +-2 pi, elbow +-pi (UR5e data
sheet). Looks: light-grey links with blue joint caps (UR style),
black Robotiq-like gripper; the base is rotated by pi about z so the arm's q = 0 reach points at the table.
"""

from __future__ import annotations

import numpy as np

from tracegen.robots.base import RobotBuilder, RobotSpec
from tracegen.robots.chain import ArmLook, DHRow, GripperLook, add_base, build_single_arm

UR5E_DH: tuple[DHRow, ...] = (
    DHRow(0.0, 0.1625, np.pi / 2, q_min=-2 * np.pi, q_max=2 * np.pi),
    DHRow(-0.425, 0.0, 0.0, q_min=-2 * np.pi, q_max=2 * np.pi),
    DHRow(-0.3922, 0.0, 0.0, q_min=-np.pi, q_max=np.pi),
    DHRow(0.0, 0.1333, np.pi / 2, q_min=-2 * np.pi, q_max=2 * np.pi),
    DHRow(0.0, 0.0997, -np.pi / 2, q_min=-2 * np.pi, q_max=2 * np.pi),
    DHRow(0.0, 0.0996, 0.0, q_min=-2 * np.pi, q_max=2 * np.pi),
)
UR5E_BASE_YAW = np.pi
# TCP at (0.45, 0, 0.25) pointing down, hand yaw 0 (found with the experts' IK).
UR5E_HOME_Q = (-0.301, -1.683, 1.955, -1.842, -1.571, -1.872)
UR5E_LOOK = ArmLook(
    link_rgba=(0.78, 0.8, 0.82, 1.0),
    joint_rgba=(0.12, 0.4, 0.7, 1.0),
    base_rgba=(0.12, 0.4, 0.7, 1.0),
    link_radius=0.045,
    link_mass=2.0,
    kp=3500.0,
    damping=180.0,
)
UR5E_GRIPPER = GripperLook(tcp_offset=0.13, palm_half=(0.03, 0.055, 0.03))


class UR5eBuilder(RobotBuilder):
    """Builds the UR5e-like arm + gripper (see the module docstring for the kinematic source)."""

    name = "ur5e"

    def __init__(self, look: ArmLook = UR5E_LOOK, gripper: GripperLook = UR5E_GRIPPER) -> None:
        self.look, self.gripper = look, gripper

    def build(
        self, spec, prefix: str = "ur5e/", base_pos=(0.0, 0.0, 0.0), base_yaw: float = 0.0
    ) -> RobotSpec:
        base = add_base(spec, prefix, base_pos, base_yaw + UR5E_BASE_YAW, self.look, 0.075, 0.02)
        return build_single_arm(spec, self.name, prefix, base, UR5E_DH, UR5E_HOME_Q, self.look, self.gripper)
