"""Spatial soft-argmax keypoints: *where* things are in the image, as coordinates the decoder can use.

A trace says where points go; the place they go to (a region, a box, a cloth corner) is somewhere else in
the image. Joint attention can find it only through position codes unrelated to the trace tokens'.
:class:`SpatialKeypoints` computes K softmax attention maps over a feature grid (the fused visual tokens,
or a shallow :class:`PixelKeypointNet` on the RGB-D pixels at a finer grid) (Levine et
al. 2016, "End-to-End Training of Deep Visuomotor Policies"; robomimic's ``SpatialSoftmax``) and returns
each map's expected position (u/W, v/H) and the features it attends to. TraceGen appends one condition
token per keypoint (its Fourier-coded position and features) and gives every trace token the offsets
from its query point to each keypoint in its local condition (du, dv and, from the depth image, dz), so
"move to that place" is a difference of two inputs the network already has. With supervision the maps
are told where the moving points of the training traces end and start (:func:`heatmap_divergence`).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import nn

from tracegen.model.encoders import token_grid

KEYPOINT_INIT_TEMPERATURE = 0.25
"""Softmax temperature of the keypoint maps at initialisation (logits of unit scale after a LayerNorm)."""


class Keypoints(NamedTuple):
    """positions (B, K, 2) in image fractions (u/W, v/H); logits (B, K, grid²) of their attention maps."""

    positions: torch.Tensor
    logits: torch.Tensor


KEYPOINT_OFFSET_CHANNELS = 3
"""Per keypoint in the local condition: du, dv (image fractions) and dz (metres) from the query point."""


def fourier_features(xy: torch.Tensor, num_frequencies: int) -> torch.Tensor:
    """(..., 2) positions in image fractions -> (..., 2 + 4 F): xy, sin and cos of 2^k pi xy, k < F."""
    freqs = (2.0 ** torch.arange(num_frequencies, device=xy.device, dtype=torch.float32)) * math.pi
    angles = xy.float()[..., None] * freqs  # (..., 2, F)
    return torch.cat([xy.float(), angles.sin().flatten(-2), angles.cos().flatten(-2)], dim=-1)


def cell_centres(grid: int) -> torch.Tensor:
    """(grid², 2) centres of a grid x grid token map in image fractions (u/W, v/H), row-major."""
    c = (torch.arange(grid, dtype=torch.float32) + 0.5) / grid
    v, u = torch.meshgrid(c, c, indexing="ij")
    return torch.stack([u.reshape(-1), v.reshape(-1)], dim=-1)


class PixelKeypointNet(nn.Module):
    """RGB-D (B, 5, H, W) (RGB, depth metres, validity) -> a shallow feature map (B, grid², channels).

    ``layers`` 3x3 convolutions at ``grid`` x ``grid`` (the image is resized to it first), the first two
    plain and every further one dilated twice the last (2, 4, ...): enough to tell a colour or a depth
    edge, which is what a place to go to is in table-top scenes, and it learns in far fewer steps than the
    deep visual stream the keypoints could otherwise read; the dilated layers let a cell see the region
    a few cells away (the gripper ends *above* the region it places on).
    """

    def __init__(self, grid: int, channels: int, layers: int = 2) -> None:
        super().__init__()
        self.grid = grid
        convs: list[nn.Module] = [nn.Conv2d(5, channels, 3, padding=1), nn.GELU()]
        for i in range(1, layers):
            dilation = 2 ** max(i - 1, 0)
            convs += [nn.Conv2d(channels, channels, 3, padding=dilation, dilation=dilation), nn.GELU()]
        self.net = nn.Sequential(*convs)

    def forward(self, pixels: torch.Tensor) -> torch.Tensor:
        x = nn.functional.interpolate(pixels.float(), size=(self.grid, self.grid), mode="area")
        return self.net(x).flatten(2).transpose(1, 2)


class SpatialKeypoints(nn.Module):
    """(B, grid², dim) visual tokens -> keypoint positions (B, K, 2), condition tokens (B, K, width) and
    the attention maps' logits (B, K, grid²)."""

    def __init__(
        self,
        dim: int,
        grid: int,
        num_keypoints: int,
        width: int,
        num_frequencies: int,
        temperature: float = KEYPOINT_INIT_TEMPERATURE,
    ) -> None:
        super().__init__()
        self.num_keypoints = num_keypoints
        self.num_frequencies = num_frequencies
        self.norm = nn.LayerNorm(dim)
        self.logits = nn.Linear(dim, num_keypoints)
        # learnable inverse temperature: maps must sharpen from uniform to one place within few steps
        self.log_inverse_temperature = nn.Parameter(torch.tensor(math.log(1.0 / temperature)))
        self.proj = nn.Linear(2 + 4 * num_frequencies + dim, width)
        self.register_buffer("centres", cell_centres(grid), persistent=False)

    def forward(self, tokens: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        logits = (self.logits(self.norm(tokens)).float() * self.log_inverse_temperature.exp()).transpose(1, 2)
        attention = logits.softmax(dim=-1)  # (B, K, n), sums to 1
        xy = attention @ self.centres  # (B, K, 2)
        features = attention @ tokens.float()  # (B, K, dim)
        code = torch.cat([fourier_features(xy, self.num_frequencies), features], dim=-1)
        return xy, self.proj(code), logits


def squared_cell_distance(places: torch.Tensor, centres: torch.Tensor, grid: int) -> torch.Tensor:
    """(..., 2) places and (C, 2) cell centres, both in image fractions -> (..., C) squared distances
    in cells (as |a|² + |b|² - 2 a·b in one matrix product: no (..., C, 2) intermediate)."""
    flat = places.float().reshape(-1, 2)
    d2 = flat.pow(2).sum(-1, keepdim=True) + centres.pow(2).sum(-1) - 2.0 * (flat @ centres.T)
    return (d2.clamp_min(0.0) * grid**2).reshape(*places.shape[:-1], centres.shape[0])


def heatmap_divergence(logits: torch.Tensor, place: torch.Tensor, sigma_cells: float) -> torch.Tensor:
    """KL(target || softmax(logits)) per map: logits (..., grid²) over a row-major grid, place (..., 2) in
    image fractions; the target is a Gaussian of ``sigma_cells`` cells around ``place``, normalised over
    the cells. 0 when the map equals the target. Returns (...)."""
    grid = token_grid(logits.shape[-1])
    with torch.no_grad():  # the target is data
        centres = cell_centres(grid).to(logits.device)
        d2 = squared_cell_distance(place, centres, grid)
        log_target = (-0.5 * d2 / sigma_cells**2).log_softmax(dim=-1)
        target = log_target.exp()
        entropy = (target * log_target).sum(-1)
    return entropy - (target * logits.float().log_softmax(dim=-1)).sum(-1)
