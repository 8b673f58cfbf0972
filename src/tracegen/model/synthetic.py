"""Synthetic observation-trace-instruction batches for smoke tests, overfit checks and benchmarks.

Each sample is a grey scene (depth: a plane) with one coloured block (nearer than the plane); the
instruction names the block's colour and a direction, and the trace moves every grid point on the
block that way at constant speed for a random number of valid steps (the rest stay still), lifting it
slightly towards the camera. Traces follow the tracegen convention (u/W, v/H, z metres).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from tracegen.model.preprocessing import grid_fractions
from tracegen.trace import TraceSpec

COLOURS = {"red": (0.9, 0.1, 0.1), "green": (0.1, 0.8, 0.2), "blue": (0.1, 0.2, 0.9)}
DIRECTIONS = {"left": (-1.0, 0.0), "right": (1.0, 0.0), "up": (0.0, -1.0), "down": (0.0, 1.0)}


@dataclass(frozen=True)
class SyntheticSpec:
    """Scene and motion parameters.

    height, width: image size (px). speed: per-step motion (image fraction). lift: per-step z change (m).
    plane_depth / block_depth: metres. block: block side (image fraction). min_valid: fewest valid steps.
    """

    height: int = 64
    width: int = 64
    speed: float = 0.02
    lift: float = -0.005
    plane_depth: float = 1.0
    block_depth: float = 0.9
    block: float = 0.3
    min_valid: int = 8


def synthetic_batch(
    batch_size: int,
    trace: TraceSpec | None = None,
    spec: SyntheticSpec | None = None,
    seed: int = 0,
) -> dict[str, object]:
    """A batch dict (see ``tracegen.model.batch``) of ``batch_size`` synthetic samples."""
    trace = trace or TraceSpec()
    spec = spec or SyntheticSpec()
    gen = torch.Generator().manual_seed(seed)
    h, w, g, s = spec.height, spec.width, trace.grid_size, trace.num_steps
    grid = grid_fractions(h, w, g)  # (N, 2)
    images, depths, uvzs, valids, texts = [], [], [], [], []
    colours, directions = list(COLOURS), list(DIRECTIONS)
    for _ in range(batch_size):
        colour = colours[int(torch.randint(len(colours), (1,), generator=gen))]
        direction = directions[int(torch.randint(len(directions), (1,), generator=gen))]
        x0, y0 = (torch.rand(2, generator=gen) * (1.0 - spec.block)).tolist()
        image = torch.full((3, h, w), 0.5)
        depth = torch.full((1, h, w), spec.plane_depth)
        r0, r1 = round(y0 * h), round((y0 + spec.block) * h)
        c0, c1 = round(x0 * w), round((x0 + spec.block) * w)
        image[:, r0:r1, c0:c1] = torch.tensor(COLOURS[colour])[:, None, None]
        depth[:, r0:r1, c0:c1] = spec.block_depth
        on_block = (grid[:, 0] * w >= c0 - 0.5) & (grid[:, 0] * w < c1 - 0.5)
        on_block &= (grid[:, 1] * h >= r0 - 0.5) & (grid[:, 1] * h < r1 - 0.5)
        num_valid = int(torch.randint(spec.min_valid, s + 1, (1,), generator=gen))
        moving_steps = torch.clamp(torch.arange(s, dtype=torch.float32), max=num_valid - 1)  # (S,)
        du, dv = DIRECTIONS[direction]
        step = torch.tensor([du * spec.speed, dv * spec.speed, spec.lift])
        z0 = torch.where(on_block, spec.block_depth, spec.plane_depth)
        start = torch.cat([grid, z0[:, None]], dim=-1)  # (N, 3)
        motion = on_block[:, None, None].float() * moving_steps[None, :, None] * step  # (N, S, 3)
        images.append(image)
        depths.append(depth)
        uvzs.append(start[:, None, :] + motion)
        valids.append(torch.arange(s) < num_valid)
        texts.append(f"move the {colour} block {direction}")
    uvz = torch.stack(uvzs)
    return {
        "image": torch.stack(images),
        "depth": torch.stack(depths),
        "has_depth": torch.ones(batch_size, dtype=torch.bool),
        "instruction": texts,
        "uvz": uvz,
        "valid": torch.stack(valids),
        "visible": torch.ones(uvz.shape[:3], dtype=torch.bool),
    }


def average_displacement_error(pred: torch.Tensor, target: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Mean Euclidean (u, v) error over points and valid future steps, per sample.

    pred, target (B, N, L+1, 3) or pred (B, K, N, L+1, 3) (then averaged over K); valid (B, L+1).
    """
    if pred.dim() == 5:
        return torch.stack(
            [average_displacement_error(pred[:, k], target, valid) for k in range(pred.shape[1])]
        ).mean(0)
    err = (pred[..., :2] - target[..., :2]).norm(dim=-1)  # (B, N, S)
    m = valid.clone()
    m[:, 0] = False
    m = m[:, None, :].expand_as(err).float()
    return (err * m).sum((1, 2)) / m.sum((1, 2)).clamp_min(1)
