"""Franka Research 3 built in code with ``mujoco.MjSpec``: kinematically faithful, simple geometry.

Kinematics source: Franka Robotics, "Robot and interface specifications" (FCI documentation,
frankaemika.github.io/docs/control_parameters.html), FR3 section: the modified (Craig) Denavit-Hartenberg
parameters below, the FR3 joint position limits, the flange offset d = 0.107 m, and the Franka Hand
mounted at the flange rotated by -pi/4 about z with its tool centre point 0.1034 m along the flange z.
Each link's frame is exactly the DH frame ``i``: frame i = frame i-1 * RotX(alpha) * TransX(a) *
RotZ(theta_i) * TransZ(d). Geometry: capsules between joint origins that collide with task objects
(not with each other nor the table), and box-shaped hand and finger pads that collide with everything.
Links have gravity compensation and position servos.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tracegen.geometry import matrix_to_quat, yaw_quat
from tracegen.robots.base import ARM_COLLISION_BIT, RobotBuilder, RobotSpec

# (a [m], d [m], alpha [rad]) per joint, modified DH, from the FR3 FCI documentation.
FR3_DH: tuple[tuple[float, float, float], ...] = (
    (0.0, 0.333, 0.0),
    (0.0, 0.0, -np.pi / 2),
    (0.0, 0.316, np.pi / 2),
    (0.0825, 0.0, np.pi / 2),
    (-0.0825, 0.384, -np.pi / 2),
    (0.0, 0.0, np.pi / 2),
    (0.088, 0.0, np.pi / 2),
)
FR3_FLANGE_D = 0.107
FR3_Q_MIN = (-2.7437, -1.7837, -2.9007, -3.0421, -2.8065, 0.5445, -3.0159)
FR3_Q_MAX = (2.7437, 1.7837, 2.9007, -0.1518, 2.8065, 4.5169, 3.0159)
FR3_HOME_Q = (0.0, -0.785398, 0.0, -2.356194, 0.0, 1.570796, 0.785398)
HAND_YAW = -np.pi / 4
HAND_TCP_Z = 0.1034
FINGER_TRAVEL = 0.04


def dh_transform(a: float, d: float, alpha: float, theta: float) -> np.ndarray:
    """(4, 4) modified-DH link transform RotX(alpha) TransX(a) RotZ(theta) TransZ(d)."""
    ca, sa, ct, st = np.cos(alpha), np.sin(alpha), np.cos(theta), np.sin(theta)
    return np.array(
        [
            [ct, -st, 0.0, a],
            [st * ca, ct * ca, -sa, -d * sa],
            [st * sa, ct * sa, ca, d * ca],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def fr3_flange_pose(q: np.ndarray) -> np.ndarray:
    """(4, 4) ``T_base_flange`` of the FR3 for joint angles ``q`` (7,), straight from the DH table."""
    T = np.eye(4)
    for (a, d, alpha), theta in zip(FR3_DH, np.asarray(q, float), strict=True):
        T = T @ dh_transform(a, d, alpha, theta)
    return T @ dh_transform(0.0, FR3_FLANGE_D, 0.0, 0.0)


def fr3_tcp_pose(q: np.ndarray) -> np.ndarray:
    """(4, 4) ``T_base_tcp``: flange, then the hand's -pi/4 yaw and 0.1034 m offset."""
    return fr3_flange_pose(q) @ dh_transform(0.0, HAND_TCP_Z, 0.0, HAND_YAW)


@dataclass(frozen=True)
class FR3Geometry:
    """Simple-shape geometry and servo gains of the built FR3."""

    link_radius: float = 0.055
    link_rgba: tuple[float, float, float, float] = (0.92, 0.92, 0.93, 1.0)
    joint_rgba: tuple[float, float, float, float] = (0.25, 0.25, 0.28, 1.0)
    hand_rgba: tuple[float, float, float, float] = (0.95, 0.95, 0.95, 1.0)
    pad_rgba: tuple[float, float, float, float] = (0.15, 0.15, 0.15, 1.0)
    link_mass: tuple[float, ...] = (4.97, 0.65, 3.23, 3.59, 1.23, 1.67, 0.74)
    kp: tuple[float, ...] = (4500.0, 4500.0, 3500.0, 3500.0, 2000.0, 2000.0, 2000.0)
    damping: tuple[float, ...] = (200.0, 200.0, 150.0, 150.0, 60.0, 60.0, 40.0)
    armature: float = 0.1
    finger_kp: float = 300.0
    finger_force: float = 70.0
    pad_friction: tuple[float, float, float] = (1.5, 0.02, 0.002)


class FR3Builder(RobotBuilder):
    """Builds the FR3 + parallel gripper into an ``MjSpec`` (see the module docstring for the source)."""

    name = "fr3"

    def __init__(self, geometry: FR3Geometry | None = None) -> None:
        self.geometry = geometry or FR3Geometry()

    def build(self, spec, prefix: str = "fr3/", base_pos=(0.0, 0.0, 0.0), base_yaw: float = 0.0) -> RobotSpec:
        import mujoco

        g = self.geometry
        angle = (
            180.0 / np.pi if spec.compiler.degree else 1.0
        )  # joint ranges follow the compiler's angle unit
        geom_t = mujoco.mjtGeom
        base = spec.worldbody.add_body(name=f"{prefix}base", pos=list(base_pos), quat=yaw_quat(base_yaw))
        base.add_geom(
            name=f"{prefix}base_geom",
            type=geom_t.mjGEOM_CYLINDER,
            size=[0.09, 0.05, 0],
            pos=[0, 0, 0.05],
            rgba=list(g.joint_rgba),
            contype=0,
            conaffinity=0,
            mass=4.0,
        )
        parent = base
        joints, actuators = [], []
        transforms = [dh_transform(a, d, alpha, 0.0) for a, d, alpha in FR3_DH]
        next_offsets = [t[:3, 3] for t in transforms[1:]] + [np.array([0.0, 0.0, FR3_FLANGE_D])]
        for i, (T, p_next) in enumerate(zip(transforms, next_offsets, strict=True)):
            body = parent.add_body(
                name=f"{prefix}link{i + 1}", pos=T[:3, 3].tolist(), quat=matrix_to_quat(T[:3, :3]).tolist()
            )
            body.gravcomp = 1.0
            jname = f"{prefix}joint{i + 1}"
            body.add_joint(
                name=jname,
                type=mujoco.mjtJoint.mjJNT_HINGE,
                axis=[0, 0, 1],
                range=[FR3_Q_MIN[i] * angle, FR3_Q_MAX[i] * angle],
                limited=mujoco.mjtLimited.mjLIMITED_TRUE,
                damping=g.damping[i],
                armature=g.armature,
            )
            body.add_geom(
                name=f"{prefix}link{i + 1}_joint",
                type=geom_t.mjGEOM_CYLINDER,
                size=[g.link_radius, 0.06, 0],
                rgba=list(g.joint_rgba),
                contype=ARM_COLLISION_BIT,
                conaffinity=0,
                mass=0.3 * g.link_mass[i],
            )
            if np.linalg.norm(p_next) > 1e-6:
                body.add_geom(
                    name=f"{prefix}link{i + 1}_geom",
                    type=geom_t.mjGEOM_CAPSULE,
                    size=[g.link_radius * 0.9, 0, 0],
                    fromto=[0, 0, 0, *p_next.tolist()],
                    rgba=list(g.link_rgba),
                    contype=ARM_COLLISION_BIT,
                    conaffinity=0,
                    mass=0.7 * g.link_mass[i],
                )
            act = spec.add_actuator(
                name=f"{prefix}actuator{i + 1}", target=jname, trntype=mujoco.mjtTrn.mjTRN_JOINT
            )
            act.set_to_position(kp=g.kp[i])
            act.ctrlrange = [FR3_Q_MIN[i], FR3_Q_MAX[i]]
            act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
            joints.append(jname)
            actuators.append(act.name)
            parent = body
        parent.add_site(name=f"{prefix}flange", pos=[0, 0, FR3_FLANGE_D], size=[0.005, 0, 0], group=4)

        hand = parent.add_body(
            name=f"{prefix}hand",
            pos=[0, 0, FR3_FLANGE_D],
            quat=yaw_quat(HAND_YAW),
        )
        hand.gravcomp = 1.0
        hand.add_geom(
            name=f"{prefix}hand_geom",
            type=geom_t.mjGEOM_BOX,
            size=[0.025, 0.095, 0.03],
            pos=[0, 0, 0.03],
            rgba=list(g.hand_rgba),
            mass=0.73,
            contype=1,
            conaffinity=1,
        )
        hand.add_site(name=f"{prefix}tcp", pos=[0, 0, HAND_TCP_Z], size=[0.005, 0, 0], group=4)
        fingers, finger_acts = [], []
        for k, sign in enumerate((1.0, -1.0)):
            finger = hand.add_body(name=f"{prefix}finger{k + 1}", pos=[0, 0, 0.0584])
            finger.gravcomp = 1.0
            jname = f"{prefix}finger_joint{k + 1}"
            finger.add_joint(
                name=jname,
                type=mujoco.mjtJoint.mjJNT_SLIDE,
                axis=[0, sign, 0],
                range=[0, FINGER_TRAVEL],
                limited=mujoco.mjtLimited.mjLIMITED_TRUE,
                damping=10.0,
                armature=0.01,
            )
            finger.add_geom(
                name=f"{prefix}finger{k + 1}_pad",
                type=geom_t.mjGEOM_BOX,
                size=[0.01, 0.007, 0.026],
                pos=[0, sign * 0.007, 0.034],
                rgba=list(g.pad_rgba),
                mass=0.015,
                friction=list(g.pad_friction),
                condim=4,
                contype=1,
                conaffinity=1,
            )
            act = spec.add_actuator(
                name=f"{prefix}finger_actuator{k + 1}", target=jname, trntype=mujoco.mjtTrn.mjTRN_JOINT
            )
            act.set_to_position(kp=g.finger_kp)
            act.ctrlrange = [0, FINGER_TRAVEL]
            act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
            act.forcerange = [-g.finger_force, g.finger_force]
            act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
            fingers.append(jname)
            finger_acts.append(act.name)
        return RobotSpec(
            name=self.name,
            base_body=f"{prefix}base",
            arm_joints=tuple(joints),
            arm_actuators=tuple(actuators),
            finger_joints=tuple(fingers),
            gripper_actuators=tuple(finger_acts),
            tcp_site=f"{prefix}tcp",
            flange_site=f"{prefix}flange",
            hand_body=f"{prefix}hand",
            home_q=FR3_HOME_Q,
            q_min=FR3_Q_MIN,
            q_max=FR3_Q_MAX,
            gripper_open=FINGER_TRAVEL,
            gripper_closed=0.0,
        )
