"""Small procedural forged datasets (``docs/data-format.md`` §3) for tests and training benchmarks.

A scene is a plain table seen from above (depth ~1 m) with two coloured blocks and a target marker.
The instruction names one block; the trace moves the grid points on that block in a straight line to the
marker (speed-retargeted: the fastest points move ``retarget_interval`` per step), everything else stays.
Knowing *which* block moves needs the instruction, *where* it goes needs the image: a model must use both.
``variant`` changes the look (background, marker shape) so that a "new domain" for warm-up experiments
can be made from the same task.
"""

from __future__ import annotations

import io
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tracegen.config import to_dict
from tracegen.dataset_format import FORMAT_NAME
from tracegen.errors import InputError
from tracegen.geometry import intrinsics_from_fov
from tracegen.io import atomic_path, atomic_write_text
from tracegen.trace import TraceMeta, TraceSpec, query_grid

COLORS = {"red": (220, 40, 40), "blue": (40, 70, 220), "yellow": (230, 200, 30), "green": (40, 170, 60)}
TABLE_DEPTH_M = 1.0
BLOCK_HEIGHT_M = 0.05


@dataclass(frozen=True)
class SyntheticConfig:
    """Scene generator settings. ``variant`` 0: pretraining look; 1: warm-up look (new colours, ring)."""

    image_size: int = 64
    block_size: int = 14
    queries_per_episode: int = 3
    fov_rad: float = 1.0
    variant: int = 0
    static_fraction: float = 0.0


def _png(array: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(array).save(buf, format="PNG")
    return buf.getvalue()


def _render(
    cfg: SyntheticConfig, rng: np.random.Generator, blocks: dict[str, np.ndarray], target: np.ndarray
):
    s = cfg.image_size
    base = np.array([200, 190, 170] if cfg.variant == 0 else [120, 140, 160], np.float64)
    image = np.clip(base + rng.normal(0, 6, (s, s, 3)), 0, 255)
    depth = np.full((s, s), TABLE_DEPTH_M, np.float32)
    yy, xx = np.mgrid[0:s, 0:s]
    r = cfg.block_size / 2
    dist = np.hypot(xx - target[0], yy - target[1])
    marker = (dist < r * 0.9) if cfg.variant == 0 else ((dist < r) & (dist > r * 0.5))
    image[marker] = COLORS["green"]
    for name, centre in blocks.items():
        mask = (np.abs(xx - centre[0]) <= r) & (np.abs(yy - centre[1]) <= r)
        image[mask] = COLORS[name]
        depth[mask] = TABLE_DEPTH_M - BLOCK_HEIGHT_M
    return image.astype(np.uint8), depth


def make_episode(
    cfg: SyntheticConfig, spec: TraceSpec, rng: np.random.Generator, episode_id: str
) -> list[dict[str, Any]]:
    """Rows (forged schema) of one episode: ``queries_per_episode`` query frames along one block push."""
    s = cfg.image_size
    names = ["red", "blue"] if cfg.variant == 0 else ["yellow", "blue"]
    margin = cfg.block_size / 2 + 1
    if s - 2 * margin < cfg.block_size * 1.5:
        raise InputError(f"synthetic: image_size {s} is too small for block_size {cfg.block_size}")

    def draw(far_from: np.ndarray, distance: float) -> np.ndarray:
        best = rng.uniform(margin, s - margin, 2)
        for _ in range(100):  # rejection sampling; keep the farthest candidate if none qualifies
            candidate = rng.uniform(margin, s - margin, 2)
            if np.linalg.norm(candidate - far_from) > np.linalg.norm(best - far_from):
                best = candidate
            if np.linalg.norm(best - far_from) >= distance:
                break
        return best

    first = rng.uniform(margin, s - margin, 2)
    pos = {names[0]: first, names[1]: draw(first, cfg.block_size * 1.6)}
    mover = names[int(rng.integers(2))]
    target = draw(pos[mover], 0.4 * s)
    static = rng.random() < cfg.static_fraction
    if static:
        target = pos[mover].copy()
    K = intrinsics_from_fov(s, s, cfg.fov_rad)
    grid = query_grid(s, s, spec.grid_size)  # (N, 2) pixels
    rows = []
    for q in range(cfg.queries_per_episode):
        progress = q / max(cfg.queries_per_episode, 1) * 0.5
        blocks = dict(pos)
        start = pos[mover] + progress * (target - pos[mover])
        blocks[mover] = start
        image, depth = _render(cfg, rng, blocks, target)
        r = cfg.block_size / 2
        on_block = (np.abs(grid[:, 0] - start[0]) <= r) & (np.abs(grid[:, 1] - start[1]) <= r)
        delta = (target - start) / s  # image fractions
        length = float(np.linalg.norm(delta))
        num_valid = min(int(np.floor(length / spec.retarget_interval + 1e-6)) + 1, spec.num_steps)
        steps = np.arange(spec.num_steps)
        frac = np.minimum(steps, num_valid - 1) * spec.retarget_interval / max(length, 1e-9)
        frac = np.clip(frac, 0.0, 1.0) if length > 0 else np.zeros_like(frac, dtype=np.float64)
        uv = np.repeat((grid / s)[:, None, :], spec.num_steps, axis=1)
        uv[on_block] += frac[None, :, None] * delta[None, None, :]
        z = np.where(on_block, TABLE_DEPTH_M - BLOCK_HEIGHT_M, TABLE_DEPTH_M)[:, None].repeat(
            spec.num_steps, 1
        )
        uvz = np.concatenate([uv, z[..., None]], axis=-1).astype(np.float32)
        valid = steps < num_valid
        visible = np.ones((spec.num_points, spec.num_steps), bool)
        other = next(n for n in names if n != mover)
        instructions = [
            f"Push the {mover} block onto the green marker.",
            f"Put the gripper behind the {mover} block, then slide it to the green marker, "
            f"leaving the {other} one.",
            f"Could you move the {mover} block to the green spot?",
        ]
        meta = TraceMeta(
            image_size=(s, s), query_frame=q, source="synthetic", episode=episode_id, embodiment="sim"
        )
        rows.append(
            {
                "sample_id": f"{episode_id}/{q:06d}",
                "episode_id": episode_id,
                "source": f"synthetic-v{cfg.variant}",
                "embodiment": "sim",
                "query_frame": q,
                "image_png": _png(image),
                "depth_png": _png(np.round(depth * 1000).astype(np.uint16)),
                "width": s,
                "height": s,
                "K": [float(x) for x in np.asarray(K).reshape(-1)],
                "num_points": spec.num_points,
                "num_steps": spec.num_steps,
                "uvz": uvz.reshape(-1).tolist(),
                "valid": valid.tolist(),
                "visible": visible.reshape(-1).tolist(),
                "has_depth": True,
                "instructions": instructions,
                "meta_json": json.dumps(meta.to_json()),
            }
        )
    return rows


def forged_schema():
    """The Arrow schema of a forged shard (``docs/data-format.md`` §3)."""
    import pyarrow as pa

    return pa.schema(
        [
            ("sample_id", pa.string()),
            ("episode_id", pa.string()),
            ("source", pa.string()),
            ("embodiment", pa.string()),
            ("query_frame", pa.int32()),
            ("image_png", pa.binary()),
            ("depth_png", pa.binary()),
            ("width", pa.int32()),
            ("height", pa.int32()),
            ("K", pa.list_(pa.float64())),
            ("num_points", pa.int32()),
            ("num_steps", pa.int32()),
            ("uvz", pa.list_(pa.float32())),
            ("valid", pa.list_(pa.bool_())),
            ("visible", pa.list_(pa.bool_())),
            ("has_depth", pa.bool_()),
            ("instructions", pa.list_(pa.string())),
            ("meta_json", pa.string()),
        ]
    )


def write_forged(
    root: str | Path, rows: list[dict[str, Any]], spec: TraceSpec, rows_per_shard: int = 256
) -> Path:
    """Write rows as a forged dataset (shards + ``dataset.json``), each file atomically. Returns ``root``."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    if not rows:
        raise InputError(f"{root}: no rows to write")
    root = Path(root)
    schema = forged_schema()
    shards = []
    for k, start in enumerate(range(0, len(rows), rows_per_shard)):
        chunk = rows[start : start + rows_per_shard]
        name = f"shards/part-{k:05d}.parquet"
        table = pa.Table.from_pylist(chunk, schema=schema)
        with atomic_path(root / name) as tmp:
            pq.write_table(table, tmp, row_group_size=64)
        shards.append(
            {"file": name, "rows": len(chunk), "episodes": sorted({r["episode_id"] for r in chunk})}
        )
    card = {
        "format": FORMAT_NAME,
        "schema_version": 1,
        "trace_spec": to_dict(spec),
        "sources": [{"name": "synthetic", "path": "", "kind": "sim"}],
        "counts": {"episodes": len({r["episode_id"] for r in rows}), "samples": len(rows), "skipped": {}},
        "shards": shards,
        "created_by": "tracegen.train.synthetic",
        "forge_config": {},
    }
    atomic_write_text(root / "dataset.json", json.dumps(card, indent=2) + "\n")
    return root


def make_dataset(
    root: str | Path,
    num_episodes: int,
    spec: TraceSpec | None = None,
    config: SyntheticConfig | None = None,
    seed: int = 0,
    prefix: str = "ep",
) -> Path:
    """Generate and write ``num_episodes`` synthetic episodes."""
    spec = spec or TraceSpec()
    config = config or SyntheticConfig()
    rng = np.random.default_rng(seed)
    rows: list[dict[str, Any]] = []
    for e in range(num_episodes):
        rows.extend(make_episode(config, spec, rng, f"{prefix}{e:05d}"))
    return write_forged(root, rows, spec)
