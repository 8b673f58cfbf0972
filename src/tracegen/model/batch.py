"""The batch dict every model entry point takes, and its checks (one clear error per problem).

Keys (torch tensors unless noted; B samples, N = G² points, L + 1 steps):
    image        (B, 3, H, W) float32 in [0, 1]
    depth        (B, 1, H, W) float32 metres, 0 = missing; finite and >= 0
    has_depth    (B,) bool; False: the depth stream is replaced by the learned depth-mask token and z
                 is left out of the loss
    instruction  list[str] of length B, none empty
    uvz          (B, N, L+1, 3) float32, the tracegen trace convention (training only)
    valid        (B, L+1) bool per step (training only)
    visible      (B, N, L+1) bool per point (training only)
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch

from tracegen.errors import InputError
from tracegen.trace import TraceSpec

MIN_IMAGE_SIDE = 8
"""Smallest accepted image side in pixels (the query grid and any encoder need a few pixels)."""

OBSERVATION_KEYS = ("image", "depth", "has_depth", "instruction")
TRACE_KEYS = ("uvz", "valid", "visible")


def _tensor(batch: Mapping[str, Any], key: str) -> torch.Tensor:
    if key not in batch:
        raise InputError(f"batch: missing key {key!r}")
    value = batch[key]
    if not isinstance(value, torch.Tensor):
        raise InputError(f"batch[{key!r}]: expected a torch.Tensor, got {type(value).__name__}")
    return value


def check_observation(batch: Mapping[str, Any]) -> int:
    """Check image / depth / has_depth / instruction; returns B."""
    image = _tensor(batch, "image")
    if image.dim() != 4 or image.shape[1] != 3:
        raise InputError(f"batch['image']: expected shape (B, 3, H, W), got {tuple(image.shape)}")
    b, _, h, w = image.shape
    if b < 1 or min(h, w) < MIN_IMAGE_SIDE:
        raise InputError(
            f"batch['image']: expected B >= 1 and H, W >= {MIN_IMAGE_SIDE}, got {tuple(image.shape)}"
        )
    if not image.is_floating_point():
        raise InputError(f"batch['image']: expected float values in [0, 1], got dtype {image.dtype}")
    if not bool(torch.isfinite(image).all()):
        raise InputError("batch['image']: contains NaN or inf")
    lo, hi = float(image.min()), float(image.max())
    if lo < -1e-3 or hi > 1.0 + 1e-3:
        raise InputError(
            f"batch['image']: values must lie in [0, 1] (got [{lo:.3g}, {hi:.3g}]; divide uint8 by 255)"
        )
    depth = _tensor(batch, "depth")
    if tuple(depth.shape) != (b, 1, h, w):
        raise InputError(
            f"batch['depth']: expected shape {(b, 1, h, w)} to match the image, got {tuple(depth.shape)}"
        )
    if not bool(torch.isfinite(depth).all()):
        raise InputError("batch['depth']: contains NaN or inf (use 0 for missing depth)")
    if bool((depth < 0).any()):
        raise InputError("batch['depth']: negative values; depth is metres with 0 = missing")
    has_depth = _tensor(batch, "has_depth")
    if tuple(has_depth.shape) != (b,) or has_depth.dtype != torch.bool:
        raise InputError(
            f"batch['has_depth']: expected a bool tensor of shape ({b},), "
            f"got {has_depth.dtype} {tuple(has_depth.shape)}"
        )
    instruction = batch.get("instruction")
    if not isinstance(instruction, (list, tuple)) or len(instruction) != b:
        raise InputError(f"batch['instruction']: expected a list of {b} strings")
    for i, text in enumerate(instruction):
        if not isinstance(text, str) or not text.strip():
            raise InputError(f"batch['instruction'][{i}]: empty or not a string ({text!r})")
    return b


def check_traces(batch: Mapping[str, Any], spec: TraceSpec) -> None:
    """Check uvz / valid / visible against the trace spec (after :func:`check_observation`)."""
    b = batch["image"].shape[0]
    n, s = spec.num_points, spec.num_steps
    uvz = _tensor(batch, "uvz")
    if tuple(uvz.shape) != (b, n, s, 3):
        raise InputError(
            f"batch['uvz']: expected shape {(b, n, s, 3)} (grid {spec.grid_size}, horizon {spec.horizon}), "
            f"got {tuple(uvz.shape)}"
        )
    valid = _tensor(batch, "valid")
    if tuple(valid.shape) != (b, s) or valid.dtype != torch.bool:
        raise InputError(
            f"batch['valid']: expected a bool tensor of shape {(b, s)}, "
            f"got {valid.dtype} {tuple(valid.shape)}"
        )
    visible = _tensor(batch, "visible")
    if tuple(visible.shape) != (b, n, s) or visible.dtype != torch.bool:
        raise InputError(
            f"batch['visible']: expected a bool tensor of shape {(b, n, s)}, "
            f"got {visible.dtype} {tuple(visible.shape)}"
        )
