"""A small 5-DoF arm in the style of low-cost hobby arms (SO-100 / Koch-like), built in code (standard DH).

Joints: base yaw, shoulder pitch, elbow pitch, wrist pitch, wrist roll, then a small jaw gripper. With five
joints the tool can point straight down at any reachable position with any yaw (the wrist roll), which
is all the experts ask for. The links are about 1.3 x an SO-100's so that the arm, clamped to the
table ``mount_x`` in front of the scene's robot origin, covers a reduced workspace
(:data:`SMALL_ARM_WORKSPACE`).
Looks: orange printed links, black servos, a narrow dark jaw.
"""

from __future__ import annotations

import numpy as np

from tracegen.robots.base import RobotBuilder, RobotSpec
from tracegen.robots.chain import ArmLook, DHRow, GripperLook, add_base, build_single_arm

SMALL_ARM_DH: tuple[DHRow, ...] = (
    DHRow(0.0, 0.1, np.pi / 2, q_min=-2.2, q_max=2.2),
    DHRow(0.26, 0.0, 0.0, q_min=-0.2, q_max=np.pi),
    DHRow(0.25, 0.0, 0.0, q_min=-2.8, q_max=0.2),
    DHRow(0.0, 0.0, np.pi / 2, offset=np.pi / 2, q_min=-2.6, q_max=2.6),
    DHRow(0.0, 0.04, 0.0, q_min=-np.pi, q_max=np.pi),
)
SMALL_ARM_MOUNT_X = 0.2
# Layout ranges (world x, y in metres) this arm reaches pointing down from table height to 0.3 m.
SMALL_ARM_WORKSPACE = ((0.38, 0.56), (-0.2, 0.2))
# TCP at (0.46, 0, 0.2) pointing down, yaw 0.
SMALL_ARM_HOME_Q = (0.0, 1.529, -1.609, -1.492, 0.0)
SMALL_ARM_LOOK = ArmLook(
    link_rgba=(0.95, 0.55, 0.15, 1.0),
    joint_rgba=(0.08, 0.08, 0.09, 1.0),
    base_rgba=(0.08, 0.08, 0.09, 1.0),
    link_radius=0.022,
    link_mass=0.3,
    kp=600.0,
    damping=30.0,
    armature=0.02,
)
SMALL_ARM_GRIPPER = GripperLook(
    palm_half=(0.018, 0.045, 0.018),
    pad_half=(0.008, 0.005, 0.022),
    finger_travel=0.032,
    tcp_offset=0.1,
    palm_rgba=(0.1, 0.1, 0.1, 1.0),
    pad_rgba=(0.95, 0.55, 0.15, 1.0),
    finger_kp=150.0,
    finger_force=30.0,
)


class SmallArmBuilder(RobotBuilder):
    """Builds the small 5-DoF arm, its base ``mount_x`` metres in front of the requested base position."""

    name = "small_arm"

    def __init__(
        self,
        look: ArmLook = SMALL_ARM_LOOK,
        gripper: GripperLook = SMALL_ARM_GRIPPER,
        mount_x: float = SMALL_ARM_MOUNT_X,
    ) -> None:
        self.look, self.gripper, self.mount_x = look, gripper, mount_x

    def build(
        self, spec, prefix: str = "small_arm/", base_pos=(0.0, 0.0, 0.0), base_yaw: float = 0.0
    ) -> RobotSpec:
        c, s = np.cos(base_yaw), np.sin(base_yaw)
        pos = np.asarray(base_pos, float) + self.mount_x * np.array([c, s, 0.0])
        base = add_base(spec, prefix, pos.tolist(), base_yaw, self.look, 0.05, 0.03)
        return build_single_arm(
            spec,
            self.name,
            prefix,
            base,
            SMALL_ARM_DH,
            SMALL_ARM_HOME_Q,
            self.look,
            self.gripper,
            finger_pad_half_extent=(0.01, 0.035, 0.02),
        )
