"""The point-tracker interface: track query points of frame 0 forward through a window of frames."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np


@dataclass
class TrackResult:
    """Tracks of M query points through T frames.

    uv: (M, T, 2) float64 pixel positions (finite everywhere: a lost point keeps its last position).
    visible: (M, T) bool, the tracker's confidence that the point is seen (False once lost).
    """

    uv: np.ndarray
    visible: np.ndarray

    def subset(self, index: np.ndarray | slice) -> TrackResult:
        return TrackResult(self.uv[index], self.visible[index])


class PointTracker(Protocol):
    """Tracks (M, 2) pixel queries given on frame 0 of frames (T, H, W, 3) uint8 RGB."""

    name: str

    def track(self, frames: np.ndarray, queries: np.ndarray) -> TrackResult: ...
