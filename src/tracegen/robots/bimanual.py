"""A bimanual pair: two 6-DoF arms with spherical wrists (ViperX / ALOHA-like), side by side, built in code.

Each arm (standard DH): waist, shoulder, elbow, forearm roll, wrist pitch, wrist roll, then a jaw
gripper. The arms' bases sit ``half_spacing`` to the left (+y) and right (-y) of the scene's robot origin,
both facing +x. One arm is *active* (chosen per episode, e.g. the side of the work): its TCP, hand and
gripper are the :class:`RobotSpec`'s. ``arm_joints`` lists the active arm's six joints, then the passive
arm's six, so the passive arm is held at its ready pose by the same servos (the experts' IK has zero
Jacobian for it and its nullspace posture term keeps it at home). Looks: black links, dark-red caps.
"""

from __future__ import annotations

import numpy as np

from tracegen.errors import InputError
from tracegen.robots.base import RobotBuilder, RobotSpec
from tracegen.robots.chain import ArmLook, DHRow, GripperLook, add_base, add_dh_arm, add_parallel_gripper

PAIR_ARM_DH: tuple[DHRow, ...] = (
    DHRow(0.0, 0.13, np.pi / 2, q_min=-np.pi, q_max=np.pi),
    DHRow(0.34, 0.0, 0.0, q_min=-0.3, q_max=np.pi),
    DHRow(0.0, 0.0, np.pi / 2, offset=np.pi / 2, q_min=-2.5, q_max=2.5),
    DHRow(0.0, 0.33, -np.pi / 2, q_min=-np.pi, q_max=np.pi),
    DHRow(0.0, 0.0, np.pi / 2, q_min=-2.2, q_max=2.2),
    DHRow(0.0, 0.07, 0.0, q_min=-np.pi, q_max=np.pi),
)
PAIR_HALF_SPACING = 0.26
# Layout ranges (world x, y) each arm covers pointing down, for the left (+y) arm; mirror y for the right.
PAIR_WORKSPACE_LEFT = ((0.36, 0.54), (-0.06, 0.28))
# Per side: (waist, shoulder, elbow, forearm roll, wrist pitch, wrist roll); TCP at (0.45, +-0.1, 0.22), down.
PAIR_HOME_Q = {
    "left": (-0.342, 1.112, -1.248, 0.0, -1.434, -0.342),
    "right": (0.342, 1.112, -1.248, 0.0, -1.434, 0.342),
}
PAIR_LOOK = ArmLook(
    link_rgba=(0.1, 0.1, 0.11, 1.0),
    joint_rgba=(0.55, 0.1, 0.1, 1.0),
    base_rgba=(0.1, 0.1, 0.11, 1.0),
    link_radius=0.028,
    link_mass=0.6,
    kp=1500.0,
    damping=80.0,
    armature=0.05,
)
PAIR_GRIPPER = GripperLook(
    palm_half=(0.02, 0.05, 0.02),
    pad_half=(0.009, 0.006, 0.022),
    finger_travel=0.036,
    tcp_offset=0.1,
    palm_rgba=(0.1, 0.1, 0.11, 1.0),
    pad_rgba=(0.7, 0.7, 0.72, 1.0),
    finger_kp=200.0,
    finger_force=40.0,
)
SIDES = ("left", "right")


def pair_workspace(side: str) -> tuple[tuple[float, float], tuple[float, float]]:
    """The (x, y) layout ranges of the ``side`` arm."""
    (x0, x1), (y0, y1) = PAIR_WORKSPACE_LEFT
    return ((x0, x1), (y0, y1)) if side == "left" else ((x0, x1), (-y1, -y0))


class BimanualBuilder(RobotBuilder):
    """Builds the pair; ``active`` ('left' = +y or 'right') is the arm the experts drive."""

    name = "bimanual"

    def __init__(
        self,
        active: str = "left",
        look: ArmLook = PAIR_LOOK,
        gripper: GripperLook = PAIR_GRIPPER,
        half_spacing: float = PAIR_HALF_SPACING,
    ) -> None:
        if active not in SIDES:
            raise InputError(f"bimanual: active arm must be one of {SIDES}, got {active!r}")
        self.active, self.look, self.gripper, self.half_spacing = active, look, gripper, half_spacing

    def build(
        self, spec, prefix: str = "bimanual/", base_pos=(0.0, 0.0, 0.0), base_yaw: float = 0.0
    ) -> RobotSpec:
        import mujoco

        root = add_base(spec, prefix, base_pos, base_yaw, self.look, 0.02, 0.005)
        parts = {}
        for side, sign in (("left", 1.0), ("right", -1.0)):
            arm_prefix = f"{prefix}{side}/"
            mount = root.add_body(name=f"{arm_prefix}mount", pos=[0.0, sign * self.half_spacing, 0.0])
            mount.add_geom(
                name=f"{arm_prefix}mount_geom",
                type=mujoco.mjtGeom.mjGEOM_BOX,
                size=[0.06, 0.06, 0.01],
                pos=[0, 0, 0.01],
                rgba=list(self.look.base_rgba),
                contype=0,
                conaffinity=0,
                mass=1.0,
            )
            flange, joints, acts = add_dh_arm(spec, mount, arm_prefix, PAIR_ARM_DH, self.look)
            hand, tcp, fingers, finger_acts = add_parallel_gripper(spec, flange, arm_prefix, self.gripper)
            parts[side] = (joints, acts, hand, tcp, fingers, finger_acts, arm_prefix)
        passive = "right" if self.active == "left" else "left"
        a, p = parts[self.active], parts[passive]
        limits_min = tuple(r.q_min for r in PAIR_ARM_DH)
        limits_max = tuple(r.q_max for r in PAIR_ARM_DH)
        return RobotSpec(
            name=self.name,
            base_body=f"{prefix}base",
            arm_joints=tuple(a[0]) + tuple(p[0]),
            arm_actuators=tuple(a[1]) + tuple(p[1]),
            finger_joints=tuple(a[4]),
            gripper_actuators=tuple(a[5]),
            tcp_site=a[3],
            flange_site=f"{a[6]}flange",
            hand_body=a[2],
            home_q=PAIR_HOME_Q[self.active] + PAIR_HOME_Q[passive],
            q_min=limits_min * 2,
            q_max=limits_max * 2,
            gripper_open=self.gripper.finger_travel,
            gripper_closed=0.0,
        )
