"""Trace-overlay previews of forged samples (PNG), drawn with :mod:`tracegen.viz.overlay`."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tracegen.forge.writer import ForgedSample, iter_samples


def sample_motion(sample: ForgedSample) -> float:
    """The largest 2D path length (image fractions) of any point of the sample's trace."""
    return float(np.abs(sample.trace.increments()[..., :2]).sum(axis=1).max())


def write_previews(
    dataset: str | Path, out_dir: str | Path, count: int = 8, per_episode: int = 2
) -> list[Path]:
    """Overlay PNGs of up to ``count`` samples (at most ``per_episode`` each, most motion first)."""
    from tracegen.viz.overlay import save_overlay

    out_dir = Path(out_dir)
    chosen: dict[str, list[tuple[float, ForgedSample]]] = {}
    for sample in iter_samples(dataset):
        bucket = chosen.setdefault(sample.episode_id, [])
        bucket.append((sample_motion(sample), sample))
        bucket.sort(key=lambda item: -item[0])
        del bucket[per_episode:]
    picks = sorted((item for items in chosen.values() for item in items), key=lambda item: -item[0])[:count]
    paths = []
    for _, sample in picks:
        kind = "3D" if sample.trace.has_depth else "2D"
        title = f"{sample.sample_id}  {kind}  {sample.trace.num_valid} steps  {sample.instructions[0][:60]}"
        path = out_dir / (sample.sample_id.replace("/", "_") + ".png")
        paths.append(save_overlay(path, sample.rgb, sample.trace, title=title))
    return paths
