"""What the network generates and at what scale: per-point targets from absolute traces and back.

Targets (``FlowConfig.target``), for a trace uvz (B, N, L+1, 3) in (u/W, v/H, z metres):
- ``increments``: uvz[:, :, t] - uvz[:, :, t-1], t = 1..L (the paper);
- ``displacement``: uvz[:, :, t] - uvz[:, :, 0] (an error at one step does not carry into the next).

Both are divided per axis by ``TraceSpec.increment_scale`` and clamped to ``increment_clip``. With
``FlowConfig.normalization = "data"`` that scale comes from :func:`fit_target_scale` on the training set:
the paper's fixed (0.05, 0.05, 0.04) leaves targets with a standard deviation of 0.01-0.1 against unit
noise on table-top data, so nearly all of the loss is spent on denoising and the motion is drowned.
"""

from __future__ import annotations

from collections.abc import Iterable

import torch

from tracegen.errors import InputError

SCALE_FLOOR = (1e-4, 1e-4, 1e-4)
"""Smallest per-axis scale :func:`fit_target_scale` returns (u/W, v/H, metres): an axis that never
moves in the data (z of 2D-only data) must not blow up noise by dividing by ~0."""
OUTLIER_QUANTILE = 0.999
"""Elements beyond this quantile of |target| are left out of the scale (depth jumps at object edges)."""


def raw_targets(
    uvz: torch.Tensor,
    valid: torch.Tensor,
    visible: torch.Tensor,
    has_depth: torch.Tensor,
    target: str = "increments",
    mask_invisible: bool = False,
    hold_end: bool = False,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Unnormalised targets (B, N, L, 3) and the loss mask (B, N, L, 3) bool.

    uvz (B, N, L+1, 3); valid (B, L+1) bool; visible (B, N, L+1) bool; has_depth (B,) bool. A step counts
    when it and its reference step (the previous one, or step 0 for displacements) are valid; z counts
    only with depth; with ``mask_invisible`` both points must also be visible.

    ``hold_end``: the steps after a window's last valid step become that step (the motion has ended, the
    points stay) and count in the loss. A model trained so predicts a trace that is meaningful at every
    step: a sampled trace has no validity mask, and whatever the network makes of masked steps would
    otherwise be executed as motion.
    """
    if target not in ("increments", "displacement"):
        raise InputError(f"flow.target: expected 'increments' or 'displacement', got {target!r}")
    if hold_end:
        uvz, valid, visible = hold_after_end(uvz, valid, visible)
    b, n, _, _ = uvz.shape
    if target == "increments":
        ref_uvz, ref_valid, ref_vis = uvz[:, :, :-1], valid[:, :-1], visible[:, :, :-1]
    else:
        ref_uvz, ref_valid, ref_vis = uvz[:, :, :1], valid[:, :1], visible[:, :, :1]
    step = valid[:, 1:] & ref_valid  # (B, L)
    mask = step[:, None, :, None].expand(b, n, -1, 3).clone()
    mask[..., 2] &= has_depth[:, None, None]
    if mask_invisible:
        mask &= (visible[:, :, 1:] & ref_vis)[..., None]
    return uvz[:, :, 1:] - ref_uvz, mask


def hold_after_end(
    uvz: torch.Tensor, valid: torch.Tensor, visible: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Every step after the last valid one replaced by it: (uvz (B, N, L+1, 3), valid (B, L+1),
    visible (B, N, L+1)); a window with a valid first step becomes valid throughout."""
    steps = torch.arange(valid.shape[1], device=valid.device)
    last = torch.where(valid, steps, torch.zeros_like(steps)).amax(dim=1)  # (B,)
    index = torch.minimum(steps[None], last[:, None])  # (B, L+1)
    b, n = uvz.shape[:2]
    held = torch.gather(uvz, 2, index[:, None, :, None].expand(b, n, -1, uvz.shape[-1]))
    held_vis = torch.gather(visible, 2, index[:, None, :].expand(b, n, -1))
    return held, valid[:, :1].expand_as(valid).clone(), held_vis


def to_absolute(start: torch.Tensor, targets: torch.Tensor, target: str = "increments") -> torch.Tensor:
    """Denormalised targets (B, N, L, 3) + start points (B, N, 3) -> absolute traces (B, N, L+1, 3)."""
    if target == "increments":
        rel = torch.cumsum(targets, dim=2)
    elif target == "displacement":
        rel = targets
    else:
        raise InputError(f"flow.target: expected 'increments' or 'displacement', got {target!r}")
    return torch.cat([start[:, :, None], start[:, :, None] + rel], dim=2)


def moving_points(targets: torch.Tensor, mask: torch.Tensor, threshold: float, target: str) -> torch.Tensor:
    """(B, N) bool: points whose u/v moves more than ``threshold`` (image fractions) from step 0."""
    uv = torch.where(mask[..., :2], targets[..., :2], torch.zeros((), device=targets.device))
    disp = torch.cumsum(uv, dim=2) if target == "increments" else uv
    return torch.linalg.vector_norm(disp, dim=-1).amax(dim=-1) > threshold


def fit_target_scale(
    batches: Iterable[tuple[torch.Tensor, torch.Tensor]],
    floor: tuple[float, float, float] = SCALE_FLOOR,
    quantile: float = OUTLIER_QUANTILE,
) -> tuple[float, float, float]:
    """Robust per-axis scale of targets: the root mean square of every valid element whose magnitude is
    within the ``quantile`` of its axis (outliers left out), at least ``floor``.

    batches: (targets (B, N, L, 3), mask (B, N, L, 3) bool) pairs, unnormalised (:func:`raw_targets`).
    """
    values: list[list[torch.Tensor]] = [[], [], []]
    for x, mask in batches:
        for axis in range(3):
            sel = x[..., axis][mask[..., axis]]
            values[axis].append(sel[torch.isfinite(sel)].double().flatten())
    if not values[0]:
        raise InputError("fit_target_scale: no training targets to fit the normalisation on")
    out = []
    for axis in range(3):
        v = torch.cat(values[axis]) if values[axis] else torch.zeros(0, dtype=torch.float64)
        if v.numel() == 0:
            out.append(float(floor[axis]))
            continue
        mag = v.abs()
        if mag.numel() > 1:
            # torch.quantile is limited in size; subsample deterministically when needed
            probe = mag if mag.numel() <= 1_000_000 else mag[:: mag.numel() // 1_000_000 + 1]
            limit = torch.quantile(probe, quantile)
            mag = mag[mag <= limit]
        rms = float(torch.sqrt((mag**2).mean())) if mag.numel() else 0.0
        out.append(max(rms, float(floor[axis])))
    return (out[0], out[1], out[2])


__all__ = ["fit_target_scale", "moving_points", "raw_targets", "to_absolute"]
