"""The hand stand-in's environment: mocap poses instead of joint angles, with human-like, irregular motion.

:class:`HandEnv` (a :class:`~tracegen.sim.env.SimEnv` driving :class:`tracegen.robots.hand.HandBuilder`'s
hand) answers ``ik``/``plan``/``execute`` with mocap poses, so the simulation suite's tasks and experts
run unchanged, and the grasp assist welds objects to the mocap body.

Human-like motion (:class:`HumanMotion`): every segment gets a random speed factor, a skewed velocity
profile, a curved (bowed) path, an overshoot-free approach that stops short and then corrects, random
pauses between segments and a small smoothed tremor — the paper's "noisy human demonstrations".
Targets of grasps and releases are still reached exactly, so the experts succeed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tracegen.errors import InputError
from tracegen.geometry import matrix_to_rotvec, rotvec_to_matrix, tcp_down_rotation
from tracegen.robots.hand import HAND_POSE_NAMES, HandBuilder, pose_vector
from tracegen.sim.env import SimEnv
from tracegen.sim.trajectory import JointTrajectory, Waypoint, min_jerk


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
        T[:3, :3] = rotvec_to_matrix(q[3:])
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
        R0 = rotvec_to_matrix(q0[3:])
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
            pos, R = q0[:3], rotvec_to_matrix(q0[3:])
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
        rv = matrix_to_rotvec(R1 @ R0.T)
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
            rows_q.append(pose_vector(p, rotvec_to_matrix(s * rv) @ R0))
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
            R_prev, R_next = rotvec_to_matrix(q_prev[3:]), rotvec_to_matrix(q_next[3:])
            rv = matrix_to_rotvec(R_next @ R_prev.T)
            opening = float(trajectory.opening[row])
            self._update_grasp(opening)
            self.opening = opening
            for k in range(n_sub):
                a = (k + 1) / n_sub
                q = pose_vector(q_prev[:3] + a * (q_next[:3] - q_prev[:3]), rotvec_to_matrix(a * rv) @ R_prev)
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
