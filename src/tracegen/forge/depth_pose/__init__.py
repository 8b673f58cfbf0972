"""Depth and camera-pose backends: ``sensor``, ``rgbd-odometry``, ``monocular`` (learned depth, then
odometry) and ``none`` (2D-only). :func:`resolve_backend` picks one for an episode."""

from __future__ import annotations

from tracegen.errors import InputError
from tracegen.forge.config import DepthPoseConfig
from tracegen.forge.episode import Episode


def resolve_backend(config: DepthPoseConfig, episode: Episode) -> str:
    """The backend used for ``episode``: ``auto`` follows what the source provides."""
    name = config.backend
    if name == "auto":
        if episode.has_depth:
            return (
                "sensor"
                if episode.has_poses or episode.metadata.get("camera") == "fixed"
                else "rgbd-odometry"
            )
        return "none"
    if name in ("sensor", "rgbd-odometry") and not episode.has_depth:
        raise InputError(
            f"{episode.episode_id}: depth backend {name!r} needs depth, but the source is RGB-only"
        )
    if name == "sensor" and not episode.has_poses and not config.assume_static_camera:
        raise InputError(
            f"{episode.episode_id}: sensor backend without camera poses; "
            "set depth_pose.assume_static_camera=true or use rgbd-odometry"
        )
    return name


__all__ = ["resolve_backend"]
