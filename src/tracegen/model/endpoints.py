"""Where each trace point ends, as a distribution over image cells: a classification the decoder reads.

A regressor of positions is pulled to the mean of what it has seen (predicted traces "stop short of the
goal"). :class:`EndpointHead` instead scores, for every query point n, every cell c of a pixel feature
grid: logit(n, c) = q_n · k_c / sqrt(d) - s_n |c - p_n|² (cells²), with q_n from the features under the
point and the instruction, k_c from the image at the cell and its position, and a "stay" strength
s_n >= 0 that lets a static point keep its own cell; with ``follow`` also - f_n |c - (p_n + lead)|², a
strength f_n >= 0 of "moves with the lead" (lead: the displacement from keypoint 1 to keypoint 0, where
the end-effector starts and ends), so a point on the gripper need not find its own end cell. Trained
with :func:`tracegen.model.keypoints.heatmap_divergence` against where the point's training trace ends;
the expected end (soft-argmax) and the depth step to it enter the point's local condition, so the
decoder only has to draw the path there.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import nn

from tracegen.model.keypoints import cell_centres, fourier_features, squared_cell_distance

ENDPOINT_CHANNELS = 3
"""Per query point in the local condition: du, dv (image fractions) and dz (metres) to its expected end."""


class Endpoints(NamedTuple):
    """positions (B, N, 2): expected end per query point (u/W, v/H); logits (B, N, grid²) over cells."""

    positions: torch.Tensor
    logits: torch.Tensor


class EndpointHead(nn.Module):
    """(point features (B, N, P), query points (B, N, 2), cell features (B, grid², C)) -> Endpoints."""

    def __init__(
        self,
        point_dim: int,
        cell_dim: int,
        grid: int,
        dim: int,
        num_frequencies: int,
        follow: bool = False,
        key_position: bool = True,
    ) -> None:
        super().__init__()
        self.key_position = key_position
        self.num_frequencies = num_frequencies
        self.dim = dim
        code = 2 + 4 * num_frequencies
        width = point_dim + code
        self.query = nn.Sequential(nn.LayerNorm(width), nn.Linear(width, dim), nn.GELU())
        self.q_out = nn.Linear(dim, dim)
        self.stay = nn.Linear(dim, 1)
        self.follow = nn.Linear(dim, 1) if follow else None
        key_in = cell_dim + (code if key_position else 0)
        self.key = nn.Sequential(nn.LayerNorm(key_in), nn.Linear(key_in, dim))
        self.register_buffer("centres", cell_centres(grid), persistent=False)
        self.grid = grid

    def forward(
        self,
        points: torch.Tensor,
        query_xy: torch.Tensor,
        cells: torch.Tensor,
        lead: torch.Tensor | None = None,
    ) -> Endpoints:
        """``lead`` (B, 2): the lead's displacement in image fractions (needed with ``follow``)."""
        if self.follow is not None and lead is None:
            raise ValueError("EndpointHead: a head with `follow` needs the lead displacement")
        with torch.autocast(points.device.type, enabled=False):  # logits of up to ~grid² need fp32
            lead = None if lead is None else lead.float()
            return self._forward(points.float(), query_xy.float(), cells.float(), lead)

    def _forward(
        self, points: torch.Tensor, query_xy: torch.Tensor, cells: torch.Tensor, lead: torch.Tensor | None
    ) -> Endpoints:
        f = self.num_frequencies
        h = self.query(torch.cat([points.float(), fourier_features(query_xy, f)], dim=-1))
        q = self.q_out(h)  # (B, N, d)
        b = cells.shape[0]
        if self.key_position:
            pos = fourier_features(self.centres, f)[None].expand(b, -1, -1)
            k = self.key(torch.cat([cells.float(), pos], dim=-1))  # (B, C, d)
        else:  # appearance only: the same cell content scores the same anywhere in the image
            k = self.key(cells.float())
        with torch.no_grad():  # the query grid is fixed
            d2 = squared_cell_distance(query_xy, self.centres, self.grid)  # (B, N, C)
        stay = nn.functional.softplus(self.stay(h))  # (B, N, 1)
        logits = q @ k.transpose(1, 2).contiguous() / math.sqrt(self.dim) - stay * d2
        if self.follow is not None and lead is not None:
            # the lead is where the gripper goes: a prior, not a target the head may move
            with torch.no_grad():
                d2_follow = squared_cell_distance(query_xy + lead[:, None], self.centres, self.grid)
            logits = logits - nn.functional.softplus(self.follow(h)) * d2_follow
        probs = logits.softmax(dim=-1)
        positions = (probs.reshape(-1, probs.shape[-1]) @ self.centres).reshape(*probs.shape[:-1], 2)
        return Endpoints(positions, logits)
