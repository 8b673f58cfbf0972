"""Camera-motion homographies for 2D traces (no depth): fit per frame to the query frame, refuse
implausible ones, refit on background points, smooth over time."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tracegen.forge.config import DepthPoseConfig
from tracegen.forge.depth_pose.camera_motion import background_mask
from tracegen.forge.tracking.base import TrackResult

MIN_HOMOGRAPHY_POINTS = 8
"""Fewest co-visible points a per-frame homography is fitted from."""
MAX_HOMOGRAPHY_AREA_RATIO = 2.0
"""A camera-motion homography may scale the image area by at most this factor (or its inverse)."""


def plausible_homography(H: np.ndarray, size: tuple[int, int]) -> bool:
    """True if ``H`` maps the image to a convex quadrilateral of similar area, in front of the camera."""
    w, h = size
    corners = np.array([[0, 0, 1], [w - 1, 0, 1], [w - 1, h - 1, 1], [0, h - 1, 1]], float)
    mapped = corners @ H.T
    if not np.isfinite(mapped).all() or (mapped[:, 2] <= 0).any():
        return False
    quad = mapped[:, :2] / mapped[:, 2:3]
    edges = np.roll(quad, -1, axis=0) - quad
    turns = edges[:, 0] * np.roll(edges, -1, axis=0)[:, 1] - edges[:, 1] * np.roll(edges, -1, axis=0)[:, 0]
    if not ((turns > 0).all() or (turns < 0).all()):
        return False
    area = 0.5 * abs(np.sum(quad[:, 0] * np.roll(quad[:, 1], -1) - np.roll(quad[:, 0], -1) * quad[:, 1]))
    ratio = area / float((w - 1) * (h - 1))
    return 1.0 / MAX_HOMOGRAPHY_AREA_RATIO <= ratio <= MAX_HOMOGRAPHY_AREA_RATIO


def smooth_homographies(H: np.ndarray, size: tuple[int, int], window: int) -> np.ndarray:
    """Homographies (T, 3, 3) with the image corners' mapped positions averaged over ``window`` frames
    (step 0, the identity, is kept)."""
    import cv2

    if window <= 1 or len(H) < 3:
        return H
    w, h = size
    corners = np.array([[0, 0], [w - 1, 0], [w - 1, h - 1], [0, h - 1]], np.float64)
    mapped = np.stack([cv2.perspectiveTransform(corners[None], Ht)[0] for Ht in H])  # (T, 4, 2)
    half = window // 2
    out = H.copy()
    for t in range(1, len(H)):
        lo, hi = max(1, t - half), min(len(H), t + half + 1)
        target = mapped[lo:hi].mean(axis=0).astype(np.float32)
        out[t] = cv2.getPerspectiveTransform(corners.astype(np.float32), target)
    return out


@dataclass(frozen=True)
class HomographyFit:
    """Homographies (T, 3, 3) mapping frame t to the query frame; ``failed`` (T,) marks frames whose fit
    failed or was implausible (they keep the previous frame's); ``used`` / ``inliers`` (T, M) bool are
    the points each fit used and its RANSAC inliers."""

    H: np.ndarray
    failed: np.ndarray
    used: np.ndarray
    inliers: np.ndarray


def fit_homographies(
    track: TrackResult, size: tuple[int, int], smoothing: int, points: np.ndarray | None = None
) -> HomographyFit:
    """Per-frame RANSAC homographies of ``track`` (``points`` (M,) bool restricts the fits), smoothed
    over ``smoothing`` frames (:func:`smooth_homographies`)."""
    import cv2

    t_len = track.uv.shape[1]
    out = np.repeat(np.eye(3)[None], t_len, axis=0)
    failed = np.zeros(t_len, bool)
    used = np.zeros((t_len, len(track.uv)), bool)
    inliers = np.zeros_like(used)
    for t in range(1, t_len):
        sel = track.visible[:, 0] & track.visible[:, t]
        if points is not None:
            sel &= points
        H = None
        if sel.sum() >= MIN_HOMOGRAPHY_POINTS:
            H, mask = cv2.findHomography(track.uv[sel, t], track.uv[sel, 0], cv2.RANSAC, 2.0)
            used[t] = sel
            if mask is not None:
                inliers[t, np.nonzero(sel)[0][mask.ravel() > 0]] = True
        if H is None or not plausible_homography(H, size):
            failed[t] = True
            out[t] = out[t - 1]
        else:
            out[t] = H
    return HomographyFit(smooth_homographies(out, size, smoothing), failed, used, inliers)


def camera_homographies(
    track: TrackResult, size: tuple[int, int], config: DepthPoseConfig
) -> tuple[np.ndarray, np.ndarray]:
    """(homographies (T, 3, 3), failed (T,)): :func:`fit_homographies`, refitted on the background
    points when ``config.camera_motion.background_only``."""
    cm = config.camera_motion
    fit = fit_homographies(track, size, config.homography_smoothing)
    if cm.background_only:
        background = background_mask(fit.inliers, fit.used, cm.background_min_inlier_fraction)
        if background.sum() >= MIN_HOMOGRAPHY_POINTS:
            fit = fit_homographies(track, size, config.homography_smoothing, background)
    return fit.H, fit.failed
