"""Shared pieces for arms built in code: a standard-DH serial chain and a parallel-jaw gripper.

Standard (distal) Denavit-Hartenberg: frame i = frame i-1 * RotZ(theta_i + offset_i) * TransZ(d_i) *
TransX(a_i) * RotX(alpha_i). Body ``link{i}`` sits at frame i-1 with its hinge about its z axis, so the
constant part of row i is the pose of ``link{i+1}`` in ``link{i}``. :func:`dh_chain_pose` is the
closed-form forward kinematics used by the tests to check each built arm against its table.
Geometry is capsules along the DH offsets (visual, no collisions); the gripper's palm and pads collide.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tracegen.geometry import matrix_to_quat, yaw_quat


@dataclass(frozen=True)
class DHRow:
    """One standard-DH row: a (m), d (m), alpha (rad), theta offset (rad), joint limits (rad)."""

    a: float
    d: float
    alpha: float
    offset: float = 0.0
    q_min: float = -np.pi
    q_max: float = np.pi


@dataclass(frozen=True)
class ArmLook:
    """Colours, radii and servo gains of a built arm (RGBA in [0, 1])."""

    link_rgba: tuple[float, float, float, float] = (0.75, 0.77, 0.8, 1.0)
    joint_rgba: tuple[float, float, float, float] = (0.2, 0.35, 0.55, 1.0)
    base_rgba: tuple[float, float, float, float] = (0.2, 0.2, 0.22, 1.0)
    link_radius: float = 0.045
    link_mass: float = 1.5
    kp: float = 3000.0
    damping: float = 150.0
    armature: float = 0.1


@dataclass(frozen=True)
class GripperLook:
    """A parallel-jaw gripper: palm box half size (m), finger travel (m), TCP offset along flange z (m)."""

    palm_half: tuple[float, float, float] = (0.025, 0.06, 0.025)
    pad_half: tuple[float, float, float] = (0.01, 0.006, 0.024)
    finger_travel: float = 0.04
    tcp_offset: float = 0.12
    palm_rgba: tuple[float, float, float, float] = (0.15, 0.15, 0.17, 1.0)
    pad_rgba: tuple[float, float, float, float] = (0.55, 0.55, 0.58, 1.0)
    finger_kp: float = 300.0
    finger_force: float = 60.0
    pad_friction: tuple[float, float, float] = (1.5, 0.02, 0.002)


def dh_standard(a: float, d: float, alpha: float, theta: float) -> np.ndarray:
    """(4, 4) standard-DH link transform RotZ(theta) TransZ(d) TransX(a) RotX(alpha)."""
    ca, sa, ct, st = np.cos(alpha), np.sin(alpha), np.cos(theta), np.sin(theta)
    return np.array(
        [
            [ct, -st * ca, st * sa, a * ct],
            [st, ct * ca, -ct * sa, a * st],
            [0.0, sa, ca, d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def dh_chain_pose(rows: tuple[DHRow, ...], q: np.ndarray, tcp_offset: float = 0.0) -> np.ndarray:
    """(4, 4) ``T_base_tcp`` of a standard-DH chain for joint angles ``q`` (n,), TCP along the last z."""
    T = np.eye(4)
    for row, theta in zip(rows, np.asarray(q, float), strict=True):
        T = T @ dh_standard(row.a, row.d, row.alpha, theta + row.offset)
    return T @ dh_standard(0.0, tcp_offset, 0.0, 0.0)


def add_dh_arm(
    spec, parent, prefix: str, rows: tuple[DHRow, ...], look: ArmLook
) -> tuple[object, list, list]:
    """Add the chain's bodies, hinges and position servos under ``parent``.

    Returns (the last link body, joint names, actuator names). The flange is the last link's frame after
    its row's constant transform (see the module docstring); the gripper goes there.
    """
    import mujoco

    geom_t = mujoco.mjtGeom
    body_parent, pose = parent, np.eye(4)
    joints, actuators = [], []
    for i, row in enumerate(rows):
        body = body_parent.add_body(
            name=f"{prefix}link{i + 1}", pos=pose[:3, 3].tolist(), quat=matrix_to_quat(pose[:3, :3]).tolist()
        )
        body.gravcomp = 1.0
        jname = f"{prefix}joint{i + 1}"
        body.add_joint(
            name=jname,
            type=mujoco.mjtJoint.mjJNT_HINGE,
            axis=[0, 0, 1],
            range=[row.q_min, row.q_max],
            limited=mujoco.mjtLimited.mjLIMITED_TRUE,
            damping=look.damping,
            armature=look.armature,
        )
        body.add_geom(
            name=f"{prefix}link{i + 1}_joint",
            type=geom_t.mjGEOM_CYLINDER,
            size=[look.link_radius * 1.1, look.link_radius * 1.05, 0],
            rgba=list(look.joint_rgba),
            contype=0,
            conaffinity=0,
            mass=0.3 * look.link_mass,
        )
        # Row i's constant transform, drawn as two capsules (along z by d, then along the offset x by a).
        c, s = np.cos(row.offset), np.sin(row.offset)
        elbow = np.array([0.0, 0.0, row.d])
        tip = elbow + row.a * np.array([c, s, 0.0])
        for k, (p0, p1) in enumerate(((np.zeros(3), elbow), (elbow, tip))):
            if np.linalg.norm(p1 - p0) > 1e-6:
                body.add_geom(
                    name=f"{prefix}link{i + 1}_geom{k}",
                    type=geom_t.mjGEOM_CAPSULE,
                    size=[look.link_radius * 0.85, 0, 0],
                    fromto=[*p0.tolist(), *p1.tolist()],
                    rgba=list(look.link_rgba),
                    contype=0,
                    conaffinity=0,
                    mass=0.35 * look.link_mass,
                )
        act = spec.add_actuator(
            name=f"{prefix}actuator{i + 1}", target=jname, trntype=mujoco.mjtTrn.mjTRN_JOINT
        )
        act.set_to_position(kp=look.kp)
        act.ctrlrange = [row.q_min, row.q_max]
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        joints.append(jname)
        actuators.append(act.name)
        body_parent = body
        pose = dh_standard(row.a, row.d, row.alpha, row.offset)
    flange = body_parent.add_body(
        name=f"{prefix}flange_body", pos=pose[:3, 3].tolist(), quat=matrix_to_quat(pose[:3, :3]).tolist()
    )
    flange.gravcomp = 1.0
    flange.add_site(name=f"{prefix}flange", size=[0.005, 0, 0], group=4)
    return flange, joints, actuators


def add_parallel_gripper(spec, flange, prefix: str, look: GripperLook) -> tuple[str, str, list, list]:
    """A palm box and two slide fingers along the flange's y; returns (hand body, tcp site, joints, acts)."""
    import mujoco

    geom_t = mujoco.mjtGeom
    ph = look.palm_half
    hand = flange.add_body(name=f"{prefix}hand")
    hand.gravcomp = 1.0
    hand.add_geom(
        name=f"{prefix}hand_geom",
        type=geom_t.mjGEOM_BOX,
        size=list(ph),
        pos=[0, 0, ph[2]],
        rgba=list(look.palm_rgba),
        mass=0.5,
    )
    hand.add_site(name=f"{prefix}tcp", pos=[0, 0, look.tcp_offset], size=[0.005, 0, 0], group=4)
    joints, acts = [], []
    pad = look.pad_half
    finger_z = look.tcp_offset - pad[2] + 0.004
    for k, sign in enumerate((1.0, -1.0)):
        finger = hand.add_body(name=f"{prefix}finger{k + 1}", pos=[0, 0, 2 * ph[2]])
        finger.gravcomp = 1.0
        jname = f"{prefix}finger_joint{k + 1}"
        finger.add_joint(
            name=jname,
            type=mujoco.mjtJoint.mjJNT_SLIDE,
            axis=[0, sign, 0],
            range=[0, look.finger_travel],
            limited=mujoco.mjtLimited.mjLIMITED_TRUE,
            damping=10.0,
            armature=0.01,
        )
        stem_len = (finger_z - 2 * ph[2]) / 2
        finger.add_geom(
            name=f"{prefix}finger{k + 1}_stem",
            type=geom_t.mjGEOM_BOX,
            size=[pad[0], pad[1], max(stem_len, 0.002)],
            pos=[0, sign * pad[1], max(stem_len, 0.002)],
            rgba=list(look.palm_rgba),
            mass=0.01,
            contype=0,
            conaffinity=0,
        )
        finger.add_geom(
            name=f"{prefix}finger{k + 1}_pad",
            type=geom_t.mjGEOM_BOX,
            size=list(pad),
            pos=[0, sign * pad[1], finger_z - 2 * ph[2]],
            rgba=list(look.pad_rgba),
            mass=0.015,
            friction=list(look.pad_friction),
            condim=4,
        )
        act = spec.add_actuator(
            name=f"{prefix}finger_actuator{k + 1}", target=jname, trntype=mujoco.mjtTrn.mjTRN_JOINT
        )
        act.set_to_position(kp=look.finger_kp)
        act.ctrlrange = [0, look.finger_travel]
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = [-look.finger_force, look.finger_force]
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        joints.append(jname)
        acts.append(act.name)
    return f"{prefix}hand", f"{prefix}tcp", joints, acts


def add_base(spec, prefix: str, base_pos, base_yaw: float, look: ArmLook, radius: float, height: float):
    """The robot's base body (frame ``T_world_base``) with a cylinder pedestal."""
    import mujoco

    base = spec.worldbody.add_body(name=f"{prefix}base", pos=list(base_pos), quat=yaw_quat(base_yaw))
    base.add_geom(
        name=f"{prefix}base_geom",
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=[radius, height / 2, 0],
        pos=[0, 0, height / 2],
        rgba=list(look.base_rgba),
        contype=0,
        conaffinity=0,
        mass=4.0,
    )
    return base


def build_single_arm(
    spec,
    name: str,
    prefix: str,
    base,
    dh: tuple[DHRow, ...],
    home_q: tuple[float, ...],
    look: ArmLook,
    gripper: GripperLook,
    **spec_fields,
):
    """Add a DH arm and a parallel gripper on ``base`` and return the :class:`RobotSpec` naming them.

    ``spec_fields`` are extra ``RobotSpec`` fields (e.g. ``finger_pad_half_extent``).
    """
    from tracegen.robots.base import RobotSpec

    flange, joints, acts = add_dh_arm(spec, base, prefix, dh, look)
    hand, tcp, fingers, finger_acts = add_parallel_gripper(spec, flange, prefix, gripper)
    return RobotSpec(
        name=name,
        base_body=f"{prefix}base",
        arm_joints=tuple(joints),
        arm_actuators=tuple(acts),
        finger_joints=tuple(fingers),
        gripper_actuators=tuple(finger_acts),
        tcp_site=tcp,
        flange_site=f"{prefix}flange",
        hand_body=hand,
        home_q=home_q,
        q_min=tuple(r.q_min for r in dh),
        q_max=tuple(r.q_max for r in dh),
        gripper_open=gripper.finger_travel,
        gripper_closed=0.0,
        **spec_fields,
    )
