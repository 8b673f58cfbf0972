"""Time parameterisation of end-effector paths and joint trajectories under velocity/acceleration limits.

A trace has no meaningful timing (speed retargeting makes its steps equidistant in arc length), so the
robot's timing is chosen here: a trapezoidal speed profile along the path, where one unit of the
path parameter is the time the slower of translation (``max_speed_m_s``) and rotation
(``max_angular_speed_rad_s``) needs at full speed; the acceleration limit along that parameter is the
tighter of the linear and angular ones. After IK, :func:`joint_time_scale` stretches time uniformly
until finite-difference joint velocities and accelerations respect the joint limits.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tracegen.control.config import TimingConfig
from tracegen.errors import InputError
from tracegen.geometry import matrix_to_rotvec, rotation_angle, rotvec_to_matrix


@dataclass(frozen=True)
class TimedPath:
    """Poses (T, 4, 4) ``T_base_tcp`` reached at increasing ``times`` (T,) seconds, ``times[0] = 0``.

    arc: (T,) path parameter of each pose (seconds at full speed); accel: the profile's acceleration in
    that parameter. Between poses the motion follows the trapezoidal profile continuously (no speed
    jumps at waypoints); :func:`interpolate_poses` evaluates it.
    """

    times: np.ndarray
    poses: np.ndarray
    arc: np.ndarray
    accel: float

    @property
    def duration_s(self) -> float:
        return float(self.times[-1])

    def arc_at(self, t: np.ndarray) -> np.ndarray:
        """Path parameter reached at times ``t`` (clamped to the motion)."""
        return _trapezoid_arc(
            np.clip(np.asarray(t, dtype=np.float64), 0.0, self.duration_s), float(self.arc[-1]), self.accel
        )


def _trapezoid_times(arc: np.ndarray, speed: float, accel: float) -> np.ndarray:
    """Time at which a rest-to-rest trapezoidal profile (speed, accel limits) reaches each arc value."""
    total = float(arc[-1])
    if total <= 0:
        return np.zeros_like(arc)
    s_acc = speed**2 / (2.0 * accel)
    if total < 2.0 * s_acc:  # triangular: never reaches full speed
        peak = np.sqrt(accel * total)
        s_acc = total / 2.0
    else:
        peak = speed
    t_acc = peak / accel
    t_cruise = (total - 2.0 * s_acc) / peak
    out = np.empty_like(arc)
    for i, s in enumerate(arc):
        if s <= s_acc:
            out[i] = np.sqrt(2.0 * s / accel)
        elif s <= total - s_acc:
            out[i] = t_acc + (s - s_acc) / peak
        else:
            remaining = max(total - s, 0.0)
            out[i] = 2.0 * t_acc + t_cruise - np.sqrt(2.0 * remaining / accel)
    return out


def _trapezoid_arc(t: np.ndarray, total: float, accel: float, speed: float = 1.0) -> np.ndarray:
    """Inverse of :func:`_trapezoid_times`: arc length reached at times ``t``."""
    if total <= 0:
        return np.zeros_like(t)
    s_acc = speed**2 / (2.0 * accel)
    if total < 2.0 * s_acc:
        peak = np.sqrt(accel * total)
        s_acc = total / 2.0
    else:
        peak = speed
    t_acc = peak / accel
    t_end = 2.0 * t_acc + (total - 2.0 * s_acc) / peak
    return np.where(
        t <= t_acc,
        0.5 * accel * t**2,
        np.where(
            t <= t_end - t_acc,
            s_acc + peak * (t - t_acc),
            total - 0.5 * accel * np.maximum(t_end - t, 0.0) ** 2,
        ),
    )


def time_parameterize(poses: np.ndarray, config: TimingConfig | None = None) -> TimedPath:
    """Times for the waypoints ``poses`` (S, 4, 4) of a rest-to-rest motion under the Cartesian limits.

    Waypoints that do not move (no translation, no rotation) get the same time as their predecessor,
    so ``times[i]`` always belongs to ``poses[i]``.
    """
    cfg = config or TimingConfig()
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4) or len(poses) == 0:
        raise InputError(f"poses: expected shape (S, 4, 4) with S >= 1, got {poses.shape}")
    if not np.isfinite(poses).all():
        raise InputError("poses: contain NaN or inf")
    dp = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    rel = np.einsum("sji,sjk->sik", poses[:-1, :3, :3], poses[1:, :3, :3])
    dtheta = rotation_angle(rel) if len(rel) else np.zeros(0)
    seg = np.maximum(dp / cfg.max_speed_m_s, dtheta / cfg.max_angular_speed_rad_s)
    seg = np.where(seg > 1e-9, seg, 0.0)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    accel = min(
        cfg.max_accel_m_s2 / cfg.max_speed_m_s, cfg.max_angular_accel_rad_s2 / cfg.max_angular_speed_rad_s
    )
    return TimedPath(_trapezoid_times(arc, 1.0, accel), poses, arc, accel)


def interpolate_poses(path: TimedPath, times: np.ndarray) -> np.ndarray:
    """Poses (T, 4, 4) at ``times`` (T,) along the profile: linear in position and geodesic in rotation
    per segment, with the path parameter from the trapezoidal profile; clamped at the ends."""
    times = np.asarray(times, dtype=np.float64)
    if len(path.times) == 1:
        return np.repeat(path.poses[:1], len(times), axis=0)
    s = path.arc_at(times)
    idx = np.clip(np.searchsorted(path.arc, s, side="right") - 1, 0, len(path.arc) - 2)
    a0, a1 = path.arc[idx], path.arc[idx + 1]
    frac = np.clip(np.where(a1 > a0, (s - a0) / np.where(a1 > a0, a1 - a0, 1.0), 0.0), 0.0, 1.0)
    out = np.empty((len(times), 4, 4))
    for k, (i, f) in enumerate(zip(idx, frac, strict=True)):
        a, b = path.poses[i], path.poses[i + 1]
        delta = matrix_to_rotvec(a[:3, :3].T @ b[:3, :3])
        out[k] = np.eye(4)
        out[k, :3, :3] = a[:3, :3] @ rotvec_to_matrix(f * delta)
        out[k, :3, 3] = (1 - f) * a[:3, 3] + f * b[:3, 3]
    return out


def sample_times(duration_s: float, dt: float) -> np.ndarray:
    """0, dt, 2 dt, ... and the end time itself (T,), so the last waypoint is always a sample."""
    if duration_s <= 0:
        return np.zeros(1)
    grid = np.arange(0.0, duration_s, dt)
    if duration_s - grid[-1] > 1e-9:
        grid = np.append(grid, duration_s)
    return grid


def joint_time_scale(
    times: np.ndarray, q: np.ndarray, config: TimingConfig | None = None
) -> tuple[float, float, float]:
    """Factor k >= 1 by which to stretch ``times`` so ``q`` (T, n) respects the joint limits.

    Returns (k, peak velocity ratio, peak acceleration ratio) before stretching (ratios are measured /
    allowed, so values above 1 are violations). Velocity scales as 1/k and acceleration as 1/k².
    """
    cfg = config or TimingConfig()
    times = np.asarray(times, dtype=np.float64)
    q = np.asarray(q, dtype=np.float64)
    if len(times) < 2:
        return 1.0, 0.0, 0.0
    n = q.shape[1]
    if len(cfg.joint_speed_limits) < n:
        raise InputError(f"timing.joint_speed_limits: {len(cfg.joint_speed_limits)} values for {n} joints")
    vlim = np.asarray(cfg.joint_speed_limits[:n]) * cfg.joint_limit_fraction
    alim = np.asarray(cfg.joint_accel_limits[:n]) * cfg.joint_limit_fraction
    dt = np.diff(times)
    vel = np.diff(q, axis=0) / dt[:, None]
    r_v = float((np.abs(vel) / vlim).max())
    if len(times) >= 3:
        mid = 0.5 * (dt[1:] + dt[:-1])
        acc = np.diff(vel, axis=0) / mid[:, None]
        r_a = float((np.abs(acc) / alim).max())
    else:
        r_a = 0.0
    return max(1.0, r_v, np.sqrt(r_a)), r_v, r_a
