"""Draw :class:`ViewItem` s into a Rerun recording: one step of the ``sample`` timeline per item.

Entity layout (all under ``world``, the query camera's OpenCV frame, metres):

- ``world/camera``: the query camera (pinhole frustum) with the RGB image; ``world/camera/tracks``
  the traces in pixels on that image.
- ``world/cloud``: the RGB-D point cloud of the query frame.
- ``world/trace/moving``, ``world/trace/static``: 3D tracks, one segment per step coloured by time
  (colormap from step 0 to the last valid step), moving points thick, static ones thin and faint;
  ``world/trace/end`` the moving points' end positions; ``world/samples/k`` other prediction samples.
- ``world/frames/k``: the cameras of later frames (every ``frustum_every``-th).
- ``world/robot/path``, ``world/robot/links``: the robot hand path and arm chain where known.
- ``instruction``: instructions and metadata as markdown.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from tracegen import geometry
from tracegen.trace import Trace
from tracegen.view.config import ViewConfig
from tracegen.view.items import ViewItem

TIMELINE = "sample"
WORLD = "world"


def _rr():
    from tracegen.errors import BackendUnavailableError

    try:
        import rerun as rr
    except ImportError:
        raise BackendUnavailableError("tracegen view needs rerun-sdk: pip install 'tracegen[view]'") from None
    return rr


def time_colours(steps: int, colormap: str) -> np.ndarray:
    """(max(steps - 1, 1), 4) uint8 RGBA colours of the segments of a track with ``steps`` valid steps."""
    from matplotlib import colormaps

    rgba = colormaps[colormap](np.linspace(0.0, 1.0, max(steps - 1, 1)))
    return (rgba * 255).astype(np.uint8)


def moving_mask(trace: Trace, threshold_px: float) -> np.ndarray:
    """(N,) bool: points whose valid path leaves a circle of ``threshold_px`` pixels around the start."""
    steps = max(trace.num_valid, 1)
    uv = trace.to_pixels()[:, :steps]
    return np.linalg.norm(uv - uv[:, :1], axis=-1).max(axis=1) > threshold_px


def cloud(item: ViewItem, config: ViewConfig) -> tuple[np.ndarray, np.ndarray] | None:
    """(M, 3) camera-frame points and (M, 3) uint8 colours of the query RGB-D frame, or None without depth."""
    if item.depth is None or item.K is None:
        return None
    h, w = item.depth.shape
    stride = max(1, int(np.ceil(np.sqrt(h * w / max(config.max_cloud_points, 1)))))
    v, u = np.mgrid[0:h:stride, 0:w:stride]
    z = item.depth[v, u].astype(np.float64)
    keep = np.isfinite(z) & (z > 0) & (z <= config.depth_max_m)
    uv = np.stack([u[keep], v[keep]], axis=-1).astype(np.float64)
    points = geometry.unproject(uv, z[keep], np.asarray(item.K, np.float64))
    return points, item.rgb[v[keep], u[keep]]


def track_segments(points: np.ndarray, steps: int, colours: np.ndarray, alpha: int | None = None):
    """Per-step segments (n·(steps-1), 2, D) of (n, S, D) tracks and their colours (time)."""
    pts = points[:, :steps]
    segments = np.stack([pts[:, :-1], pts[:, 1:]], axis=2).reshape(-1, 2, points.shape[-1])
    seg_colours = np.tile(colours, (len(points), 1))
    if alpha is not None:
        seg_colours = seg_colours.copy()
        seg_colours[:, 3] = alpha
    return segments, seg_colours


def _trace_points(trace: Trace, K: np.ndarray | None) -> np.ndarray | None:
    if not trace.has_depth or (K is None and trace.meta.K is None):
        return None
    if trace.meta.K is None:
        import dataclasses

        trace = dataclasses.replace(trace, meta=dataclasses.replace(trace.meta, K=K))
    return trace.to_camera_xyz()


class _Collector:
    """Collects ``log(path, archetype)`` calls, so an item's entities are known before anything is logged."""

    def __init__(self) -> None:
        self.records: list[tuple[str, Any]] = []

    def log(self, path: str, archetype: Any) -> None:
        self.records.append((path, archetype))


def log_item(
    rec: Any, index: int, item: ViewItem, config: ViewConfig, previous: frozenset[str] = frozenset()
) -> frozenset[str]:
    """Log one item at step ``index`` of the ``sample`` timeline; returns the entity paths it drew.

    Entities of ``previous`` (the last item's) that this item does not draw are cleared. (Clearing
    everything and drawing again at the same time breaks Rerun's pinhole frames.)
    """
    rr = _rr()
    rec.set_time(TIMELINE, sequence=index)
    out = _Collector()
    _draw(out, rr, item, config)
    paths = frozenset(path for path, _ in out.records)
    for path in sorted(previous - paths):
        rec.log(path, rr.Clear(recursive=False))
    for path, archetype in out.records:
        rec.log(path, archetype)
    return paths


def _draw(rec: _Collector, rr: Any, item: ViewItem, config: ViewConfig) -> None:
    h, w = item.rgb.shape[:2]
    K = item.K if item.K is not None else geometry.intrinsics_from_fov(w, h, fovy_rad=1.0)
    cam = f"{WORLD}/camera"
    frustum = config.frustum_depth_fraction * scene_depth([item])
    rec.log(cam, rr.Transform3D(translation=[0.0, 0.0, 0.0]))
    rec.log(
        cam,
        rr.Pinhole(
            image_from_camera=np.asarray(K, np.float32),
            resolution=[w, h],
            camera_xyz=rr.ViewCoordinates.RDF,
            image_plane_distance=frustum,
        ),
    )
    rec.log(f"{cam}/image", rr.Image(item.rgb))
    points = cloud(item, config)
    if points is not None:
        rec.log(f"{WORLD}/cloud", rr.Points3D(points[0], colors=points[1], radii=-config.cloud_point_px))
    for k, trace in enumerate(item.traces[: 1 + config.samples_shown]):
        _log_trace(rec, rr, trace, K, config, main=k == 0, name=f"{WORLD}/samples/{k}")
    if item.T_query_cam is not None:
        for t in range(config.frustum_every, len(item.T_query_cam), max(config.frustum_every, 1)):
            path = f"{WORLD}/frames/{t:03d}"
            T = np.asarray(item.T_query_cam[t], np.float64)
            rec.log(path, rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
            rec.log(
                path,
                rr.Pinhole(
                    image_from_camera=np.asarray(K, np.float32),
                    resolution=[w, h],
                    camera_xyz=rr.ViewCoordinates.RDF,
                    image_plane_distance=frustum,
                ),
            )
    if item.robot_path is not None:
        rec.log(f"{WORLD}/robot/path", rr.LineStrips3D([item.robot_path], colors=[[255, 255, 255]]))
    if item.robot_links is not None:
        rec.log(
            f"{WORLD}/robot/links",
            rr.LineStrips3D([item.robot_links], colors=[[200, 200, 200]], radii=-config.moving_line_px),
        )
        rec.log(f"{WORLD}/robot/joints", rr.Points3D(item.robot_links, radii=-config.end_point_px))
    lines = [f"## {item.label}", ""]
    lines += [f"{i + 1}. {text}" for i, text in enumerate(item.instructions)] or ["(no instruction)"]
    lines += ["", *[f"- **{k}**: {v}" for k, v in item.info.items()]]
    rec.log("instruction", rr.TextDocument("\n".join(lines), media_type=rr.MediaType.MARKDOWN))


def _log_trace(rec, rr, trace: Trace, K, config: ViewConfig, main: bool, name: str) -> None:
    steps = max(trace.num_valid, 1)
    if steps < 2:
        return
    colours = time_colours(steps, config.colormap)
    moving = moving_mask(trace, config.moving_threshold_px)
    pixels = trace.to_pixels()
    xyz = _trace_points(trace, K)
    base = f"{WORLD}/trace" if main else name
    for group, mask, width, alpha in (
        ("static", ~moving, config.static_line_px, config.static_alpha),
        ("moving", moving, config.moving_line_px, None),
    ):
        if not main and group == "static":
            continue
        if not mask.any():
            continue
        seg2, col2 = track_segments(pixels[mask], steps, colours, alpha)
        rec.log(
            f"{WORLD}/camera/tracks/{'main' if main else name.rsplit('/', 1)[-1]}/{group}",
            rr.LineStrips2D(seg2, colors=col2, radii=-width),
        )
        if xyz is not None:
            seg3, col3 = track_segments(xyz[mask], steps, colours, alpha)
            rec.log(f"{base}/{group}", rr.LineStrips3D(seg3, colors=col3, radii=-width))
    if main and xyz is not None and moving.any():
        rec.log(
            f"{base}/end",
            rr.Points3D(xyz[moving, steps - 1], colors=colours[-1:], radii=-config.end_point_px),
        )


def scene_depth(items: list[ViewItem]) -> float:
    """Median valid depth (metres) of the first item with depth, else 1 m: where the 3D eye looks."""
    for item in items:
        if item.depth is not None and (item.depth > 0).any():
            return float(np.median(item.depth[item.depth > 0]))
    return 1.0


def blueprint(items: list[ViewItem], config: ViewConfig):
    """Default layout: the 3D scene seen from behind and above the query camera, the query image with
    its tracks, the instruction."""
    import rerun.blueprint as rrb

    z = scene_depth(items)
    back, up = config.eye_offset
    eye = rrb.EyeControls3D(
        position=[0.0, -up * z, -back * z], look_target=[0.0, 0.0, z], eye_up=[0.0, -1.0, 0.0]
    )
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin=WORLD, name="3D", eye_controls=eye, line_grid=False),
            rrb.Vertical(
                rrb.Spatial2DView(origin=f"{WORLD}/camera", name="query image"),
                rrb.TextDocumentView(origin="instruction", name="instruction"),
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


def new_recording(config: ViewConfig):
    """A fresh Rerun recording stream (not the global one)."""
    return _rr().RecordingStream(config.app_id)


def log_items(rec: Any, items: list[ViewItem], config: ViewConfig) -> None:
    """Log every item on the ``sample`` timeline (the world frame is the query camera's: OpenCV RDF)."""
    rec.log(WORLD, _rr().ViewCoordinates.RDF, static=True)
    previous: frozenset[str] = frozenset()
    for index, item in enumerate(items):
        previous = log_item(rec, index, item, config, previous)
