"""Very many cheap sources for scale tests and benchmarks (``benchmarks/scale.py``, ``tests/forge``).

One small episode of the authors' released layout (``images/`` + ``samples/*.npz``, already traced,
so forging it costs no tracking) is written once and referenced ``count`` times under distinct
episode names: each reference forges to one row, so a run over 10k references exercises the
scheduler, the in-flight bound and the writer at 10k episodes in seconds of compute per thousand.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tracegen.forge.episode import EpisodeRef
from tracegen.trace import query_grid


@dataclass(frozen=True)
class SyntheticSourceConfig:
    """The shared episode: ``grid_size``² points moving ``step_px`` to the right for ``moving_steps``
    of ``steps`` steps on a ``width`` x ``height`` image at ``depth_m`` metres."""

    grid_size: int = 4
    steps: int = 10
    moving_steps: int = 6
    step_px: float = 1.0
    width: int = 50
    height: int = 40
    depth_m: float = 1.0


def write_released_episode(folder: str | Path, config: SyntheticSourceConfig | None = None) -> Path:
    """One released-layout episode with a single sample (see the module docstring); returns ``folder``."""
    import cv2

    cfg = config or SyntheticSourceConfig()
    folder = Path(folder)
    (folder / "images").mkdir(parents=True, exist_ok=True)
    (folder / "samples").mkdir(exist_ok=True)
    cv2.imwrite(str(folder / "images" / "vid_0.png"), np.zeros((cfg.height, cfg.width, 3), np.uint8))
    grid = query_grid(cfg.width, cfg.height, cfg.grid_size)
    traj = np.full((len(grid), cfg.steps, 3), -np.inf, np.float32)
    for k in range(cfg.moving_steps):
        traj[:, k, :2] = grid + np.array([k * cfg.step_px, 0.0])
        traj[:, k, 2] = cfg.depth_m
    np.savez(
        folder / "samples" / "vid_0.npz",
        traj=traj,
        keypoints=grid,
        valid_steps=np.arange(cfg.steps) < cfg.moving_steps,
        frame_index=np.array([0]),
        image_path=np.array("images/vid_0.png"),
    )
    (folder / "three_instructions.json").write_text(
        json.dumps({"instruction_1": "Push it.", "instruction_2": "Push it right.", "instruction_3": "Push."})
    )
    return folder


def synthetic_refs(folder: str | Path, count: int, source: str = "synthetic") -> list[EpisodeRef]:
    """``count`` references to the episode at ``folder``, named ``ep000000``, ``ep000001``, ..."""
    return [EpisodeRef("released", str(folder), source, f"ep{i:06d}") for i in range(count)]
