"""The authors' released layout as forge input: already-traced samples become triplets without tracking.

The layout and its reading rules live in :mod:`tracegen.released` (shared with training); this module
only turns each sample into a :class:`Trace` of the dataset's spec. The layout stores no visibility,
so every point counts as visible.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tracegen import released
from tracegen.errors import InputError
from tracegen.trace import Trace, TraceMeta, TraceSpec

is_released_episode = released.is_episode
read_instructions = released.read_instructions


@dataclass
class ReleasedSample:
    """One already-traced sample: query image, optional depth, and its trace (None: no valid step)."""

    query_frame: int
    rgb: np.ndarray
    depth: np.ndarray | None
    trace: Trace | None
    num_points: int


def read_released_samples(
    folder: Path, spec: TraceSpec, source: str, episode_id: str
) -> list[ReleasedSample]:
    """All samples of one released episode folder as traces of ``spec.num_steps`` steps."""
    files = released.sample_files(folder)
    if not files:
        raise InputError(f"{folder}: released episode has no samples/*.npz")
    out = []
    for i, path in enumerate(files):
        sample = released.read_sample(path, spec.num_steps)
        h, w = sample.image.shape[:2]
        frame = sample.frame if sample.frame >= 0 else i
        trace = None
        if sample.num_valid > 0:
            meta = TraceMeta(
                image_size=(w, h),
                K=sample.K,
                query_frame=frame,
                source=source,
                episode=episode_id,
                extra={"released_file": path.name},
            )
            trace = Trace(
                uvz=sample.uvz,
                valid=np.arange(spec.num_steps) < sample.num_valid,
                visible=np.ones(sample.uvz.shape[:2], bool),
                has_depth=sample.has_depth,
                meta=meta,
            )
        depth = sample.depth if sample.has_depth else None
        out.append(ReleasedSample(frame, sample.image, depth, trace, sample.uvz.shape[0]))
    return out
