"""``tracegen demo``: the end-to-end loop on embedded defaults, offline, on a laptop CPU.

Stage 0 (what this version runs): a synthetic scene seen by a hand-held camera, turned into a
trace exactly as TraceForge does it (world tracks -> query-camera (u, v, z) -> speed retargeting),
saved as a trace file with an overlay and a 3D view. Later stages (simulated data, forging,
training, prediction, execution) are added as those parts of the package land.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tracegen import geometry
from tracegen.io import atomic_write_text
from tracegen.trace import Trace, TraceMeta, TraceSpec, query_grid


@dataclass(frozen=True)
class SyntheticSceneConfig:
    """A table plane at ``table_depth`` metres with a cube sliding on it, filmed by a shaking camera.

    Units: pixels, metres, radians, frames.
    """

    width: int = 256
    height: int = 192
    fovy: float = 1.0
    table_depth: float = 1.2
    cube_half_size: float = 0.12
    cube_travel: tuple[float, float, float] = (0.35, -0.1, 0.15)
    pause_frames: int = 12
    move_frames: int = 24
    camera_shake: float = 0.02
    seed: int = 0


def synthetic_world_tracks(
    config: SyntheticSceneConfig,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """World tracks of the query grid's surface points under a hand-held camera.

    Returns (tracks (N, T, 3) world metres, T_world_cam (T, 4, 4), K (3, 3), moving (N,) bool).
    The cube moves, pauses, then moves again; the camera's pose changes every frame.
    """
    rng = np.random.default_rng(config.seed)
    K = geometry.intrinsics_from_fov(config.width, config.height, config.fovy)
    grid = query_grid(config.width, config.height, TraceSpec().grid_size)
    points_cam0 = geometry.unproject(grid, np.full(len(grid), config.table_depth), K)
    on_cube = (np.abs(points_cam0[:, 0]) < config.cube_half_size) & (
        np.abs(points_cam0[:, 1]) < config.cube_half_size
    )
    points_cam0[on_cube, 2] -= config.cube_half_size  # the cube's front face stands out of the table
    T_world_cam0 = np.eye(4)
    points_world = geometry.transform_points(T_world_cam0, points_cam0)

    half = config.move_frames // 2
    progress = np.concatenate(
        [np.linspace(0, 0.5, half), np.full(config.pause_frames, 0.5), np.linspace(0.5, 1.0, half)]
    )
    steps = len(progress)
    tracks = np.repeat(points_world[:, None], steps, axis=1)
    tracks[on_cube] += progress[None, :, None] * np.asarray(config.cube_travel)

    poses = [T_world_cam0]
    for _ in range(steps - 1):
        angle = rng.normal(scale=config.camera_shake, size=3)
        R = _small_rotation(angle)
        t = rng.normal(scale=config.camera_shake, size=3)
        poses.append(poses[-1] @ geometry.make_transform(R, t))
    return tracks, np.stack(poses), K, on_cube


def _small_rotation(angles: np.ndarray) -> np.ndarray:
    ax, ay, az = angles
    rx = np.array([[1, 0, 0], [0, np.cos(ax), -np.sin(ax)], [0, np.sin(ax), np.cos(ax)]])
    ry = np.array([[np.cos(ay), 0, np.sin(ay)], [0, 1, 0], [-np.sin(ay), 0, np.cos(ay)]])
    rz = np.array([[np.cos(az), -np.sin(az), 0], [np.sin(az), np.cos(az), 0], [0, 0, 1]])
    return rz @ ry @ rx


def synthetic_image(config: SyntheticSceneConfig, K: np.ndarray) -> np.ndarray:
    """A flat rendering of the query frame: grey table, orange cube face. (H, W, 3) uint8."""
    image = np.full((config.height, config.width, 3), (150, 140, 125), np.uint8)
    corners = np.array([[-1, -1], [1, 1]]) * config.cube_half_size
    depth = config.table_depth - config.cube_half_size
    (u0, v0), (u1, v1) = geometry.project(np.c_[corners, [depth, depth]], K)
    image[int(v0) : int(v1) + 1, int(u0) : int(u1) + 1] = (230, 120, 40)
    return image


def run_demo(out_dir: str | Path = "outputs/demo", config: SyntheticSceneConfig | None = None) -> dict:
    """Run the demo and write ``trace.npz``, ``overlay.png``, ``trace3d.png`` and ``report.md``."""
    from tracegen.viz import save_overlay, save_trace_3d

    config = config or SyntheticSceneConfig()
    out = Path(out_dir)
    tracks, poses, K, moving = synthetic_world_tracks(config)
    # What a camera that moved would have seen, without compensation: each frame in its own camera.
    uncompensated = np.stack(
        [
            geometry.project_uvz(
                geometry.transform_points(geometry.invert_transform(poses[t]), tracks[:, t]), K
            )
            for t in range(tracks.shape[1])
        ],
        axis=1,
    )
    compensated = geometry.world_to_reference_uvz(tracks, poses[0], K)
    meta = TraceMeta(image_size=(config.width, config.height), K=K, source="synthetic", T_world_cam=poses)
    raw = Trace.from_pixels(compensated[..., :2], compensated[..., 2], meta)
    trace = raw.retargeted(TraceSpec())
    image = synthetic_image(config, K)
    trace.save(out / "trace.npz")
    save_overlay(out / "overlay.png", image, trace, title="hand-held camera, compensated + retargeted")
    save_trace_3d(out / "trace3d.png", trace)
    static_drift_px = float(np.abs(uncompensated[~moving, :, :2] - uncompensated[~moving, :1, :2]).max())
    static_after_px = float(np.abs(compensated[~moving, :, :2] - compensated[~moving, :1, :2]).max())
    summary = {
        "source_frames": int(tracks.shape[1]),
        "retargeted_valid_steps": trace.num_valid,
        "moving_points": int(moving.sum()),
        "static_drift_px_without_compensation": round(static_drift_px, 2),
        "static_drift_px_with_compensation": round(static_after_px, 6),
    }
    lines = ["# tracegen demo (stage 0: synthetic scene)", "", "| quantity | value |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in summary.items()]
    lines += ["", "![overlay](overlay.png)", "", "![3D view](trace3d.png)", ""]
    atomic_write_text(out / "report.md", "\n".join(lines))
    return summary
