"""OpenCV pyramidal Lucas-Kanade tracking with a forward-backward check as visibility (the default).

Points are tracked frame to frame; a step whose forward-backward error exceeds ``fb_threshold``
pixels, whose LK status fails, or that leaves the image marks the point lost: it keeps its last good
position and stays invisible for the rest of the window (chained LK cannot re-acquire a point).
"""

from __future__ import annotations

import numpy as np

from tracegen.errors import InputError
from tracegen.forge.config import TrackingConfig
from tracegen.forge.tracking.base import TrackResult


class LKTracker:
    name = "lk"

    def __init__(self, config: TrackingConfig) -> None:
        self.config = config

    def track(self, frames: np.ndarray, queries: np.ndarray) -> TrackResult:
        import cv2

        frames = np.asarray(frames)
        if frames.ndim != 4 or frames.shape[-1] != 3 or len(frames) < 1:
            raise InputError(f"frames: expected (T, H, W, 3) uint8 RGB, got {frames.shape}")
        queries = np.asarray(queries, dtype=np.float32).reshape(-1, 2)
        t_len, h, w = frames.shape[:3]
        m = len(queries)
        uv = np.zeros((m, t_len, 2), np.float64)
        vis = np.zeros((m, t_len), bool)
        uv[:, 0] = queries
        inside0 = (
            (queries[:, 0] >= 0) & (queries[:, 0] <= w - 1) & (queries[:, 1] >= 0) & (queries[:, 1] <= h - 1)
        )
        vis[:, 0] = inside0
        if m == 0:
            return TrackResult(uv, vis)
        cfg = self.config
        win = (cfg.lk_window, cfg.lk_window)
        criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, cfg.lk_max_iterations, cfg.lk_epsilon)
        prev_gray = cv2.cvtColor(frames[0], cv2.COLOR_RGB2GRAY)
        current = queries.copy()
        alive = inside0.copy()
        for t in range(1, t_len):
            next_gray = cv2.cvtColor(frames[t], cv2.COLOR_RGB2GRAY)
            idx = np.nonzero(alive)[0]
            if len(idx):
                p0 = current[idx].reshape(-1, 1, 2)
                p1, st1, _ = cv2.calcOpticalFlowPyrLK(
                    prev_gray,
                    next_gray,
                    p0,
                    None,
                    winSize=win,
                    maxLevel=cfg.lk_levels,
                    criteria=criteria,
                    minEigThreshold=cfg.lk_min_eigen,
                )
                p0r, st2, _ = cv2.calcOpticalFlowPyrLK(
                    next_gray,
                    prev_gray,
                    p1,
                    None,
                    winSize=win,
                    maxLevel=cfg.lk_levels,
                    criteria=criteria,
                    minEigThreshold=cfg.lk_min_eigen,
                )
                p1 = p1.reshape(-1, 2)
                fb = np.linalg.norm(p0r.reshape(-1, 2) - p0.reshape(-1, 2), axis=1)
                ok = (
                    (st1.ravel() == 1)
                    & (st2.ravel() == 1)
                    & (fb <= cfg.fb_threshold)
                    & np.isfinite(p1).all(axis=1)
                )
                ok &= (p1[:, 0] >= 0) & (p1[:, 0] <= w - 1) & (p1[:, 1] >= 0) & (p1[:, 1] <= h - 1)
                current[idx[ok]] = p1[ok]
                alive[idx[~ok]] = False
            uv[:, t] = current
            vis[:, t] = alive
            prev_gray = next_gray
        return TrackResult(uv, vis)
