"""tracegen export lerobot on 2D-only traces (RGB video sources): no depth feature, K recorded as absent."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tracegen.errors import InputError
from tracegen.export import export_lerobot, read_lerobot_traces
from tracegen.export.lerobot import DEPTH_KEY, K_KEY
from tracegen.forge.writer import DatasetWriter, make_row
from tracegen.trace import Trace, TraceMeta, TraceSpec, query_grid

SPEC = TraceSpec(grid_size=4, horizon=4)


def _trace(width: int, height: int, query_frame: int, seed: int) -> Trace:
    rng = np.random.default_rng(seed)
    grid = query_grid(width, height, SPEC.grid_size)  # (N, 2) pixels
    steps = np.cumsum(rng.normal(0.0, 1.0, (len(grid), SPEC.num_steps, 2)), axis=1)
    steps[:, 0] = 0.0
    meta = TraceMeta(image_size=(width, height), query_frame=query_frame, extra={"fps": 10.0})
    return Trace.from_pixels(grid[:, None] + steps, None, meta)


def _dataset(root, width=32, height=24):
    writer = DatasetWriter(root, SPEC)
    rng = np.random.default_rng(0)
    for e in range(2):
        rows = []
        for q in (0, 5, 10):
            rgb = rng.integers(0, 255, (height, width, 3), dtype=np.uint8)
            trace = _trace(width, height, q, seed=10 * e + q)
            rows.append(make_row(trace, rgb, None, ["wave the hand"], f"vid.ep{e}", "vid", "human"))
        writer.add(f"vid.ep{e}", rows)
    writer.close()
    return root


def test_2d_dataset_exports_without_depth_and_with_absent_K(tmp_path):
    src = _dataset(tmp_path / "forged")
    summary = export_lerobot(src, tmp_path / "out")
    info = json.loads((tmp_path / "out" / "meta" / "info.json").read_text())
    assert DEPTH_KEY not in info["features"] and K_KEY in info["features"]
    assert summary.fps == 2 and info["robot_type"] == "human"  # 10 fps sampled, a query every 5 frames
    traces = [t for _, _, t in read_lerobot_traces(tmp_path / "out")]
    assert len(traces) == 6 and all(not t.has_depth and t.meta.K is None for t in traces)


def test_odd_image_sizes_are_refused_before_writing(tmp_path):
    src = _dataset(tmp_path / "forged", width=33, height=24)
    with pytest.raises(InputError, match="even sizes"):
        export_lerobot(src, tmp_path / "out")
    assert not (tmp_path / "out").exists()
