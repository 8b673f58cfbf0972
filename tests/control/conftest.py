"""Synthetic scenes for control tests: a camera looking at a table, a moving 'gripper' blob."""

from __future__ import annotations

import numpy as np

from tracegen import geometry
from tracegen.geometry import rotvec_to_matrix
from tracegen.trace import Trace, TraceMeta, query_grid

WIDTH, HEIGHT = 96, 96


def camera_setup() -> tuple[np.ndarray, np.ndarray]:
    """K and T_base_cam of a camera 1 m above-front of the table looking down at 45 degrees."""
    K = geometry.intrinsics_from_fov(WIDTH, HEIGHT, np.deg2rad(55))
    from tracegen.sim.camera import look_at_pose

    T_base_cam = look_at_pose(np.array([1.2, 0.0, 0.7]), np.array([0.45, 0.0, 0.0]))
    return K, T_base_cam


def rigid_scene_trace(
    blob_center_base: np.ndarray,
    blob_radius_m: float,
    motion: list[np.ndarray],
    second_blob: tuple[np.ndarray, float, np.ndarray] | None = None,
) -> tuple[Trace, np.ndarray, np.ndarray]:
    """Grid points on the table plane (z=0), those within ``blob_radius_m`` (in base xy, after casting the
    ray) of ``blob_center_base`` lifted onto a sphere-ish bump and moved by the (4, 4) ``motion`` per step.

    Returns (trace, T_base_cam, mask of blob points).
    """
    K, T_base_cam = camera_setup()
    grid = query_grid(WIDTH, HEIGHT, 20)
    rays_cam = geometry.unproject(grid, np.ones(len(grid)), K)
    R, t = T_base_cam[:3, :3], T_base_cam[:3, 3]
    dirs = rays_cam @ R.T
    lam = -t[2] / dirs[:, 2]
    table = t + lam[:, None] * dirs  # (N, 3) on z = 0
    points0 = table.copy()
    blob = np.linalg.norm(table[:, :2] - blob_center_base[:2], axis=1) < blob_radius_m
    steps = len(motion)
    tracks = np.repeat(points0[:, None], steps, axis=1)
    for s, M in enumerate(motion):
        tracks[blob, s] = geometry.transform_points(M, points0[blob])
    if second_blob is not None:
        centre2, radius2, shift = second_blob
        other = np.linalg.norm(table[:, :2] - centre2[:2], axis=1) < radius2
        for s in range(steps):
            tracks[other, s] = points0[other] + shift * s / max(steps - 1, 1)
    T_cam_base = geometry.invert_transform(T_base_cam)
    cam = geometry.transform_points(T_cam_base, tracks)
    meta = TraceMeta(image_size=(WIDTH, HEIGHT), K=K)
    return Trace.from_camera_xyz(cam, meta), T_base_cam, blob


def motion_sequence(
    translation: np.ndarray, rotvec: np.ndarray, centre: np.ndarray, steps: int
) -> list[np.ndarray]:
    """(4, 4) motions growing linearly from identity: rotate about ``centre`` then translate."""
    out = []
    for s in range(steps):
        f = s / (steps - 1)
        Rm = rotvec_to_matrix(f * np.asarray(rotvec, float))
        M = np.eye(4)
        M[:3, :3] = Rm
        M[:3, 3] = centre + f * np.asarray(translation, float) - Rm @ centre
        out.append(M)
    return out
