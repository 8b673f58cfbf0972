"""A simulated episode: scene + robot + task objects, stepping, grasp assist, recording, observations.

``SimEnv(task, seed, config)`` builds everything from the seed (layout, appearance, camera), so the
same seed always gives the same episode. :meth:`SimEnv.execute` runs a :class:`JointTrajectory` frame by
frame (``config.physics.substeps`` physics steps per frame) and records every frame's state (and images
when ``render=True``) for the episode writer and the ground truth.

Grasp assist: when the gripper is commanded closed and a graspable object's reference point lies
between the finger pads, a weld (rigid objects) or connect constraints (cloth vertices) attach it to the
hand; opening the gripper releases it. This replaces contact-friction grasping (slow and fragile) with a
deterministic one; contacts between the held object and the world stay fully physical.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from tracegen import geometry
from tracegen.errors import InputError
from tracegen.geometry import tcp_down_rotation
from tracegen.robots import RobotModel, robot_builder, robot_model
from tracegen.robots.base import RobotBuilder
from tracegen.robots.ik import EXPERT_IK, MinkIK
from tracegen.sim.camera import CameraRig, FixedCameraRig
from tracegen.sim.config import SimConfig
from tracegen.sim.render import Frame, SimRenderer
from tracegen.sim.scene import SceneAppearance, build_scene
from tracegen.sim.trajectory import JointTrajectory, Waypoint, min_jerk

GRASP_CLOSED_BELOW = 0.5
GRASP_BOX_HALF = np.array([0.035, 0.05, 0.04])  # TCP frame: pad width (x), opening (y), pad height (z)


@dataclass(frozen=True)
class GraspGroup:
    """Bodies the grasp assist may attach: ``weld`` (one rigid body each) or ``connect`` (cloth vertices)."""

    name: str
    bodies: tuple[str, ...]
    mode: str = "weld"


@dataclass(frozen=True)
class Observation:
    """What a policy sees: rgb (H, W, 3) uint8, depth (H, W) float32 m, K (3, 3), T_base_cam, T_world_cam.

    q: (n_arm,) joint angles; gripper_width (m); subtask: index of the current subtask (sorting has 4).
    opening: the gripper command in [0, 1] the robot is executing (1 open; its controller knows it).
    """

    rgb: np.ndarray
    depth: np.ndarray
    K: np.ndarray
    T_base_cam: np.ndarray
    T_world_cam: np.ndarray
    instruction: str
    instructions: tuple[str, str, str]
    q: np.ndarray
    gripper_width: float
    frame: int
    subtask: int
    opening: float = 1.0


@dataclass
class Recording:
    """Per-frame state (lists of arrays, stacked by :meth:`arrays`) and optional rendered frames."""

    qpos: list[np.ndarray] = field(default_factory=list)
    body_xpos: list[np.ndarray] = field(default_factory=list)
    body_xquat: list[np.ndarray] = field(default_factory=list)
    flexvert_xpos: list[np.ndarray] = field(default_factory=list)
    ctrl: list[np.ndarray] = field(default_factory=list)
    opening: list[float] = field(default_factory=list)
    attached: list[np.ndarray] = field(default_factory=list)
    T_world_cam: list[np.ndarray] = field(default_factory=list)
    K: list[np.ndarray] = field(default_factory=list)
    frames: list[Frame] = field(default_factory=list)
    events: list[tuple[str, int, int]] = field(default_factory=list)

    @property
    def num_frames(self) -> int:
        return len(self.qpos)


class SimEnv:
    """One seeded episode of ``task`` (a :class:`tracegen.sim.tasks.base.Task`)."""

    def __init__(
        self,
        task,
        seed: int,
        config: SimConfig | None = None,
        camera: CameraRig | None = None,
        robot: RobotBuilder | None = None,
        render: bool = True,
        record: bool = True,
    ) -> None:
        import mujoco

        self.config = config or SimConfig()
        self.task = task
        self.seed = int(seed)
        rng = task_rng(task.name, self.seed)
        self.rng = rng
        self.layout = task.sample_layout(rng)
        self.appearance = SceneAppearance.sample(self.config, rng)
        self.camera = camera or FixedCameraRig(self.config.camera)
        self.camera.sample(rng)
        builder = robot or robot_builder(self.config.robot, self.config.robot_path)
        self.robot_builder = builder
        self.spec, self.robot_spec = build_scene(self.config, self.appearance, builder, self.camera)
        self.grasp_groups: list[GraspGroup] = list(task.build(self.spec, self.layout))
        self._add_grasp_equalities()
        self.model = self.spec.compile()
        self.data = mujoco.MjData(self.model)
        self.robot = self.robot_spec.bind(self.model)
        self._scratch = mujoco.MjData(self.model)
        self._robot_alone: RobotModel | None = None
        self._expert_ik: tuple[MinkIK, np.ndarray] | None = None
        self._eq_ids = self._grasp_equality_ids()
        self.instructions: tuple[str, str, str] = task.instructions(self.layout, rng)
        self.subtask = 0
        self.frame = 0
        self.opening = 1.0
        self.recording = Recording()
        self.record = record
        self.renderer = SimRenderer(self.model, self.config.render) if render else None
        self._rendered_obs: Frame | None = None
        mujoco.mj_resetData(self.model, self.data)
        self.robot.set_q(self.data, self.robot.home_q, 1.0)
        self.camera.apply(self.model, self.data, 0)
        mujoco.mj_forward(self.model, self.data)
        task.reset(self)
        mujoco.mj_forward(self.model, self.data)
        self._settle(task.settle_s)
        if self.record:
            self._record_frame()

    # ------------------------------------------------------------------ building

    def _add_grasp_equalities(self) -> None:
        import mujoco

        hand = self.robot_spec.hand_body
        for group in self.grasp_groups:
            for body in group.bodies:
                eq = self.spec.add_equality(name=f"grasp/{body}", objtype=mujoco.mjtObj.mjOBJ_BODY)
                if group.mode == "weld":
                    eq.type = mujoco.mjtEq.mjEQ_WELD
                    eq.name1, eq.name2 = hand, body
                elif group.mode == "connect":
                    eq.type = mujoco.mjtEq.mjEQ_CONNECT
                    eq.name1, eq.name2 = body, hand
                else:
                    raise InputError(f"grasp group {group.name}: unknown mode {group.mode!r}")
                eq.active = False
                eq.solref = [0.01, 1.0]

    def _grasp_equality_ids(self) -> dict[str, tuple[int, int, str]]:
        import mujoco

        ids = {}
        for group in self.grasp_groups:
            for body in group.bodies:
                eq = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_EQUALITY, f"grasp/{body}")
                ids[body] = (eq, self.body_id(body), group.mode)
        return ids

    # ------------------------------------------------------------------ state access

    def body_id(self, name: str) -> int:
        import mujoco

        idx = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, name)
        if idx < 0:
            raise InputError(f"scene has no body named {name!r}")
        return idx

    def body_pos(self, name: str) -> np.ndarray:
        return self.data.xpos[self.body_id(name)].copy()

    def body_pose(self, name: str) -> np.ndarray:
        """(4, 4) ``T_world_body``."""
        b = self.body_id(name)
        T = np.eye(4)
        T[:3, :3] = self.data.xmat[b].reshape(3, 3)
        T[:3, 3] = self.data.xpos[b]
        return T

    def set_free_body(self, name: str, pos: np.ndarray, quat: np.ndarray | None = None) -> None:
        """Teleport a free-joint body (world pos, wxyz quat) and zero its velocity."""
        b = self.body_id(name)
        jnt = self.model.body_jntadr[b]
        if jnt < 0 or self.model.jnt_type[jnt] != 0:
            raise InputError(f"body {name!r} has no free joint")
        adr, dof = self.model.jnt_qposadr[jnt], self.model.jnt_dofadr[jnt]
        self.data.qpos[adr : adr + 3] = pos
        self.data.qpos[adr + 3 : adr + 7] = [1.0, 0.0, 0.0, 0.0] if quat is None else quat
        self.data.qvel[dof : dof + 6] = 0.0

    def tcp_pose(self) -> np.ndarray:
        return self.robot.tcp_pose(self.data)

    @property
    def grasp_bodies(self) -> list[str]:
        """Bodies the grasp assist can hold, in the column order of ``Recording.attached``."""
        return list(self._eq_ids)

    def attached(self) -> list[str]:
        """Names of bodies the grasp assist currently holds."""
        return [b for b, (eq, _, _) in self._eq_ids.items() if self.data.eq_active[eq]]

    def is_attached(self, body: str) -> bool:
        eq = self._eq_ids[body][0]
        return bool(self.data.eq_active[eq])

    # ------------------------------------------------------------------ grasp assist

    def attach(self, body: str) -> None:
        """Attach ``body`` to the hand at their current relative pose."""
        import mujoco

        eq, b, mode = self._eq_ids[body]
        hand = self.robot.hand_body
        R_h = self.data.xmat[hand].reshape(3, 3)
        rel = R_h.T @ (self.data.xpos[b] - self.data.xpos[hand])
        data = self.model.eq_data[eq]
        data[:] = 0.0
        if mode == "weld":
            q_inv, q_rel = np.zeros(4), np.zeros(4)
            mujoco.mju_negQuat(q_inv, self.data.xquat[hand])
            mujoco.mju_mulQuat(q_rel, q_inv, self.data.xquat[b])
            data[3:6] = rel
            data[6:10] = q_rel
            data[10] = 1.0
        else:
            data[3:6] = rel
        self.data.eq_active[eq] = 1

    def release_all(self) -> None:
        for eq, _, _ in self._eq_ids.values():
            self.data.eq_active[eq] = 0

    def _in_grasp(self, body: int) -> bool:
        T = self.tcp_pose()
        local = T[:3, :3].T @ (self.data.xpos[body] - T[:3, 3])
        return bool((np.abs(local) <= GRASP_BOX_HALF).all())

    def _update_grasp(self, opening: float) -> None:
        if opening >= GRASP_CLOSED_BELOW:
            self.release_all()
            return
        if self.opening < GRASP_CLOSED_BELOW:
            return  # already closed: keep what we hold, grab nothing new
        for body, (eq, b, _) in self._eq_ids.items():
            if not self.data.eq_active[eq] and self._in_grasp(b):
                self.attach(body)

    # ------------------------------------------------------------------ stepping

    def _settle(self, seconds: float) -> None:
        import mujoco

        for _ in range(round(seconds / self.model.opt.timestep)):
            mujoco.mj_step(self.model, self.data)

    def execute(self, trajectory: JointTrajectory) -> None:
        """Run ``trajectory`` one row per frame, recording each frame."""
        import mujoco

        if trajectory.q.shape[1] != self.robot.spec.n_arm:
            raise InputError(
                f"trajectory: expected {self.robot.spec.n_arm} arm joints, got {trajectory.q.shape[1]}"
            )
        n_sub = self.config.physics.substeps
        # Row r of the trajectory produces frame self.frame + r + 1; an event [s, e) of rows covers the frames
        # from the state it starts in to the last one before it completes: [frame + s, frame + e).
        start_frame = self.frame
        for label, s, e in trajectory.events:
            self.recording.events.append((label, start_frame + s, start_frame + e))
        for row in range(trajectory.num_steps):
            if self.frame + 1 >= self.config.physics.max_frames:
                break
            q_prev = self.data.ctrl[self.robot.arm_actuators].copy()
            q_next = np.clip(trajectory.q[row], self.robot.q_min, self.robot.q_max)
            opening = float(trajectory.opening[row])
            self._update_grasp(opening)
            self.opening = opening
            for k in range(n_sub):
                alpha = (k + 1) / n_sub
                self.robot.command(self.data, q_prev + alpha * (q_next - q_prev), opening)
                mujoco.mj_step(self.model, self.data)
            self.frame += 1
            self.camera.apply(self.model, self.data, self.frame)
            mujoco.mj_forward(self.model, self.data)
            if self.record:
                self._record_frame()

    def hold(self, seconds: float, label: str = "settle") -> None:
        """Keep the current targets for ``seconds`` (recorded)."""
        steps = max(1, round(seconds * self.config.physics.fps))
        q = self.data.ctrl[self.robot.arm_actuators].copy()
        self.execute(JointTrajectory.hold(q, self.opening, steps, label))

    def _record_frame(self) -> None:
        r = self.recording
        d = self.data
        r.qpos.append(d.qpos.copy())
        r.body_xpos.append(d.xpos.copy())
        r.body_xquat.append(d.xquat.copy())
        r.flexvert_xpos.append(d.flexvert_xpos.copy())
        r.ctrl.append(d.ctrl.copy())
        r.opening.append(self.opening)
        r.attached.append(np.array([d.eq_active[eq] for eq, _, _ in self._eq_ids.values()], bool))
        r.T_world_cam.append(self.camera.pose_at(self.frame))
        r.K.append(self.camera.intrinsics(self.config.render.width, self.config.render.height))
        if self.renderer is not None:
            r.frames.append(self.renderer.render(d))

    # ------------------------------------------------------------------ planning helpers for experts

    def plan(
        self, waypoints: list[Waypoint], q_start: np.ndarray | None = None, start_pos=None, start_yaw=None
    ) -> JointTrajectory:
        """Joint trajectory through Cartesian ``waypoints`` (min-jerk in position and yaw, IK per frame)."""
        fps = self.config.physics.fps
        q = self.data.ctrl[self.robot.arm_actuators].copy() if q_start is None else np.asarray(q_start, float)
        T0 = self._fk(q)
        pos = T0[:3, 3].copy() if start_pos is None else np.asarray(start_pos, float)
        yaw = geometry.yaw_angle(T0) if start_yaw is None else float(start_yaw)
        rows_q, rows_open, events = [], [], []
        for wp in waypoints:
            steps = max(1, round(wp.duration_s * fps))
            target = np.asarray(wp.pos, float)
            dyaw = (wp.yaw - yaw + np.pi) % (2 * np.pi) - np.pi
            start = len(rows_q)
            for k in range(1, steps + 1):
                s = float(min_jerk(np.array(k / steps)))
                p = pos + s * (target - pos)
                q, _ = self.solve_tcp(p, tcp_down_rotation(yaw + s * dyaw), q)
                rows_q.append(q)
                rows_open.append(wp.opening)
            events.append((wp.label, start, len(rows_q)))
            pos, yaw = target, yaw + dyaw
        return JointTrajectory(np.array(rows_q), np.array(rows_open), tuple(events))

    def _fk(self, q: np.ndarray) -> np.ndarray:
        import mujoco

        self._scratch.qpos[:] = self.data.qpos
        self._scratch.qpos[self.robot.arm_qpos] = q
        mujoco.mj_kinematics(self.model, self._scratch)
        T = np.eye(4)
        T[:3, :3] = self._scratch.site_xmat[self.robot.tcp_site].reshape(3, 3)
        T[:3, 3] = self._scratch.site_xpos[self.robot.tcp_site]
        return T

    def ik(self, pos: np.ndarray, yaw: float, q_init: np.ndarray | None = None) -> np.ndarray:
        """Arm angles putting the TCP at ``pos`` pointing down with ``yaw``."""
        q0 = self.robot.home_q if q_init is None else q_init
        q, err = self.solve_tcp(np.asarray(pos, float), tcp_down_rotation(yaw), q0)
        if err > 5e-3:
            raise InputError(f"IK: target {np.round(pos, 3).tolist()} is out of reach (error {err:.3f} m)")
        return q

    @property
    def robot_alone(self) -> RobotModel:
        """This episode's robot without the scene (its description and model, base at the origin)."""
        if self._robot_alone is None:
            self._robot_alone = robot_model(self.robot_builder)
        return self._robot_alone

    def solve_tcp(self, pos: np.ndarray, R: np.ndarray, q_init: np.ndarray) -> tuple[np.ndarray, float]:
        """The experts' IK (mink on the robot alone): arm angles putting the TCP at world ``pos`` (3,) m
        with world rotation ``R`` (3, 3), from ``q_init``, posture towards home. Returns (q, error in m)."""
        if self._expert_ik is None:
            T_base_world = geometry.invert_transform(self.robot.base_pose(self.data))
            self._expert_ik = (MinkIK.from_robot_model(self.robot_alone, EXPERT_IK), T_base_world)
        ik, T_base_world = self._expert_ik
        T = T_base_world @ geometry.make_transform(np.asarray(R, float), np.asarray(pos, float))
        solution = ik.solve(T, q_init, q_posture=self.robot.home_q)
        return solution.q, solution.position_error_m

    def teleport_arm(self, q: np.ndarray, opening: float) -> None:
        """Put the arm at ``q`` (used to start tasks with the object already in hand)."""
        import mujoco

        self.robot.set_q(self.data, q, opening)
        self.opening = opening
        mujoco.mj_forward(self.model, self.data)

    # ------------------------------------------------------------------ observations

    def T_world_base(self) -> np.ndarray:
        return self.robot.base_pose(self.data)

    def observe(self) -> Observation:
        """The current observation (renders if the last recorded frame is not the current one)."""
        if self.renderer is None:
            raise InputError("SimEnv(render=False) cannot produce image observations")
        frames = self.recording.frames
        if self.record and frames and len(frames) == self.frame + 1:
            view = frames[-1]
        else:
            view = self.renderer.render(self.data, labels=False)
        T_world_cam = self.camera.pose_at(self.frame)
        T_base_cam = geometry.invert_transform(self.T_world_base()) @ T_world_cam
        sub_instr = self.task.subtask_instructions(self.layout, self.subtask, self.instructions)
        return Observation(
            rgb=view.rgb,
            depth=view.depth,
            K=self.camera.intrinsics(self.config.render.width, self.config.render.height),
            T_base_cam=T_base_cam,
            T_world_cam=T_world_cam,
            instruction=sub_instr[0],
            instructions=sub_instr,
            q=self.robot.q(self.data),
            gripper_width=self.robot.gripper_width(self.data),
            frame=self.frame,
            subtask=self.subtask,
            opening=self.opening,
        )

    def close(self) -> None:
        if self.renderer is not None:
            self.renderer.close()
            self.renderer = None

    def __enter__(self) -> SimEnv:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def task_rng(task_name: str, seed: int) -> np.random.Generator:
    """The generator an episode of ``task_name`` with ``seed`` draws its layout and appearance from.

    Process-independent, so a layout can be reproduced without building a scene.
    """
    return np.random.default_rng(np.random.SeedSequence([int(seed), _stable_hash(task_name)]))


def _stable_hash(text: str) -> int:
    """A process-independent hash of a task name (Python's hash() is salted per process)."""
    value = 0
    for ch in text.encode():
        value = (value * 131 + ch) % (2**31 - 1)
    return value
