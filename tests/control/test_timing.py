"""Time parameterisation: Cartesian speed/acceleration limits hold, rest to rest; joint-limit slow-down."""

import numpy as np
import pytest

from tracegen.control.config import TimingConfig
from tracegen.control.timing import (
    TimedPath,
    interpolate_poses,
    joint_time_scale,
    sample_times,
    time_parameterize,
)
from tracegen.errors import InputError
from tracegen.geometry import make_transform, rotvec_to_matrix


def _line(length: float, steps: int = 30, turn: float = 0.0) -> np.ndarray:
    return np.stack(
        [
            make_transform(
                rotvec_to_matrix(np.array([0, 0, turn * s / (steps - 1)])),
                np.array([length * s / (steps - 1), 0, 0]),
            )
            for s in range(steps)
        ]
    )


def _speeds(path: TimedPath, dt: float = 0.005):
    t = sample_times(path.duration_s, dt)
    p = interpolate_poses(path, t)[:, :3, 3]
    v = np.linalg.norm(np.diff(p, axis=0), axis=1) / np.diff(t)
    a = np.abs(np.diff(v)) / np.diff(t)[1:]
    return v, a


@pytest.mark.parametrize("length", [0.02, 0.5])  # triangular and trapezoidal profiles
def test_linear_speed_and_acceleration_limits_hold(length):
    cfg = TimingConfig(max_speed_m_s=0.2, max_accel_m_s2=0.5)
    path = time_parameterize(_line(length), cfg)
    v, a = _speeds(path)
    assert v.max() <= 0.2 * 1.01
    assert np.percentile(a, 99) <= 0.5 * 1.05
    assert v[0] < 0.02 and v[-1] < 0.02  # rest to rest
    # Not needlessly slow: the long path reaches full speed and takes ~ length/v + v/a.
    if length == 0.5:
        assert path.duration_s == pytest.approx(0.5 / 0.2 + 0.2 / 0.5, rel=1e-6)


def test_rotation_limit_governs_pure_rotations():
    cfg = TimingConfig(max_angular_speed_rad_s=0.5, max_angular_accel_rad_s2=1.0)
    path = time_parameterize(_line(0.0, turn=1.5), cfg)
    assert path.duration_s == pytest.approx(1.5 / 0.5 + 0.5 / 1.0, rel=1e-6)
    mid = interpolate_poses(path, np.array([path.duration_s / 2]))[0]
    np.testing.assert_allclose(mid[:3, :3], rotvec_to_matrix(np.array([0, 0, 0.75])), atol=1e-9)


def test_static_waypoints_take_no_time():
    path = time_parameterize(np.repeat(np.eye(4)[None], 5, axis=0))
    assert path.duration_s == 0.0 and len(path.times) == 5
    np.testing.assert_allclose(
        interpolate_poses(path, np.array([0.0, 1.0])), np.repeat(np.eye(4)[None], 2, 0)
    )


def test_joint_time_scale_restores_the_joint_limits():
    cfg = TimingConfig(joint_limit_fraction=1.0)
    times = np.linspace(0, 1.0, 21)
    q = np.zeros((21, 7))
    q[:, 0] = np.linspace(0, 5.24, 21)  # twice the 2.62 rad/s limit
    k, r_v, _ = joint_time_scale(times, q, cfg)
    assert r_v == pytest.approx(2.0, rel=1e-6) and k >= 2.0
    k2, r_v2, r_a2 = joint_time_scale(times * k, q, cfg)
    assert k2 == pytest.approx(1.0) and r_v2 <= 1.0 + 1e-9 and r_a2 <= 1.0 + 1e-9


def test_bad_poses_are_rejected():
    with pytest.raises(InputError, match="poses"):
        time_parameterize(np.full((3, 4, 4), np.nan))
