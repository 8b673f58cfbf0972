"""The one inverse-kinematics solver: mink, for trace execution and for the simulator's scripted experts.

:class:`MinkIK` solves, waypoint after waypoint, a QP over joint velocities (mink's differential IK):
a frame task on the TCP site (position + optionally orientation), a posture task towards the previous
waypoint's solution (smoothness: consecutive solutions stay close and on one branch), joint limits as
hard inequality constraints, and every degree of freedom that is not an arm joint (fingers, objects'
free joints) frozen by equality constraints. A waypoint whose final error exceeds the tolerance is
**reported** (``IKPath.reachable``), never silently clipped.

Targets are ``T_base_tcp`` (robot base frame); the base's world pose is read from the model. The model
is usually the robot alone (:func:`tracegen.robots.robot_model`); any compiled model that contains the
robot works too (the extra degrees of freedom are frozen).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from tracegen import geometry
from tracegen.errors import BackendUnavailableError, ConfigError, InputError


def _mink():
    try:
        import mink
    except ImportError:  # pragma: no cover - depends on the install
        raise BackendUnavailableError(
            "inverse kinematics needs mink and mujoco: pip install 'tracegen[sim]'"
        ) from None
    return mink


@dataclass(frozen=True)
class IKConfig:
    """Differential IK with mink (QP over joint velocities, joint limits as constraints).

    solver: qpsolvers backend.  step_dt_s: mink integration step per iteration.
    position_cost / orientation_cost: frame-task weights (orientation_cost 0 = free orientation).
    posture_cost: pull towards the posture target (execution: the previous waypoint's solution, for
        smoothness across waypoints; the scripted experts: the robot's home pose).
    lm_damping: Levenberg-Marquardt damping of the frame task (keeps singular poses stable).
    damping: Tikhonov damping of every joint step in the QP (damped least squares; larger values keep
        the arm still near singular or unreachable targets).
    max_iters / converge_m / converge_rad: iterations per waypoint and the early-stop tolerance.
    reach_tolerance_m / reach_tolerance_rad: a waypoint whose final error exceeds these is reported
        unreachable (never silently clipped).
    on_unreachable: what the trajectory does at unreachable samples: ``hold`` the last reachable joint
        angles, or ``best-effort`` (the closest the solver got, within joint limits). Both are reported.
    """

    solver: str = "daqp"
    step_dt_s: float = 0.05
    position_cost: float = 1.0
    orientation_cost: float = 0.3
    posture_cost: float = 1e-3
    lm_damping: float = 1e-4
    damping: float = 1e-12
    max_iters: int = 60
    converge_m: float = 2e-4
    converge_rad: float = 2e-3
    reach_tolerance_m: float = 0.005
    reach_tolerance_rad: float = 0.05
    on_unreachable: Literal["hold", "best-effort"] = "hold"

    def __post_init__(self) -> None:
        if self.max_iters < 1 or self.step_dt_s <= 0:
            raise ConfigError("ik: max_iters must be >= 1 and step_dt_s > 0")
        if self.reach_tolerance_m <= 0 or self.reach_tolerance_rad <= 0:
            raise ConfigError("ik: reach tolerances must be > 0")
        if self.damping < 0:
            raise ConfigError(f"ik.damping: expected >= 0, got {self.damping}")


EXPERT_IK = IKConfig(
    orientation_cost=0.5,
    damping=1e-3,
    max_iters=200,
    converge_m=1e-4,
    converge_rad=1e-3,
)
"""The scripted experts' settings (:meth:`MinkIK.solve` with the robot's home pose as posture): rotation
weight 0.5 and step damping 1e-3 (as the damped least squares they replaced), 200 iterations to 0.1 mm /
1 mrad. Without the damping the FR3 swings to another branch on the pour family's partly unreachable
tilts (0/10 expert successes over seeds 0-9; 7/10 with it; the old solver had 9/10)."""


@dataclass(frozen=True)
class IKSolution:
    """One waypoint: joint angles (n,), reached errors, iterations used, and whether it is in tolerance."""

    q: np.ndarray
    position_error_m: float
    rotation_error_rad: float
    iterations: int
    reachable: bool


@dataclass(frozen=True)
class IKPath:
    """A solved path: q (T, n), per-waypoint errors (T,), ``reachable`` (T,) bool, solve times (T,) s."""

    q: np.ndarray
    position_error_m: np.ndarray
    rotation_error_rad: np.ndarray
    reachable: np.ndarray
    iterations: np.ndarray
    solve_time_s: np.ndarray

    @property
    def unreachable(self) -> np.ndarray:
        """Indices of waypoints outside tolerance."""
        return np.flatnonzero(~self.reachable)

    @property
    def all_reachable(self) -> bool:
        return bool(self.reachable.all())


class MinkIK:
    """Differential IK of one arm inside any compiled ``MjModel`` (see the module docstring).

    model: the compiled model (usually the robot alone, :meth:`from_robot_model`).
    arm_joints: hinge joint names, base to tip.  tcp_site: the tool-centre-point site.
    base_body: the body whose frame is the robot base.  description: the robot's ``RobotSpec`` if known.
    """

    def __init__(
        self,
        model: Any,
        arm_joints: tuple[str, ...],
        tcp_site: str,
        base_body: str,
        config: IKConfig | None = None,
        description: Any = None,
    ) -> None:
        import mujoco

        mink = _mink()
        self.config = cfg = config or IKConfig()
        self.model = model
        self.arm_joints = tuple(arm_joints)
        self.tcp_site = tcp_site
        self.description = description
        ids = []
        for name in self.arm_joints:
            j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
            if j < 0:
                raise InputError(f"IK model: no joint named {name!r}")
            ids.append(j)
        if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, tcp_site) < 0:
            raise InputError(f"IK model: no site named {tcp_site!r}")
        base = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, base_body)
        if base < 0:
            raise InputError(f"IK model: no body named {base_body!r}")
        self.qpos_adr = model.jnt_qposadr[ids]
        self.dof_adr = model.jnt_dofadr[ids]
        self.q_min = model.jnt_range[ids, 0].copy()
        self.q_max = model.jnt_range[ids, 1].copy()
        self.configuration = mink.Configuration(model)
        data = mujoco.MjData(model)
        mujoco.mj_kinematics(model, data)
        self.T_world_base = np.eye(4)
        self.T_world_base[:3, :3] = data.xmat[base].reshape(3, 3)
        self.T_world_base[:3, 3] = data.xpos[base]
        self.q_full = data.qpos.copy()
        self.frame_task = mink.FrameTask(
            tcp_site,
            "site",
            position_cost=cfg.position_cost,
            orientation_cost=cfg.orientation_cost,
            lm_damping=cfg.lm_damping,
        )
        self.posture_task = mink.PostureTask(model, cost=cfg.posture_cost)
        self.limits = [mink.ConfigurationLimit(model)]
        frozen = sorted(set(range(model.nv)) - set(self.dof_adr.tolist()))
        self.constraints = [mink.DofFreezingTask(model, dof_indices=frozen)] if frozen else []

    @classmethod
    def from_robot(cls, model: Any, robot_spec: Any, config: IKConfig | None = None) -> MinkIK:
        """IK for a ``tracegen.robots.RobotSpec`` (names of joints, TCP site, base) inside ``model``."""
        return cls(
            model, tuple(robot_spec.arm_joints), robot_spec.tcp_site, robot_spec.base_body, config, robot_spec
        )

    @classmethod
    def from_robot_model(cls, robot: Any, config: IKConfig | None = None) -> MinkIK:
        """IK on a :class:`tracegen.robots.RobotModel` (a robot alone, base at the origin)."""
        return cls.from_robot(robot.model, robot.spec, config)

    @classmethod
    def fr3(cls, config: IKConfig | None = None) -> MinkIK:
        """IK on the built-in FR3 alone (base at the origin)."""
        from tracegen.robots.model import robot_model

        return cls.from_robot_model(robot_model("fr3"), config)

    @property
    def num_joints(self) -> int:
        return len(self.arm_joints)

    def _full(self, q: np.ndarray) -> np.ndarray:
        full = self.q_full.copy()
        full[self.qpos_adr] = q
        return full

    def fk(self, q: np.ndarray) -> np.ndarray:
        """(4, 4) ``T_base_tcp`` for arm angles ``q`` (n,)."""
        self.configuration.update(self._full(np.asarray(q, dtype=np.float64)))
        T_world_tcp = self.configuration.get_transform_frame_to_world(self.tcp_site, "site").as_matrix()
        return geometry.invert_transform(self.T_world_base) @ T_world_tcp

    def _check_q(self, q: np.ndarray) -> np.ndarray:
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (self.num_joints,) or not np.isfinite(q).all():
            raise InputError(f"IK: expected {self.num_joints} finite joint angles, got shape {q.shape}")
        return np.clip(q, self.q_min, self.q_max)

    def solve(
        self, T_base_tcp: np.ndarray, q_init: np.ndarray, q_posture: np.ndarray | None = None
    ) -> IKSolution:
        """Joint angles reaching ``T_base_tcp`` from ``q_init`` (joint limits always respected)."""
        mink = _mink()
        cfg = self.config
        T = np.asarray(T_base_tcp, dtype=np.float64)
        geometry.check_transform(T, name="IK target T_base_tcp")
        q0 = self._check_q(q_init)
        self.frame_task.set_target(mink.SE3.from_matrix(self.T_world_base @ T))
        self.posture_task.set_target(self._full(q0 if q_posture is None else self._check_q(q_posture)))
        self.configuration.update(self._full(q0))
        tasks = [self.frame_task, self.posture_task]
        iterations = 0
        for iterations in range(1, cfg.max_iters + 1):  # noqa: B007 - the count is reported
            velocity = mink.solve_ik(
                self.configuration,
                tasks,
                cfg.step_dt_s,
                cfg.solver,
                damping=cfg.damping,
                limits=self.limits,
                constraints=self.constraints,
            )
            self.configuration.integrate_inplace(velocity, cfg.step_dt_s)
            pos_err, rot_err = self._errors(T)
            if pos_err < cfg.converge_m and (cfg.orientation_cost == 0 or rot_err < cfg.converge_rad):
                break
        q = np.clip(self.configuration.q[self.qpos_adr].copy(), self.q_min, self.q_max)
        pos_err, rot_err = self._errors(T)
        reachable = pos_err <= cfg.reach_tolerance_m and (
            cfg.orientation_cost == 0 or rot_err <= cfg.reach_tolerance_rad
        )
        return IKSolution(q, pos_err, rot_err, iterations, bool(reachable))

    def _errors(self, T_base_target: np.ndarray) -> tuple[float, float]:
        T_world_tcp = self.configuration.get_transform_frame_to_world(self.tcp_site, "site").as_matrix()
        T = geometry.invert_transform(self.T_world_base) @ T_world_tcp
        pos = float(np.linalg.norm(T[:3, 3] - T_base_target[:3, 3]))
        rot = float(geometry.rotation_angle(T[:3, :3].T @ T_base_target[:3, :3]))
        return pos, rot

    def solve_path(self, targets: np.ndarray, q_init: np.ndarray) -> IKPath:
        """Solve consecutive targets (T, 4, 4), each warm-started and posture-regularised by the previous."""
        targets = np.asarray(targets, dtype=np.float64)
        if targets.ndim != 3 or targets.shape[1:] != (4, 4) or len(targets) == 0:
            raise InputError(f"IK targets: expected shape (T, 4, 4) with T >= 1, got {targets.shape}")
        q = self._check_q(q_init)
        q_good = q
        rows, pos_e, rot_e, ok, iters, times = [], [], [], [], [], []
        for T in targets:
            start = time.perf_counter()
            sol = self.solve(T, q, q_posture=q)
            times.append(time.perf_counter() - start)
            rows.append(sol.q)
            pos_e.append(sol.position_error_m)
            rot_e.append(sol.rotation_error_rad)
            ok.append(sol.reachable)
            iters.append(sol.iterations)
            if sol.reachable:
                q_good = q = sol.q
            else:
                # An unreachable waypoint leaves the arm outstretched (near-singular); the next
                # waypoint warm-starts from the last reachable solution instead.
                q = q_good
        return IKPath(
            np.array(rows),
            np.array(pos_e),
            np.array(rot_e),
            np.array(ok, bool),
            np.array(iters),
            np.array(times),
        )
