"""TraceForge's end-effector end-point error against the simulator's exact kinematics (paper appendix).

For one simulated FR3 episode, TraceForge forges the first window (query frame 0) with the forge config
given; among the grid points that lie on the gripper in the query frame, the one whose pixel is nearest
the projected tool centre point is followed to the end of the trace. Its error per axis (x, y, z of the
query camera, cm) is measured on the *displacement* from the query frame (the TCP and the surface point
under it differ by a fixed offset) against the TCP's displacement from forward kinematics at the
trace's last retargeted source time. The paper reports the same check on 9 teleoperated episodes.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

GRIPPER_BODIES = ("fr3/hand", "fr3/finger1", "fr3/finger2")
CM_PER_M = 100.0


def _at(values: np.ndarray, t: float) -> np.ndarray:
    """values (T, D) linearly interpolated at fractional index ``t``."""
    i0 = int(np.clip(np.floor(t), 0, len(values) - 1))
    i1 = min(i0 + 1, len(values) - 1)
    a = t - i0
    return values[i0] * (1 - a) + values[i1] * a


def endpoint_error_cm(episode_dir: str | Path, forge_config: Any) -> np.ndarray | None:
    """|error| per axis (3,) in cm of the end-effector point of the episode's first forged window, or
    None when TraceForge rejected the window."""
    from tracegen import geometry
    from tracegen.forge.depth_pose import resolve_backend
    from tracegen.forge.forger import EpisodeForger
    from tracegen.forge.sources import discover, open_episode
    from tracegen.forge.timing import StageTimer
    from tracegen.robots.fr3 import fr3_tcp_pose
    from tracegen.sim.ground_truth import SimGroundTruth

    ep_dir = Path(episode_dir)
    forger = EpisodeForger(forge_config)
    episode = open_episode(discover(ep_dir)[0])
    timer = StageTimer()
    # the pipeline's own frame sampling, first window
    frames = list(forger._frames(episode, timer))[: forge_config.tracking.window_frames]
    backend = resolve_backend(forge_config.depth_pose, episode)
    trace, _, _ = forger.process_window(episode, frames, backend, timer)
    if trace is None:
        return None
    gt = SimGroundTruth.load(ep_dir)
    state = np.load(ep_dir / "sim" / "state.npz", allow_pickle=False)
    names = json.loads((ep_dir / "sim" / "scene.json").read_text())["body_names"]
    gripper = [i for i, name in enumerate(names) if name in GRIPPER_BODIES]
    ee_world = np.stack([(state["T_world_base"] @ fr3_tcp_pose(q))[:3, 3] for q in state["robot_q"]])
    K = np.asarray(trace.meta.K, np.float64)
    scale = gt.depth.shape[2] / trace.meta.image_size[0]  # renders may be larger than the forged frames
    grid = trace.to_pixels()[:, 0]
    tracked = gt.track(0, (grid + 0.5) * scale - 0.5)
    ee_cam = geometry.transform_points(geometry.invert_transform(gt.T_world_cam[0]), ee_world)
    ee_pix = geometry.project(ee_cam[:1], K)[0]
    dist = np.linalg.norm(grid - ee_pix, axis=1)
    on_gripper = np.isin(tracked.body, gripper)
    n = int(np.argmin(np.where(on_gripper, dist, np.inf))) if on_gripper.any() else int(np.argmin(dist))
    last = int(trace.valid.sum()) - 1
    times = np.asarray(trace.meta.retarget["source_time"], np.float64)
    # source times are in the forged frames' steps; map them to simulator frames
    frame_of_step = np.asarray([f.index for f in frames], np.float64)
    t_end = float(np.interp(times[last], np.arange(len(frame_of_step)), frame_of_step))
    p = trace.uvz.astype(np.float64) * np.array([trace.meta.image_size[0], trace.meta.image_size[1], 1.0])
    xyz = geometry.unproject(p[n, [0, last], :2], np.maximum(p[n, [0, last], 2], 1e-6), K)
    predicted = xyz[1] - xyz[0]
    expected = _at(ee_cam, t_end) - ee_cam[0]
    return np.abs(predicted - expected) * CM_PER_M


def summarize(errors: list[np.ndarray]) -> dict[str, Any]:
    """Mean and std per axis (cm) over episodes; ``windows`` counts the measured ones."""
    if not errors:
        return {"mean_cm": [float("nan")] * 3, "std_cm": [float("nan")] * 3, "windows": 0}
    e = np.stack(errors)
    return {"mean_cm": e.mean(axis=0).tolist(), "std_cm": e.std(axis=0).tolist(), "windows": len(errors)}


__all__ = ["endpoint_error_cm", "summarize"]
