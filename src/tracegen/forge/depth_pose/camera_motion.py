"""Camera motion only where the camera moves: still-camera detection and background-only fits.

A window is seen by a still camera when, in every frame, a good share of its tracked points stays
within a fraction of a pixel of its query pixel (moving arms and hands cover part of the image, the
rest stays put). Then no camera motion is estimated at all. Otherwise the per-frame RANSAC fits
(homography for 2D traces, rigid motion for RGB-D odometry) are repeated on the background only: the
points that fit the per-frame model in most of the frames where they are seen, so that a moving
region which happens to win a frame's RANSAC cannot turn into "camera" motion.
"""

from __future__ import annotations

import numpy as np

from tracegen.forge.config import CameraMotionConfig

MIN_STILL_POINTS = 8
"""Frames with fewer points visible in both the query frame and that frame do not vote."""


def is_still(uv: np.ndarray, visible: np.ndarray, size: tuple[int, int], config: CameraMotionConfig) -> bool:
    """True if tracks uv (M, T, 2) pixels with visibility (M, T) look like a still camera (image (W, H))."""
    shift = config.still_shift * max(size)
    for t in range(1, uv.shape[1]):
        sel = visible[:, 0] & visible[:, t]
        if sel.sum() < MIN_STILL_POINTS:
            continue
        stays = np.linalg.norm(uv[sel, t] - uv[sel, 0], axis=1) <= shift
        if stays.mean() < config.still_min_fraction:
            return False
    return True


def background_mask(inliers: np.ndarray, seen: np.ndarray, min_fraction: float) -> np.ndarray:
    """(M,) True for points that are per-frame model inliers (T, M) in at least ``min_fraction`` of the
    frames where they were used (``seen`` (T, M); frame 0, the reference, is ignored)."""
    used = seen[1:].sum(axis=0)
    fits = (inliers[1:] & seen[1:]).sum(axis=0)
    return (used > 0) & (fits >= min_fraction * np.maximum(used, 1))
