"""Tiny trace-overlay previews of forged samples (PNG), until ``tracegen.viz`` offers its own.

Each track is drawn over its query image from the query point (dot) through its valid steps,
coloured from blue (start) to red (end); invisible steps are drawn thin. Only tracks that move more
than ``min_motion`` (image fraction) are drawn, so static background does not hide the motion.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tracegen.forge.writer import ForgedSample, iter_samples
from tracegen.io import atomic_path

PREVIEW_MIN_SIDE = 384


def draw_overlay(sample: ForgedSample, min_motion: float = 0.01) -> np.ndarray:
    """The sample's query image (upscaled to >= 384 px) with its moving tracks drawn, (H, W, 3) uint8."""
    import cv2

    trace = sample.trace
    rgb = sample.rgb
    h, w = rgb.shape[:2]
    scale = max(1.0, PREVIEW_MIN_SIDE / min(h, w))
    canvas = cv2.resize(rgb, (round(w * scale), round(h * scale)), interpolation=cv2.INTER_LINEAR)
    canvas = cv2.cvtColor(canvas, cv2.COLOR_RGB2BGR)
    steps = max(1, trace.num_valid)
    pix = trace.to_pixels()[:, :steps] * scale
    motion = np.linalg.norm(trace.uvz[:, steps - 1, :2] - trace.uvz[:, 0, :2], axis=-1)
    for n in np.nonzero(motion >= min_motion)[0]:
        for k in range(1, steps):
            a = pix[n, k - 1]
            b = pix[n, k]
            frac = k / max(1, steps - 1)
            color = (int(255 * frac), 64, int(255 * (1 - frac)))[::-1]
            thick = 2 if trace.visible[n, k] else 1
            cv2.line(
                canvas, (round(a[0]), round(a[1])), (round(b[0]), round(b[1])), color, thick, cv2.LINE_AA
            )
    for n in range(trace.num_points):
        p = pix[n, 0]
        cv2.circle(canvas, (round(p[0]), round(p[1])), 2, (255, 255, 255), -1, cv2.LINE_AA)
    label = f"{sample.sample_id}  steps {trace.num_valid}  {'3D' if trace.has_depth else '2D'}"
    cv2.putText(canvas, label, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(canvas, label, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    return cv2.cvtColor(canvas, cv2.COLOR_BGR2RGB)


def write_previews(
    dataset: str | Path, out_dir: str | Path, count: int = 8, per_episode: int = 2
) -> list[Path]:
    """Overlay PNGs of up to ``count`` samples (at most ``per_episode`` each, most motion first)."""
    import cv2

    out_dir = Path(out_dir)
    chosen: dict[str, list[tuple[float, ForgedSample]]] = {}
    for sample in iter_samples(dataset):
        motion = float(np.abs(sample.trace.increments()[..., :2]).sum(axis=1).max())
        bucket = chosen.setdefault(sample.episode_id, [])
        bucket.append((motion, sample))
        bucket.sort(key=lambda item: -item[0])
        del bucket[per_episode:]
    picks = sorted((item for items in chosen.values() for item in items), key=lambda item: -item[0])[:count]
    paths = []
    for _, sample in picks:
        path = out_dir / (sample.sample_id.replace("/", "_") + ".png")
        with atomic_path(path) as tmp:
            cv2.imwrite(str(tmp), cv2.cvtColor(draw_overlay(sample), cv2.COLOR_RGB2BGR))
        paths.append(path)
    return paths
