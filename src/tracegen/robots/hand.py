"""A human-hand stand-in: a floating articulated hand (palm, four two-joint fingers, a thumb, a forearm)
moved by a mocap body.

The hand is not a robot arm, so its "joint" vector is the mocap pose ``q = (x, y, z, rx, ry, rz)``: the
TCP position (m, world) and the TCP orientation as a rotation vector (rad). The TCP sits
``tcp_below_palm`` under the palm with its z axis pointing out of the palm (down when grasping from
above), exactly like a robot's TCP. The finger curl follows the gripper opening (1 open = straight
fingers, 0 closed = curled); fingers are visual only, the palm collides (pushing). Its environment
(mocap "IK" and human-like motion) is :class:`tracegen.sim.hand_env.HandEnv`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tracegen.errors import InputError
from tracegen.geometry import (
    matrix_to_quat,
    matrix_to_rotvec,
    quat_to_matrix,
    rotvec_to_matrix,
    tcp_down_rotation,
    yaw_quat,
)
from tracegen.robots.base import RobotBuilder, RobotHandle, RobotSpec, element_id

SKIN_TONES: tuple[tuple[float, float, float], ...] = (
    (0.96, 0.80, 0.69),
    (0.90, 0.72, 0.58),
    (0.80, 0.60, 0.45),
    (0.66, 0.46, 0.32),
    (0.50, 0.34, 0.24),
    (0.36, 0.24, 0.17),
)
SLEEVE_COLORS: tuple[tuple[float, float, float], ...] = (
    (0.2, 0.25, 0.45),
    (0.5, 0.12, 0.12),
    (0.15, 0.15, 0.15),
    (0.85, 0.85, 0.82),
    (0.25, 0.45, 0.3),
)
HAND_POSE_NAMES = ("mocap_x", "mocap_y", "mocap_z", "mocap_rx", "mocap_ry", "mocap_rz")
HAND_HOME_POS = (0.3, 0.0, 0.3)
HAND_POS_MIN = (-0.2, -0.7, -0.05)
HAND_POS_MAX = (1.0, 0.7, 1.0)
FINGER_CURL_CLOSED = 1.1  # rad per finger joint at opening 0


def pose_vector(pos, R: np.ndarray) -> np.ndarray:
    """The hand's q (6,) from a TCP position (3,) and rotation (3, 3)."""
    return np.concatenate([np.asarray(pos, float), matrix_to_rotvec(R)])


@dataclass(frozen=True)
class HandLook:
    """Sizes (m) and colours of the hand stand-in (an adult hand: palm ~9 x 8 cm, fingers ~8 cm)."""

    skin_rgb: tuple[float, float, float] = SKIN_TONES[1]
    sleeve_rgb: tuple[float, float, float] = SLEEVE_COLORS[0]
    palm_half: tuple[float, float, float] = (0.045, 0.04, 0.012)
    finger_radius: float = 0.0085
    finger_lengths: tuple[float, float, float, float] = (0.075, 0.085, 0.08, 0.065)
    thumb_length: float = 0.06
    tcp_below_palm: float = 0.045
    forearm_length: float = 0.22
    finger_kp: float = 2.0
    finger_damping: float = 0.05


@dataclass(frozen=True)
class HandSpec(RobotSpec):
    """A :class:`RobotSpec` whose ``arm_joints`` name the mocap pose coordinates (see the module doc)."""

    mocap_body: str = ""

    def bind(self, model) -> HandHandle:
        return HandHandle(self, model)


class HandHandle(RobotHandle):
    """The hand bound to a compiled model. ``q`` is the mocap pose (6,); ``arm_qpos`` the finger joints."""

    def __init__(self, spec: HandSpec, model) -> None:
        import mujoco

        def ident(kind, name: str) -> int:
            return element_id(model, kind, name, spec.name)

        obj = mujoco.mjtObj
        self.spec = spec
        self.model = model
        self.base_body = ident(obj.mjOBJ_BODY, spec.base_body)
        self.hand_body = ident(obj.mjOBJ_BODY, spec.hand_body)
        self.mocap_id = int(model.body_mocapid[ident(obj.mjOBJ_BODY, spec.mocap_body)])
        if self.mocap_id < 0:
            raise InputError(f"robot {spec.name}: body {spec.mocap_body!r} is not a mocap body")
        self.tcp_site = ident(obj.mjOBJ_SITE, spec.tcp_site)
        self.finger_joints = np.array([ident(obj.mjOBJ_JOINT, n) for n in spec.finger_joints], dtype=int)
        self.finger_qpos = model.jnt_qposadr[self.finger_joints]
        self.arm_joints = self.finger_joints
        self.arm_qpos = self.finger_qpos
        self.arm_dof = model.jnt_dofadr[self.finger_joints]
        self.arm_actuators = np.zeros(0, int)
        self.gripper_actuators = np.array(
            [ident(obj.mjOBJ_ACTUATOR, n) for n in spec.gripper_actuators], dtype=int
        )
        self.q_min = np.asarray(spec.q_min, float)
        self.q_max = np.asarray(spec.q_max, float)
        self.home_q = np.asarray(spec.home_q, float)
        self._tcp_in_mocap = np.asarray(model.site_pos[self.tcp_site], float).copy()

    def q(self, data) -> np.ndarray:
        """(6,) mocap pose: TCP position and rotation vector."""
        R = quat_to_matrix(data.mocap_quat[self.mocap_id])
        return pose_vector(data.mocap_pos[self.mocap_id] + R @ self._tcp_in_mocap, R)

    def _set_pose(self, data, q: np.ndarray) -> None:
        q = np.clip(np.asarray(q, float), self.q_min, self.q_max)
        R = rotvec_to_matrix(q[3:])
        data.mocap_pos[self.mocap_id] = q[:3] - R @ self._tcp_in_mocap
        data.mocap_quat[self.mocap_id] = matrix_to_quat(R)

    def gripper_width(self, data) -> float:
        """Mean finger curl (rad): the hand's stand-in for a gripper opening."""
        return float(data.qpos[self.finger_qpos].mean())

    def set_q(self, data, q: np.ndarray, gripper: float | None = None) -> None:
        self._set_pose(data, q)
        if gripper is not None:
            curl = self.gripper_target(gripper)
            data.qpos[self.finger_qpos] = curl
            data.qvel[self.arm_dof] = 0.0
            data.ctrl[self.gripper_actuators] = curl

    def command(self, data, q: np.ndarray, opening: float) -> None:
        self._set_pose(data, q)
        data.ctrl[self.gripper_actuators] = self.gripper_target(opening)


class HandBuilder(RobotBuilder):
    """Adds the hand stand-in (a mocap body and its articulated fingers) to an ``MjSpec``."""

    name = "hand"

    def __init__(self, look: HandLook | None = None) -> None:
        self.look = look or HandLook()

    @classmethod
    def sample(cls, rng: np.random.Generator) -> HandBuilder:
        """A hand with a random skin tone, sleeve colour and a +-8 % size."""
        scale = float(rng.uniform(0.92, 1.08))
        base = HandLook()
        look = HandLook(
            skin_rgb=SKIN_TONES[int(rng.integers(len(SKIN_TONES)))],
            sleeve_rgb=SLEEVE_COLORS[int(rng.integers(len(SLEEVE_COLORS)))],
            palm_half=tuple(scale * h for h in base.palm_half),
            finger_radius=scale * base.finger_radius,
            finger_lengths=tuple(scale * f for f in base.finger_lengths),
            thumb_length=scale * base.thumb_length,
        )
        return cls(look)

    def build(self, spec, prefix: str = "hand/", base_pos=(0.0, 0.0, 0.0), base_yaw: float = 0.0) -> HandSpec:
        import mujoco

        g = self.look
        geom_t = mujoco.mjtGeom
        skin = [*g.skin_rgb, 1.0]
        # The "person's" frame (T_world_base): where the robot base would be; nothing to see.
        spec.worldbody.add_body(name=f"{prefix}base", pos=list(base_pos))
        R0 = tcp_down_rotation(0.0)
        quat0 = matrix_to_quat(R0)
        tcp_local = np.array([0.0, 0.0, 0.0])
        # Mocap body frame = TCP frame shifted up: z points out of the palm (down), x along the fingers.
        palm_z = -g.tcp_below_palm
        mocap = spec.worldbody.add_body(
            name=f"{prefix}palm",
            mocap=True,
            pos=list(np.asarray(HAND_HOME_POS) - R0 @ tcp_local),
            quat=quat0.tolist(),
        )
        px, py, pz = g.palm_half
        mocap.add_geom(
            name=f"{prefix}palm_geom",
            type=geom_t.mjGEOM_BOX,
            size=[px, py, pz],
            pos=[0.0, 0.0, palm_z],
            rgba=skin,
            friction=[1.0, 0.01, 0.001],
        )
        # Wrist and forearm, going back (-x) and up (-z, since z points down) towards the person.
        wrist = np.array([-px - 0.01, 0.0, palm_z - 0.005])
        elbow = wrist + g.forearm_length * np.array([-0.85, 0.0, -0.53])
        mocap.add_geom(
            name=f"{prefix}wrist_geom",
            type=geom_t.mjGEOM_CAPSULE,
            size=[py * 0.75, 0, 0],
            fromto=[*(wrist + np.array([0.02, 0.0, 0.0])).tolist(), *wrist.tolist()],
            rgba=skin,
            contype=0,
            conaffinity=0,
        )
        mocap.add_geom(
            name=f"{prefix}forearm_geom",
            type=geom_t.mjGEOM_CAPSULE,
            size=[py * 0.85, 0, 0],
            fromto=[*(wrist + 0.25 * (elbow - wrist)).tolist(), *elbow.tolist()],
            rgba=[*g.sleeve_rgb, 1.0],
            contype=0,
            conaffinity=0,
        )
        mocap.add_site(name=f"{prefix}tcp", pos=tcp_local.tolist(), size=[0.005, 0, 0], group=4)
        joints, acts = [], []
        ys = np.linspace(-py * 0.8, py * 0.8, len(g.finger_lengths))
        fingers = [
            (f"f{i}", (px, y, palm_z), 0.0, length)
            for i, (y, length) in enumerate(zip(ys, g.finger_lengths, strict=True))
        ]
        # The thumb leaves the palm's -y side, pointing forward and inward.
        fingers.append(("thumb", (px * 0.1, -py, palm_z + pz * 0.5), -1.0, g.thumb_length))
        r = g.finger_radius
        for name, origin, yaw, length in fingers:
            parent = mocap
            seg = length / 2
            pos = list(origin)
            quat = yaw_quat(yaw)
            for k in range(2):
                body = parent.add_body(name=f"{prefix}{name}_{k}", pos=pos, quat=quat)
                jname = f"{prefix}{name}_joint{k}"
                body.add_joint(
                    name=jname,
                    type=mujoco.mjtJoint.mjJNT_HINGE,
                    axis=[0, -1, 0],  # positive curl bends the finger towards +z (out of the palm)
                    range=[-0.1, 1.6],
                    limited=mujoco.mjtLimited.mjLIMITED_TRUE,
                    damping=g.finger_damping,
                    armature=0.001,
                )
                body.add_geom(
                    name=f"{prefix}{name}_{k}_geom",
                    type=geom_t.mjGEOM_CAPSULE,
                    size=[r * (1.0 - 0.12 * k), 0, 0],
                    fromto=[0, 0, 0, seg, 0, 0],
                    rgba=skin,
                    contype=0,
                    conaffinity=0,
                    mass=0.01,
                )
                act = spec.add_actuator(
                    name=f"{prefix}{name}_act{k}", target=jname, trntype=mujoco.mjtTrn.mjTRN_JOINT
                )
                act.set_to_position(kp=g.finger_kp)
                act.ctrlrange = [-0.1, 1.6]
                act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
                joints.append(jname)
                acts.append(act.name)
                parent, pos, quat = body, [seg, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]
        home = pose_vector(HAND_HOME_POS, R0)
        return HandSpec(
            name=self.name,
            base_body=f"{prefix}base",
            arm_joints=HAND_POSE_NAMES,
            arm_actuators=(),
            finger_joints=tuple(joints),
            gripper_actuators=tuple(acts),
            tcp_site=f"{prefix}tcp",
            flange_site="",
            hand_body=f"{prefix}palm",
            home_q=tuple(home.tolist()),
            q_min=(*HAND_POS_MIN, -4.0, -4.0, -4.0),
            q_max=(*HAND_POS_MAX, 4.0, 4.0, 4.0),
            gripper_open=0.0,
            gripper_closed=FINGER_CURL_CLOSED,
            mocap_body=f"{prefix}palm",
        )
