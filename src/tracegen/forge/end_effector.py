"""The end-effector's own track beside a window's trace, when the recording logs where it is.

A robot recording knows its tool centre point (TCP) in the world frame of its calibrated cameras
(``robot.npz`` of an RGB-D episode; simulated episodes write it). The trace of a 20 x 20 grid rarely has a
point on the gripper itself, so TraceForge stores the TCP's track too, on the trace's own time axis: the
same speed-retargeted steps (``meta.retarget.source_time``), in the query camera's (u/W, v/H, z). Training
uses it to say where the end-effector goes (:meth:`tracegen.model.TraceGen.keypoint_places`).
"""

from __future__ import annotations

import numpy as np

from tracegen import geometry


def end_effector_track(
    ee_world: np.ndarray,
    T_world_cam0: np.ndarray,
    K0: np.ndarray,
    image_size: tuple[int, int],
    source_time: np.ndarray,
) -> np.ndarray | None:
    """(L+1, 3) u/W, v/H, z (metres) of the end-effector in the query camera at each retargeted step.

    ee_world: (F, 3) its world position per window frame.  T_world_cam0: (4, 4) the query camera's pose.
    K0: (3, 3) the query frame's intrinsics at the trace's image size (W, H).  source_time: (L+1,) each
    step's position in window frames (fractional; linear interpolation between frames).
    Returns None when the end-effector is ever behind the camera (no projection to store).
    """
    ee_world = np.asarray(ee_world, dtype=np.float64)
    t = np.clip(np.asarray(source_time, dtype=np.float64), 0.0, len(ee_world) - 1)
    lo = np.floor(t).astype(int)
    hi = np.minimum(lo + 1, len(ee_world) - 1)
    frac = (t - lo)[:, None]
    world = ee_world[lo] * (1.0 - frac) + ee_world[hi] * frac
    cam = geometry.transform_points(geometry.invert_transform(np.asarray(T_world_cam0, float)), world)
    if not bool((cam[:, 2] > 1e-6).all()):
        return None
    uvz = geometry.project_uvz(cam, np.asarray(K0, float))
    w, h = image_size
    return np.stack([uvz[:, 0] / w, uvz[:, 1] / h, uvz[:, 2]], axis=-1).astype(np.float32)
