"""Event chunking (paper §3.1): split episodes into task-relevant spans.

With start/end event labels the labelled ranges are the chunks. Otherwise the motion of a probe
grid, tracked between consecutive sampled frames with camera motion removed by a RANSAC homography,
marks each frame still or moving: long still runs (pauses) split chunks and spans with negligible
motion are dropped. All thresholds live in :class:`~tracegen.forge.config.ChunkingConfig`.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from tracegen.forge.config import ChunkingConfig
from tracegen.forge.episode import Event

MIN_HOMOGRAPHY_POINTS = 8


@dataclass(frozen=True)
class Chunk:
    """A span ``[start, end)`` of source frame indices with an optional label."""

    start: int
    end: int
    label: str = ""

    def contains(self, index: int) -> bool:
        return self.start <= index < self.end


def chunks_from_events(events: Iterable[Event], num_frames: int | None) -> list[Chunk]:
    """One chunk per labelled event, clipped to the episode, sorted by start (overlaps trimmed)."""
    out: list[Chunk] = []
    for event in sorted(events, key=lambda e: (e.start, e.end)):
        end = event.end if num_frames is None else min(event.end, num_frames)
        start = max(event.start, out[-1].end if out else 0)
        if end > start:
            out.append(Chunk(start, end, event.label))
    return out


def frame_motion(prev_gray: np.ndarray, gray: np.ndarray, config: ChunkingConfig) -> float:
    """Motion between two small grey frames: a percentile of probe-point displacement after a
    RANSAC homography (camera motion) is removed, as a fraction of the image diagonal."""
    import cv2

    h, w = gray.shape
    g = config.grid_size
    u = np.linspace(0.05 * w, 0.95 * w, g)
    v = np.linspace(0.05 * h, 0.95 * h, g)
    pts = np.stack(np.meshgrid(u, v), axis=-1).reshape(-1, 1, 2).astype(np.float32)
    nxt, status, _ = cv2.calcOpticalFlowPyrLK(prev_gray, gray, pts, None, winSize=(15, 15), maxLevel=2)
    ok = status.ravel() == 1
    if ok.sum() < MIN_HOMOGRAPHY_POINTS:
        return 0.0
    p0, p1 = pts[ok].reshape(-1, 2), nxt[ok].reshape(-1, 2)
    H, _ = cv2.findHomography(p0, p1, cv2.RANSAC, 1.0)
    pred = p0 if H is None else cv2.perspectiveTransform(p0[None], H)[0]
    residual = np.linalg.norm(p1 - pred, axis=1)
    return float(np.percentile(residual, config.motion_percentile) / np.hypot(w, h))


def chunks_from_motion(
    indices: list[int], motion: np.ndarray, config: ChunkingConfig
) -> tuple[list[Chunk], int]:
    """Chunks from per-frame motion (one value per sampled frame, ``indices`` their source numbers).

    Returns the chunks and the number of sampled frames dropped as negligible motion.
    """
    n = len(indices)
    if n == 0:
        return [], 0
    moving = np.asarray(motion) >= config.still_threshold
    # Pauses: still runs of at least pause_frames split the episode.
    segments: list[tuple[int, int]] = []
    start = 0
    i = 0
    while i < n:
        if not moving[i]:
            j = i
            while j < n and not moving[j]:
                j += 1
            if j - i >= config.pause_frames:
                if i > start:
                    segments.append((start, i))
                start = j
            i = j
        else:
            i += 1
    if start < n:
        segments.append((start, n))
    chunks: list[Chunk] = []
    kept = 0
    for a, b in segments:
        if not moving[a:b].any():
            continue
        first = a + int(np.argmax(moving[a:b]))
        last = b - 1 - int(np.argmax(moving[a:b][::-1]))
        a2 = max(0, first - config.margin_frames)
        b2 = min(n, last + 1 + config.margin_frames)
        if b2 - a2 < config.min_chunk_frames:
            continue
        end = indices[b2] if b2 < n else indices[-1] + 1
        chunks.append(Chunk(indices[a2], end, f"motion_{len(chunks)}"))
        kept += b2 - a2
    return chunks, n - kept


def analysis_gray(rgb: np.ndarray, side: int) -> np.ndarray:
    """A small grey copy (longer side ``side``) of an RGB frame for motion analysis."""
    import cv2

    h, w = rgb.shape[:2]
    scale = min(1.0, side / max(h, w))
    small = cv2.resize(
        rgb, (max(8, round(w * scale)), max(8, round(h * scale))), interpolation=cv2.INTER_AREA
    )
    return cv2.cvtColor(small, cv2.COLOR_RGB2GRAY)
