"""How ``tracegen view`` draws a scene (one frozen config; every drawing constant lives here)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class ViewConfig:
    """Drawing settings of the 3D viewer (Rerun).

    max_cloud_points: the query RGB-D point cloud is subsampled on a regular pixel grid to at most this
        many points.  depth_max_m: depth beyond this (metres) is left out of the cloud.
    cloud_point_px / static_line_px / moving_line_px / end_point_px: sizes in screen pixels.
    moving_threshold_px: a trace point counts as moving if its path leaves a circle of this many pixels
        (the overlays' rule, :class:`tracegen.viz.overlay.OverlayStyle`).
    static_alpha: opacity (0-255) of static points' tracks.  colormap: matplotlib colormap over time.
    frustum_every: draw the camera of every k-th later frame of a window.  frustum_depth_fraction:
        frustum length as a share of the sample's median depth (1 m without depth).
    max_samples: scrub through at most this many samples.  samples_shown: prediction samples drawn beside
        the main trace.  episode_query_stride: query frames of an RGB-D/sim episode, every k-th frame.
    eye_offset: (back, up) of the 3D view's eye behind and above the query camera, in multiples of the
        scene's median depth.  app_id: the Rerun application id.
    """

    max_cloud_points: int = 40_000
    depth_max_m: float = 20.0
    cloud_point_px: float = 2.0
    static_line_px: float = 0.75
    moving_line_px: float = 2.5
    end_point_px: float = 5.0
    moving_threshold_px: float = 3.0
    static_alpha: int = 90
    colormap: str = "turbo"
    frustum_every: int = 4
    frustum_depth_fraction: float = 0.1
    max_samples: int = 200
    samples_shown: int = 4
    episode_query_stride: int = 10
    eye_offset: tuple[float, float] = (0.6, 0.4)
    app_id: str = "tracegen"
