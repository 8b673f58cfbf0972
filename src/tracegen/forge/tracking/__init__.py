"""Point trackers: OpenCV LK with forward-backward visibility (default) and optional CoTracker3."""

from __future__ import annotations

from tracegen.errors import ConfigError
from tracegen.forge.config import TrackingConfig
from tracegen.forge.tracking.base import PointTracker, TrackResult


def make_tracker(config: TrackingConfig) -> PointTracker:
    """The tracker named by ``config.backend``."""
    if config.backend == "lk":
        from tracegen.forge.tracking.lk import LKTracker

        return LKTracker(config)
    if config.backend == "cotracker3":
        from tracegen.forge.tracking.cotracker import CoTrackerTracker

        return CoTrackerTracker(config, device=config.device)
    raise ConfigError(f"tracking.backend {config.backend!r}: expected lk or cotracker3")


__all__ = ["PointTracker", "TrackResult", "make_tracker"]
