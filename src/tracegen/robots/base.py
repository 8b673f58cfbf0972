"""The robot-building interface every embodiment implements (FR3 here; UR5e-like, small arm, bimanual later).

A :class:`RobotBuilder` adds one arm with its gripper to an ``mujoco.MjSpec`` under a name prefix and
returns a :class:`RobotSpec`: the names of everything a controller, an IK solver (mink) or a task
needs. After compiling, :meth:`RobotSpec.bind` resolves the names to ids in a :class:`RobotHandle`,
which reads and writes joint state and actuator targets on ``MjData``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from tracegen.errors import InputError

# Collision bits shared by robots and tasks: links of an arm carry ARM_COLLISION_BIT as contype and collide
# with task objects (whose conaffinity includes the bit) but not with each other nor with the table.
WORLD_COLLISION_BIT = 1
ARM_COLLISION_BIT = 2
OBJECT_CONAFFINITY = WORLD_COLLISION_BIT | ARM_COLLISION_BIT


@dataclass(frozen=True)
class RobotSpec:
    """Names (already prefixed) of a robot inside a compiled model, plus its kinematic constants.

    base_body: the body whose frame is the robot base (``T_world_base``).
    arm_joints / arm_actuators: hinge joints and their position actuators, base to tip.
    finger_joints / gripper_actuators: slide joints of the parallel gripper and their actuators.
    tcp_site: tool centre point between the finger pads (z axis points out of the hand).
    flange_site: the arm's flange (end of the kinematic chain, before the hand), or "" if unknown.
    hand_body: the body that holds grasped objects.
    home_q: (n_arm,) home configuration in radians.  q_min / q_max: joint limits in radians.
    gripper_open / gripper_closed: actuator targets (metres of finger travel) of an open / closed gripper.
    finger_pad_half_extent: (3,) half size of the box between the pads, in the TCP frame (grasp check).
    """

    name: str
    base_body: str
    arm_joints: tuple[str, ...]
    arm_actuators: tuple[str, ...]
    finger_joints: tuple[str, ...]
    gripper_actuators: tuple[str, ...]
    tcp_site: str
    flange_site: str
    hand_body: str
    home_q: tuple[float, ...]
    q_min: tuple[float, ...]
    q_max: tuple[float, ...]
    gripper_open: float
    gripper_closed: float
    finger_pad_half_extent: tuple[float, float, float] = (0.012, 0.045, 0.02)

    @property
    def n_arm(self) -> int:
        return len(self.arm_joints)

    def bind(self, model) -> RobotHandle:
        """Resolve the names in a compiled ``MjModel``; raises InputError naming a missing element."""
        return RobotHandle(self, model)


def element_id(model, kind, name: str, robot: str) -> int:
    """Id of element ``name`` of ``kind`` in a compiled model; InputError naming the robot if missing."""
    import mujoco

    idx = mujoco.mj_name2id(model, kind, name)
    if idx < 0:
        raise InputError(f"robot {robot}: model has no {kind.name[6:].lower()} named {name!r}")
    return idx


class RobotHandle:
    """A :class:`RobotSpec` bound to a compiled model: ids, state access, actuator targets."""

    def __init__(self, spec: RobotSpec, model) -> None:
        import mujoco

        def ident(kind, name: str) -> int:
            return element_id(model, kind, name, spec.name)

        obj = mujoco.mjtObj
        self.spec = spec
        self.model = model
        self.base_body = ident(obj.mjOBJ_BODY, spec.base_body)
        self.hand_body = ident(obj.mjOBJ_BODY, spec.hand_body)
        self.tcp_site = ident(obj.mjOBJ_SITE, spec.tcp_site)
        self.arm_joints = np.array([ident(obj.mjOBJ_JOINT, n) for n in spec.arm_joints])
        self.arm_qpos = model.jnt_qposadr[self.arm_joints]
        self.arm_dof = model.jnt_dofadr[self.arm_joints]
        self.arm_actuators = np.array([ident(obj.mjOBJ_ACTUATOR, n) for n in spec.arm_actuators])
        self.finger_joints = np.array([ident(obj.mjOBJ_JOINT, n) for n in spec.finger_joints], dtype=int)
        self.finger_qpos = (
            model.jnt_qposadr[self.finger_joints] if len(self.finger_joints) else np.zeros(0, int)
        )
        self.gripper_actuators = np.array(
            [ident(obj.mjOBJ_ACTUATOR, n) for n in spec.gripper_actuators], dtype=int
        )
        self.q_min = np.asarray(spec.q_min, float)
        self.q_max = np.asarray(spec.q_max, float)
        self.home_q = np.asarray(spec.home_q, float)

    def q(self, data) -> np.ndarray:
        """(n_arm,) arm joint angles in radians."""
        return data.qpos[self.arm_qpos].copy()

    def gripper_width(self, data) -> float:
        """Opening between the fingers in metres (sum of finger travels)."""
        return float(data.qpos[self.finger_qpos].sum()) if len(self.finger_qpos) else 0.0

    def set_q(self, data, q: np.ndarray, gripper: float | None = None) -> None:
        """Teleport the arm (and fingers) to ``q`` with zero velocity, and hold it there."""
        data.qpos[self.arm_qpos] = q
        data.qvel[self.arm_dof] = 0.0
        data.ctrl[self.arm_actuators] = q
        if gripper is not None and len(self.finger_qpos):
            width = self.gripper_target(gripper)
            data.qpos[self.finger_qpos] = width
            data.ctrl[self.gripper_actuators] = width

    def gripper_target(self, opening: float) -> float:
        """Actuator target for an opening command in [0, 1] (0 closed, 1 open)."""
        s = self.spec
        return s.gripper_closed + float(np.clip(opening, 0.0, 1.0)) * (s.gripper_open - s.gripper_closed)

    def command(self, data, q: np.ndarray, opening: float) -> None:
        """Set position targets: arm joints (radians, clipped to limits) and gripper opening in [0, 1]."""
        data.ctrl[self.arm_actuators] = np.clip(q, self.q_min, self.q_max)
        data.ctrl[self.gripper_actuators] = self.gripper_target(opening)

    def tcp_pose(self, data) -> np.ndarray:
        """(4, 4) ``T_world_tcp``."""
        T = np.eye(4)
        T[:3, :3] = data.site_xmat[self.tcp_site].reshape(3, 3)
        T[:3, 3] = data.site_xpos[self.tcp_site]
        return T

    def base_pose(self, data) -> np.ndarray:
        """(4, 4) ``T_world_base``."""
        T = np.eye(4)
        T[:3, :3] = data.xmat[self.base_body].reshape(3, 3)
        T[:3, 3] = data.xpos[self.base_body]
        return T


class RobotBuilder(ABC):
    """Adds a robot to an ``MjSpec``. Implement :meth:`build` for a new embodiment."""

    name: str = "robot"

    @abstractmethod
    def build(
        self, spec, prefix: str, base_pos: tuple[float, float, float], base_yaw: float = 0.0
    ) -> RobotSpec:
        """Add the robot's bodies, joints, actuators and sites to ``spec`` (names start with ``prefix``)."""
