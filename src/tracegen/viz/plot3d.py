"""3D views of traces: camera-frame XYZ when depth and K are known, else (u, v, step)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tracegen.io import atomic_path
from tracegen.trace import Trace


def save_trace_3d(
    path: str | Path, trace: Trace, title: str | None = None, moving_threshold: float = 0.005
) -> Path:
    """Save a 3D line plot of the trace's valid steps as PNG (atomically).

    Axes are the query camera's X right, Z forward, -Y up (metres) when the trace has depth and K;
    otherwise u, v in pixels against the step index. Points whose path stays within
    ``moving_threshold`` (metres, or that fraction of the image width) are drawn faintly.
    """
    from matplotlib import colormaps
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    steps = max(trace.num_valid, 1)
    if trace.has_depth and trace.meta.K is not None:
        xyz = trace.to_camera_xyz()[:, :steps]
        pts = np.stack([xyz[..., 0], xyz[..., 2], -xyz[..., 1]], axis=-1)
        labels, threshold = ("X [m]", "Z (forward) [m]", "-Y (up) [m]"), moving_threshold
    else:
        uv = trace.to_pixels()[:, :steps]
        t = np.broadcast_to(np.arange(steps, dtype=float), uv.shape[:2])
        pts = np.stack([uv[..., 0], t, -uv[..., 1]], axis=-1)
        labels, threshold = ("u [px]", "step", "-v [px]"), moving_threshold * trace.meta.image_size[0]
    moving = np.linalg.norm(pts - pts[:, :1], axis=-1).max(axis=1) > threshold
    fig = Figure(figsize=(5, 4.5), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(projection="3d")
    colours = colormaps["turbo"](np.linspace(0, 1, max(steps - 1, 1)))
    from mpl_toolkits.mplot3d.art3d import Line3DCollection

    for mask, alpha, width in ((~moving, 0.15, 0.5), (moving, 1.0, 1.2)):
        if mask.any() and steps > 1:
            segments = np.stack([pts[mask, :-1], pts[mask, 1:]], axis=2).reshape(-1, 2, 3)
            seg_colours = np.tile(colours, (int(mask.sum()), 1))
            ax.add_collection(Line3DCollection(segments, colors=seg_colours, linewidths=width, alpha=alpha))
    lo, hi = pts.reshape(-1, 3).min(axis=0), pts.reshape(-1, 3).max(axis=0)
    pad = 0.05 * np.maximum(hi - lo, 1e-6)
    ax.set_xlim(lo[0] - pad[0], hi[0] + pad[0])
    ax.set_ylim(lo[1] - pad[1], hi[1] + pad[1])
    ax.set_zlim(lo[2] - pad[2], hi[2] + pad[2])
    ax.scatter(*pts[:, 0].T, s=2, c="grey", alpha=0.4)
    ax.set_xlabel(labels[0])
    ax.set_ylabel(labels[1])
    ax.set_zlabel(labels[2])
    ax.set_title(title or f"{int(moving.sum())} moving / {pts.shape[0]} points, {steps} steps", fontsize=9)
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    return path
