"""Image and depth preprocessing in plain torch (torchvision is not available beside torch 2.13 here).

All functions take batched tensors and keep the device; constants come from the encoder config.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from tracegen.model.config import ImageEncoderConfig


def resize_rgb(image: torch.Tensor, size: int, mode: str = "bicubic") -> torch.Tensor:
    """(B, 3, H, W) in [0, 1] -> (B, 3, size, size), antialiased when shrinking, clamped to [0, 1]."""
    if image.shape[-2:] == (size, size):
        return image
    out = F.interpolate(image.float(), size=(size, size), mode=mode, align_corners=False, antialias=True)
    return out.clamp(0.0, 1.0)


def normalize_rgb(image: torch.Tensor, mean: tuple[float, ...], std: tuple[float, ...]) -> torch.Tensor:
    """Per-channel (x - mean) / std of (B, 3, H, W)."""
    m = torch.as_tensor(mean, dtype=image.dtype, device=image.device).view(1, -1, 1, 1)
    s = torch.as_tensor(std, dtype=image.dtype, device=image.device).view(1, -1, 1, 1)
    return (image - m) / s


def resize_depth(depth: torch.Tensor, size: int) -> torch.Tensor:
    """(B, 1, H, W) metres -> (B, 1, size, size) by nearest-exact sampling (holes stay 0, no blending)."""
    if depth.shape[-2:] == (size, size):
        return depth.float()
    return F.interpolate(depth.float(), size=(size, size), mode="nearest-exact")


def preprocess(x: torch.Tensor, cfg: ImageEncoderConfig) -> torch.Tensor:
    """What the stream's backbone (or depth stem) receives.

    RGB (B, 3, H, W) in [0, 1]: resize, then mean/std normalisation.
    Depth (B, 1, H, W) metres: nearest resize, clip to [0, depth_max], divide by depth_scale.
    """
    if cfg.modality == "rgb":
        return normalize_rgb(resize_rgb(x, cfg.image_size, cfg.resize), cfg.mean, cfg.std)
    return resize_depth(x, cfg.image_size).clamp(0.0, cfg.depth_max) / cfg.depth_scale


def sample_grid_depth(depth: torch.Tensor, grid_size: int) -> torch.Tensor:
    """Depth (B, 1, H, W) at the query grid pixels, rounded like ``trace.sample_depth_at`` -> (B, G²)."""
    b, _, h, w = depth.shape
    cols = torch.linspace(0.0, w - 1.0, grid_size, device=depth.device).round().long()
    rows = torch.linspace(0.0, h - 1.0, grid_size, device=depth.device).round().long()
    return depth[:, 0][:, rows][:, :, cols].reshape(b, grid_size * grid_size)


def grid_fractions(
    height: int, width: int, grid_size: int, device: torch.device | None = None
) -> torch.Tensor:
    """The query grid as image fractions (u/W, v/H), (G², 2), row-major (v outer), docs/design.md §1."""
    u = torch.linspace(0.0, width - 1.0, grid_size, device=device, dtype=torch.float64) / width
    v = torch.linspace(0.0, height - 1.0, grid_size, device=device, dtype=torch.float64) / height
    vv, uu = torch.meshgrid(v, u, indexing="ij")
    return torch.stack([uu.reshape(-1), vv.reshape(-1)], dim=-1).float()
