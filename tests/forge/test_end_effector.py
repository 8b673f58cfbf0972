"""The end-effector's track: projected into the query camera on the trace's retargeted time axis."""

from __future__ import annotations

import numpy as np

from tracegen.forge.end_effector import end_effector_track


def _camera():
    """A camera 1 m above the world origin looking straight down (OpenCV axes: x right, y down, z forward)."""
    T_world_cam = np.eye(4)
    T_world_cam[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T_world_cam[2, 3] = 1.0
    K = np.array([[100.0, 0.0, 63.5], [0.0, 100.0, 47.5], [0.0, 0.0, 1.0]])
    return T_world_cam, K


def test_track_is_the_pinhole_projection_at_each_retargeted_time():
    T_world_cam, K = _camera()
    # The end-effector moves 0.2 m along world x at table height 0.5 m, one frame per 0.05 m.
    ee = np.stack([np.linspace(0.0, 0.2, 5), np.zeros(5), np.full(5, 0.5)], axis=1)
    track = end_effector_track(ee, T_world_cam, K, (128, 96), np.array([0.0, 1.5, 4.0, 4.0]))
    # By hand: depth 0.5 m; world x -> camera x; u = fx * x / z + cx.
    x = np.array([0.0, 0.075, 0.2, 0.2])
    np.testing.assert_allclose(track[:, 0], (100.0 * x / 0.5 + 63.5) / 128, atol=1e-6)
    np.testing.assert_allclose(track[:, 1], 47.5 / 96, atol=1e-6)
    np.testing.assert_allclose(track[:, 2], 0.5, atol=1e-6)


def test_an_end_effector_behind_the_camera_gives_no_track():
    T_world_cam, K = _camera()
    ee = np.array([[0.0, 0.0, 0.5], [0.0, 0.0, 1.5]])  # the second frame is above the camera
    assert end_effector_track(ee, T_world_cam, K, (128, 96), np.array([0.0, 1.0])) is None
