"""A human-hand stand-in: a floating articulated hand (palm, four two-joint fingers, a thumb, a forearm)
moved by a mocap body, with human-like, irregular motion.

The hand is not a robot arm, so its "joint" vector is the mocap pose ``q = (x, y, z, rx, ry, rz)``: the
TCP position (m, world) and the TCP orientation as a rotation vector (rad). The TCP sits
``tcp_below_palm`` under the palm with its z axis pointing out of the palm (down when grasping from
above), exactly like a robot's TCP, so the simulation suite's tasks and experts run unchanged:
:class:`HandEnv` (a :class:`~tracegen.sim.env.SimEnv`) answers ``ik``/``plan``/``execute`` with mocap
poses, and the grasp assist welds objects to the mocap body. The finger curl follows the gripper opening
(1 open = straight fingers, 0 closed = curled); fingers are visual only, the palm collides (pushing).

Human-like motion (:class:`HumanMotion`): every segment gets a random speed factor, a skewed velocity
profile, a curved (bowed) path, an overshoot-free approach that stops short and then corrects, random
pauses between segments and a small smoothed tremor — the paper's "noisy human demonstrations".
Targets of grasps and releases are still reached exactly, so the experts succeed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tracegen.errors import InputError
from tracegen.sim.env import SimEnv
from tracegen.sim.robots.base import RobotBuilder, RobotHandle, RobotSpec, element_id
from tracegen.sim.trajectory import JointTrajectory, Waypoint, min_jerk, tcp_down_rotation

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


def rotvec_to_mat(rv: np.ndarray) -> np.ndarray:
    """(3, 3) rotation of a rotation vector (3,) in radians."""
    rv = np.asarray(rv, float)
    angle = float(np.linalg.norm(rv))
    if angle < 1e-12:
        return np.eye(3)
    k = rv / angle
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * Kx + (1 - np.cos(angle)) * Kx @ Kx


def mat_to_rotvec(R: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) of a rotation matrix (3, 3)."""
    import mujoco

    quat, vel = np.zeros(4), np.zeros(3)
    mujoco.mju_mat2Quat(quat, np.asarray(R, float).ravel())
    mujoco.mju_quat2Vel(vel, quat, 1.0)
    return vel


def pose_vector(pos, R: np.ndarray) -> np.ndarray:
    """The hand's q (6,) from a TCP position (3,) and rotation (3, 3)."""
    return np.concatenate([np.asarray(pos, float), mat_to_rotvec(R)])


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
        import mujoco

        R = np.zeros(9)
        mujoco.mju_quat2Mat(R, data.mocap_quat[self.mocap_id])
        R = R.reshape(3, 3)
        return pose_vector(data.mocap_pos[self.mocap_id] + R @ self._tcp_in_mocap, R)

    def _set_pose(self, data, q: np.ndarray) -> None:
        import mujoco

        q = np.clip(np.asarray(q, float), self.q_min, self.q_max)
        R = rotvec_to_mat(q[3:])
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, R.ravel())
        data.mocap_pos[self.mocap_id] = q[:3] - R @ self._tcp_in_mocap
        data.mocap_quat[self.mocap_id] = quat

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
        quat0 = np.zeros(4)
        mujoco.mju_mat2Quat(quat0, R0.ravel())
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
            quat = [float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2))]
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


@dataclass(frozen=True)
class HumanMotion:
    """How irregular the hand moves (all per segment unless noted).

    speed_factor: range of the duration multiplier.  skew: range of the time-warp exponent of the
    minimum-jerk profile (1 = symmetric).  bow_frac: path bow amplitude as a fraction of the segment
    length.  undershoot_m: the main movement stops this far short (range), then a short corrective move
    finishes it.  correction_s: duration of that corrective move.  pause_s / pause_prob: pauses between
    segments.  tremor_m: std of the smoothed position tremor, tremor_smooth_frames its smoothing.
    """

    speed_factor: tuple[float, float] = (0.75, 1.5)
    skew: tuple[float, float] = (0.7, 1.4)
    bow_frac: tuple[float, float] = (0.0, 0.12)
    undershoot_m: tuple[float, float] = (0.004, 0.02)
    correction_s: tuple[float, float] = (0.2, 0.5)
    pause_s: tuple[float, float] = (0.1, 0.6)
    pause_prob: float = 0.4
    tremor_m: float = 0.0015
    tremor_smooth_frames: int = 4
    min_segment_m: float = 0.01


@dataclass(frozen=True)
class PoseWaypoint:
    """A TCP pose target: position (3,) m, rotation (3, 3), held gripper opening, duration (s), label."""

    pos: tuple[float, float, float]
    R: np.ndarray
    opening: float
    duration_s: float
    label: str


class HandEnv(SimEnv):
    """A :class:`SimEnv` driven by the hand stand-in: mocap poses instead of joint angles.

    ``exact=True`` turns the human-like irregularities off (the scripted targets are followed smoothly).
    """

    def __init__(
        self,
        task,
        seed: int,
        config=None,
        camera=None,
        robot: HandBuilder | None = None,
        render: bool = True,
        record: bool = True,
        motion: HumanMotion | None = None,
        exact: bool = False,
    ) -> None:
        self.motion = motion or HumanMotion()
        self.exact = exact
        self.motion_rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x4A4D]))
        super().__init__(task, seed, config, camera, robot or HandBuilder(), render, record)

    # ---------------------------------------------------------------- kinematics (trivial for mocap)

    def ik(self, pos, yaw: float, q_init=None) -> np.ndarray:
        return pose_vector(pos, tcp_down_rotation(yaw))

    def _fk(self, q: np.ndarray) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = rotvec_to_mat(q[3:])
        T[:3, 3] = q[:3]
        return T

    def current_q(self) -> np.ndarray:
        return self.robot.q(self.data)

    # ---------------------------------------------------------------- planning with human-like motion

    def plan(
        self, waypoints: list[Waypoint], q_start=None, start_pos=None, start_yaw=None
    ) -> JointTrajectory:
        """Human-like hand path through ``waypoints`` (TCP pointing down with each waypoint's yaw)."""
        q0 = self.current_q() if q_start is None else np.asarray(q_start, float)
        R0 = rotvec_to_mat(q0[3:])
        pos = q0[:3] if start_pos is None else np.asarray(start_pos, float)
        if start_yaw is not None:
            R0 = tcp_down_rotation(float(start_yaw))
        poses = [
            PoseWaypoint(tuple(w.pos), tcp_down_rotation(w.yaw), w.opening, w.duration_s, w.label)
            for w in waypoints
        ]
        return self.plan_poses(poses, start=(pos, R0))

    def plan_poses(self, waypoints: list[PoseWaypoint], start=None) -> JointTrajectory:
        """Per-frame mocap poses through full-pose ``waypoints`` (used by tilting families too)."""
        fps = self.config.physics.fps
        m, rng = self.motion, self.motion_rng
        if start is None:
            q0 = self.current_q()
            pos, R = q0[:3], rotvec_to_mat(q0[3:])
        else:
            pos, R = np.asarray(start[0], float), np.asarray(start[1], float)
        rows_q, rows_open, events = [], [], []
        for wp in waypoints:
            target, R_target = np.asarray(wp.pos, float), np.asarray(wp.R, float)
            start_row = len(rows_q)
            dist = float(np.linalg.norm(target - pos))
            if self.exact or dist < m.min_segment_m:
                self._segment(
                    rows_q, rows_open, pos, R, target, R_target, wp.duration_s, wp.opening, 1.0, 0.0
                )
            else:
                if rng.uniform() < m.pause_prob:
                    steps = max(1, round(rng.uniform(*m.pause_s) * fps))
                    rows_q += [pose_vector(pos, R)] * steps
                    rows_open += [rows_open[-1] if rows_open else wp.opening] * steps
                duration = wp.duration_s * rng.uniform(*m.speed_factor)
                short = min(rng.uniform(*m.undershoot_m), 0.4 * dist)
                direction = (target - pos) / dist
                wobble = rng.normal(size=3)
                wobble -= wobble.dot(direction) * direction
                via = target - short * direction + 0.5 * short * wobble / max(np.linalg.norm(wobble), 1e-9)
                bow = rng.uniform(*m.bow_frac) * dist
                skew = rng.uniform(*m.skew)
                self._segment(rows_q, rows_open, pos, R, via, R_target, duration, wp.opening, skew, bow, rng)
                self._segment(
                    rows_q,
                    rows_open,
                    via,
                    R_target,
                    target,
                    R_target,
                    rng.uniform(*m.correction_s),
                    wp.opening,
                    1.0,
                    0.0,
                )
            events.append((wp.label, start_row, len(rows_q)))
            pos, R = target, R_target
        q = np.array(rows_q)
        if not self.exact and m.tremor_m > 0:
            q[:, :3] += self._tremor(len(q), events)
        return JointTrajectory(q, np.array(rows_open), tuple(events))

    def _segment(self, rows_q, rows_open, p0, R0, p1, R1, duration, opening, skew, bow, rng=None) -> None:
        fps = self.config.physics.fps
        steps = max(1, round(duration * fps))
        rv = mat_to_rotvec(R1 @ R0.T)
        d = p1 - p0
        side = np.cross(d, [0.0, 0.0, 1.0])
        if np.linalg.norm(side) < 1e-9 or rng is None:
            side = np.zeros(3)
        else:
            side = side / np.linalg.norm(side) * float(rng.choice([-1.0, 1.0]))
        lift = np.array([0.0, 0.0, 1.0]) if rng is not None and abs(d[2]) < 0.5 * np.linalg.norm(d) else 0.0
        for k in range(1, steps + 1):
            t = (k / steps) ** skew
            s = float(min_jerk(np.array(t)))
            arc = np.sin(np.pi * s)
            p = p0 + s * d + bow * arc * (0.7 * side + 0.3 * lift)
            rows_q.append(pose_vector(p, rotvec_to_mat(s * rv) @ R0))
            rows_open.append(opening)

    def _tremor(self, n: int, events) -> np.ndarray:
        """(n, 3) smoothed tremor, faded to zero at the end of every segment (so targets stay exact)."""
        m, rng = self.motion, self.motion_rng
        raw = rng.normal(0.0, m.tremor_m, (n + m.tremor_smooth_frames, 3))
        kernel = np.ones(m.tremor_smooth_frames) / m.tremor_smooth_frames
        smooth = np.stack([np.convolve(raw[:, a], kernel, "valid")[:n] for a in range(3)], axis=1)
        fade = np.ones(n)
        for _, s, e in events:
            span = e - s
            if span > 0:
                fade[s:e] = np.minimum(
                    fade[s:e], np.clip((e - 1 - np.arange(s, e)) / max(3, span // 3), 0, 1)
                )
        return smooth * fade[:, None]

    # ---------------------------------------------------------------- stepping

    def execute(self, trajectory: JointTrajectory) -> None:
        """Run mocap-pose rows (S, 6) one per frame, recording each frame (like :meth:`SimEnv.execute`)."""
        import mujoco

        if trajectory.q.shape[1] != len(HAND_POSE_NAMES):
            raise InputError(
                f"hand trajectory: expected {len(HAND_POSE_NAMES)} pose values, got {trajectory.q.shape[1]}"
            )
        n_sub = self.config.physics.substeps
        start_frame = self.recording.num_frames
        for label, s, e in trajectory.events:
            self.recording.events.append((label, start_frame + s, start_frame + e))
        for row in range(trajectory.num_steps):
            if self.frame + 1 >= self.config.physics.max_frames:
                break
            q_prev = self.current_q()
            q_next = np.clip(trajectory.q[row], self.robot.q_min, self.robot.q_max)
            R_prev, R_next = rotvec_to_mat(q_prev[3:]), rotvec_to_mat(q_next[3:])
            rv = mat_to_rotvec(R_next @ R_prev.T)
            opening = float(trajectory.opening[row])
            self._update_grasp(opening)
            self.opening = opening
            for k in range(n_sub):
                a = (k + 1) / n_sub
                q = pose_vector(q_prev[:3] + a * (q_next[:3] - q_prev[:3]), rotvec_to_mat(a * rv) @ R_prev)
                self.robot.command(self.data, q, opening)
                mujoco.mj_step(self.model, self.data)
            self.frame += 1
            self.camera.apply(self.model, self.data, self.frame)
            mujoco.mj_forward(self.model, self.data)
            if self.record:
                self._record_frame()

    def hold(self, seconds: float, label: str = "settle") -> None:
        steps = max(1, round(seconds * self.config.physics.fps))
        self.execute(JointTrajectory.hold(self.current_q(), self.opening, steps, label))
