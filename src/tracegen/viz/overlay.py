"""Trace overlays: tracks drawn on the query image, coloured by time, moving points emphasised."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tracegen.errors import InputError
from tracegen.io import atomic_path
from tracegen.trace import Trace


@dataclass(frozen=True)
class OverlayStyle:
    """How overlays look.

    moving_threshold: a point counts as moving if its path leaves a circle of this many pixels.
    colormap: matplotlib colormap over time (step 0 -> last valid step).
    ee_width / ee_colour: the end-effector's own track (``meta.extra["ee_uvz"]``, what the controller
        follows), drawn over the grid as a thick line from a ring (start) to a cross (end).
    """

    moving_threshold_px: float = 3.0
    colormap: str = "turbo"
    moving_width: float = 1.8
    static_width: float = 0.6
    static_alpha: float = 0.35
    point_size: float = 9.0
    ee_width: float = 3.5
    ee_colour: str = "white"
    dpi: int = 100


def _figure(width: int, height: int, dpi: int):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width / dpi, height / dpi), dpi=dpi)
    FigureCanvasAgg(fig)
    ax = fig.add_axes((0, 0, 1, 1))
    ax.set_axis_off()
    return fig, ax


def draw_trace(ax, trace: Trace, style: OverlayStyle, scale: float = 1.0, cmap: str | None = None) -> None:
    """Draw ``trace`` (pixel coordinates times ``scale``) on a matplotlib axis."""
    from matplotlib import colormaps
    from matplotlib.collections import LineCollection

    steps = max(trace.num_valid, 1)
    uv = trace.to_pixels()[:, :steps] * scale  # (N, S, 2)
    radius = np.linalg.norm(uv - uv[:, :1], axis=-1).max(axis=1)
    moving = radius > style.moving_threshold_px * scale
    colours = colormaps[cmap or style.colormap](np.linspace(0.0, 1.0, max(steps - 1, 1)))
    for mask, width, alpha in (
        (~moving, style.static_width, style.static_alpha),
        (moving, style.moving_width, 1.0),
    ):
        if not mask.any() or steps < 2:
            continue
        segments = np.stack([uv[mask, :-1], uv[mask, 1:]], axis=2).reshape(-1, 2, 2)  # (n*(S-1), 2, 2)
        seg_colours = np.tile(colours, (int(mask.sum()), 1))
        ax.add_collection(LineCollection(segments, colors=seg_colours, linewidths=width, alpha=alpha))
    end = uv[:, -1]
    ax.scatter(uv[:, 0, 0], uv[:, 0, 1], s=style.point_size * 0.4, c="white", edgecolors="none", alpha=0.6)
    ax.scatter(
        end[moving, 0],
        end[moving, 1],
        s=style.point_size,
        c=[colours[-1]],
        edgecolors="black",
        linewidths=0.3,
    )
    draw_end_effector(ax, trace, style, scale)


def draw_end_effector(ax, trace: Trace, style: OverlayStyle, scale: float = 1.0) -> None:
    """Draw the trace's end-effector track (``meta.extra["ee_uvz"]``: (L+1, 3) u/W, v/H, z), if it has
    one, over its valid steps: a thick line with a black edge, a ring at the start, a cross at the end."""
    ee = trace.meta.extra.get("ee_uvz")
    if ee is None:
        return
    w, h = trace.meta.image_size
    steps = max(trace.num_valid, 1)
    uv = np.asarray(ee, dtype=np.float64)[:steps, :2] * np.array([w, h]) * scale  # pixels, drawn scale
    for width, colour in ((style.ee_width + 2.0, "black"), (style.ee_width, style.ee_colour)):
        ax.plot(uv[:, 0], uv[:, 1], color=colour, linewidth=width, solid_capstyle="round")
    ring = {"s": style.point_size * 6, "linewidths": 1.5}
    ax.scatter(uv[0, 0], uv[0, 1], facecolors="none", edgecolors=style.ee_colour, **ring)
    ax.scatter(uv[-1, 0], uv[-1, 1], marker="x", c=style.ee_colour, s=style.point_size * 6, linewidths=2.0)


def render_overlay(
    image: np.ndarray,
    traces: Trace | Sequence[Trace],
    style: OverlayStyle | None = None,
    title: str | None = None,
) -> np.ndarray:
    """The query image (H, W, 3) uint8 with one or more traces drawn on it -> (H, W, 3) uint8."""
    style = style or OverlayStyle()
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise InputError(f"image: expected (H, W, 3) uint8 RGB, got {image.shape} {image.dtype}")
    traces = [traces] if isinstance(traces, Trace) else list(traces)
    h, w = image.shape[:2]
    # Draw at no less than 384 px so thin lines stay visible on small sim images.
    scale = max(1.0, 384.0 / max(h, w))
    fig, ax = _figure(round(w * scale), round(h * scale), style.dpi)
    ax.imshow(
        image,
        extent=(-0.5 * scale, (w - 0.5) * scale, (h - 0.5) * scale, -0.5 * scale),
        interpolation="bilinear",
    )
    for i, trace in enumerate(traces):
        if tuple(trace.meta.image_size) != (w, h):
            raise InputError(f"trace {i}: made for a {trace.meta.image_size} image, got a ({w}, {h}) image")
        draw_trace(
            ax, trace, style, scale, cmap=None if i == 0 else ("cool", "autumn", "winter")[(i - 1) % 3]
        )
    ax.set_xlim(-0.5 * scale, (w - 0.5) * scale)
    ax.set_ylim((h - 0.5) * scale, -0.5 * scale)
    if title:
        ax.text(
            4,
            4,
            title,
            color="white",
            fontsize=8,
            va="top",
            bbox={"facecolor": "black", "alpha": 0.5, "pad": 2},
        )
    fig.canvas.draw()
    return np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()


def save_png(path: str | Path, rgb: np.ndarray) -> Path:
    """Write an (H, W, 3) uint8 image as PNG, atomically."""
    from PIL import Image

    path = Path(path)
    with atomic_path(path) as tmp:
        Image.fromarray(np.asarray(rgb, dtype=np.uint8)).save(tmp, format="PNG")
    return path


def save_overlay(
    path: str | Path,
    image: np.ndarray,
    traces: Trace | Sequence[Trace],
    style: OverlayStyle | None = None,
    title: str | None = None,
) -> Path:
    """Render :func:`render_overlay` and save it as PNG (atomically)."""
    return save_png(path, render_overlay(image, traces, style, title))
