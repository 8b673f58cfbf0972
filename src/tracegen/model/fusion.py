"""Prismatic-style fusion: visual streams concatenated along features per patch -> one Linear to the model
width; the instruction tokens (LayerNorm'd, projected if their width differs) are appended along the sequence.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from tracegen.model.encoders import token_grid


def resample_tokens(tokens: torch.Tensor, grid: int) -> torch.Tensor:
    """(B, g², d) tokens on a g x g grid -> (B, grid², d) by bilinear resampling (identity if g == grid)."""
    b, n, d = tokens.shape
    side = token_grid(n)
    if side == grid:
        return tokens
    img = tokens.transpose(1, 2).reshape(b, d, side, side)
    img = F.interpolate(img.float(), size=(grid, grid), mode="bilinear", align_corners=False).to(tokens.dtype)
    return img.flatten(2).transpose(1, 2)


class PrismaticFusion(nn.Module):
    """(visual streams [(B, n_i, d_i)], text (B, T, d_t)) -> condition tokens (B, n + T, width).

    All visual streams are brought to the token grid of the first one, concatenated per patch and
    projected by one Linear; text tokens follow along the sequence.
    """

    def __init__(self, visual_dims: list[int], grid: int, text_dim: int, width: int) -> None:
        super().__init__()
        self.grid = grid
        self.visual_proj = nn.Linear(sum(visual_dims), width)
        self.text_proj: nn.Module = nn.Identity() if text_dim == width else nn.Linear(text_dim, width)

    @property
    def num_visual_tokens(self) -> int:
        return self.grid * self.grid

    def forward(self, visual: list[torch.Tensor], text: torch.Tensor) -> torch.Tensor:
        fused = torch.cat([resample_tokens(v, self.grid) for v in visual], dim=-1)
        return torch.cat([self.visual_proj(fused), self.text_proj(text)], dim=1)
