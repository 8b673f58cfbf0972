"""Damped least-squares inverse kinematics on a MuJoCo site, used by the scripted experts.

(The trace-execution policy uses mink on the same model; this small solver keeps the experts free of
extra dependencies and deterministic.) Targets are a site position and, optionally, a rotation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tracegen.errors import InputError


@dataclass(frozen=True)
class IKConfig:
    """DLS settings: iterations, damping, step clamp (rad), tolerances (m, rad), rotation weight."""

    max_iters: int = 200
    damping: float = 1e-3
    max_step_rad: float = 0.2
    pos_tol_m: float = 1e-4
    rot_tol_rad: float = 1e-3
    rot_weight: float = 0.5
    posture_gain: float = 0.02


def _rot_error(R_target: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Axis-angle (3,) of R_target R^T in the world frame."""
    import mujoco

    q_t, q = np.zeros(4), np.zeros(4)
    mujoco.mju_mat2Quat(q_t, R_target.ravel())
    mujoco.mju_mat2Quat(q, R.ravel())
    q_err = np.zeros(4)
    q_inv = np.zeros(4)
    mujoco.mju_negQuat(q_inv, q)
    mujoco.mju_mulQuat(q_err, q_t, q_inv)
    vel = np.zeros(3)
    mujoco.mju_quat2Vel(vel, q_err, 1.0)
    return vel


def solve_ik(
    model,
    data,
    robot,
    target_pos: np.ndarray,
    target_rot: np.ndarray | None,
    q_init: np.ndarray,
    config: IKConfig | None = None,
) -> tuple[np.ndarray, float]:
    """Arm angles (n_arm,) that put ``robot``'s TCP site at ``target_pos`` (world, m) / ``target_rot`` (3x3).

    ``data`` is a scratch ``MjData`` (its qpos is overwritten). Returns (q, position error in m).
    A nullspace term pulls towards ``robot.home_q`` so solutions stay in the usual elbow-up branch.
    """
    import mujoco

    cfg = config or IKConfig()
    target_pos = np.asarray(target_pos, float)
    if target_pos.shape != (3,) or not np.isfinite(target_pos).all():
        raise InputError(f"IK target position: expected 3 finite values, got {target_pos}")
    q = np.clip(np.asarray(q_init, float).copy(), robot.q_min, robot.q_max)
    jacp = np.zeros((3, model.nv))
    jacr = np.zeros((3, model.nv))
    err_pos = np.inf
    for _ in range(cfg.max_iters):
        data.qpos[robot.arm_qpos] = q
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        pos = data.site_xpos[robot.tcp_site]
        e_p = target_pos - pos
        err_pos = float(np.linalg.norm(e_p))
        mujoco.mj_jacSite(model, data, jacp, jacr, robot.tcp_site)
        J = jacp[:, robot.arm_dof]
        err = e_p
        if target_rot is not None:
            e_r = _rot_error(np.asarray(target_rot, float), data.site_xmat[robot.tcp_site].reshape(3, 3))
            if err_pos < cfg.pos_tol_m and np.linalg.norm(e_r) < cfg.rot_tol_rad:
                break
            J = np.vstack([J, cfg.rot_weight * jacr[:, robot.arm_dof]])
            err = np.concatenate([e_p, cfg.rot_weight * e_r])
        elif err_pos < cfg.pos_tol_m:
            break
        JJt = J @ J.T + cfg.damping * np.eye(J.shape[0])
        dq = J.T @ np.linalg.solve(JJt, err)
        null = np.eye(len(q)) - np.linalg.pinv(J) @ J
        dq += null @ (cfg.posture_gain * (robot.home_q - q))
        step = np.abs(dq).max()
        if step > cfg.max_step_rad:
            dq *= cfg.max_step_rad / step
        q = np.clip(q + dq, robot.q_min, robot.q_max)
    return q, err_pos
