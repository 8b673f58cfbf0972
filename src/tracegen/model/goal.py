"""Where the end-effector goes and where it starts: two heatmaps over the image, found by a convolutional net.

In a table-top window the lead (the gripper and what it holds: the points that travel farthest) starts
somewhere visible and ends over a place the instruction names (a purple square, a box, a dustpan). Both
are *appearance* questions: a net that is translation-equivariant and sees a few centimetres around each
cell answers them on layouts it has never seen, where a regressor or a head with position codes
memorises its training layouts (issue 11, fourth round). :class:`GoalNet` is such a net: a few strided
3x3 convolutions on the RGB-D pixels down to ``grid`` x ``grid``, FiLM from the pooled instruction, dilated
3x3 convolutions for context, and one logit map per place. Its maps are trained alone
(:func:`tracegen.model.keypoints.heatmap_divergence` against where the training trace's lead ends and
starts); the decoder reads the offsets from each query point to the two places, detached, so the trace
loss cannot blur the maps.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import nn

from tracegen.model.keypoints import cell_centres

GOAL_PLACES = 2
"""Places the decoder reads: 0 = where the lead ends (the goal), 1 = where it starts."""

VIA_PLACE = 2
"""Index of the optional third map (``fusion.ee_via``): where the end-effector first comes down."""

GOAL_DILATIONS = (1, 2, 4, 8)
"""Dilations of the context convolutions at the map's resolution (a receptive field of ~30 cells)."""

GOAL_STRIDES = 2
"""Stride-2 convolutions from the input (4 x grid pixels a side) to the map (grid cells a side)."""

GOAL_DEPTH_SCALE_M = 0.05
"""The unit (metres) in which the depth maps' smooth-L1 loss is measured (its quadratic zone: 5 cm)."""

GOAL_WINDOW_CELLS = 2
"""Half-width of the window around a map's best cell over which its position is averaged (cells)."""


class Places(NamedTuple):
    """positions (B, P, 2) in image fractions (u/W, v/H) of the goal, the start (and with a third map the
    via place, :data:`VIA_PLACE`); logits (B, P, grid²);
    with depth maps, depth_maps (B, 2, grid, grid): per cell, how far (metres, along the optical axis) the
    place would lie in front of (negative) or behind the depth image there — the end-effector ends in the
    air, in front of the table it is over."""

    positions: torch.Tensor
    logits: torch.Tensor
    depth_maps: torch.Tensor | None = None


def read_map(maps: torch.Tensor, positions: torch.Tensor) -> torch.Tensor:
    """(B, M, grid, grid) maps read bilinearly at positions (B, M, 2) image fractions, map m at place m
    -> (B, M)."""
    b, m = positions.shape[:2]
    grid = positions.float().reshape(b * m, 1, 1, 2) * 2.0 - 1.0
    out = torch.nn.functional.grid_sample(
        maps.float().reshape(b * m, 1, *maps.shape[-2:]), grid, align_corners=False
    )
    return out.reshape(b, m)


def windowed_soft_argmax(logits: torch.Tensor, grid: int, window: int) -> torch.Tensor:
    """(..., grid²) logits over a row-major grid -> (..., 2) expected cell centre (image fractions) over
    the cells within ``window`` cells (Chebyshev) of the best one: a sharp position even where a map
    spreads some mass over far-away cells."""
    centres = cell_centres(grid).to(logits.device)
    best = centres[logits.argmax(dim=-1)]  # (..., 2)
    near = ((centres - best[..., None, :]).abs() * grid).amax(dim=-1) <= window + 1e-3
    probs = torch.where(near, logits.float(), float("-inf")).softmax(dim=-1)
    return probs @ centres


class GoalNet(nn.Module):
    """(RGB-D pixels (B, 5, H, W), pooled instruction (B, text_dim)) -> :class:`Places`.

    Pixels are RGB in [0, 1], depth in metres (0 = none) and its validity; they are resized to
    ``4 * grid`` a side first, so the maps are ``grid`` x ``grid`` whatever the input size. ``places``:
    maps (:data:`GOAL_PLACES`, or one more for the via place).
    """

    def __init__(
        self, grid: int, channels: int, text_dim: int, depth_maps: bool = False, places: int = GOAL_PLACES
    ) -> None:
        super().__init__()
        self.grid = grid
        self.depth_maps = depth_maps
        layers: list[nn.Module] = [nn.Conv2d(5, channels, 3, padding=1), nn.GELU()]
        for _ in range(GOAL_STRIDES):
            layers += [nn.Conv2d(channels, channels, 3, stride=2, padding=1), nn.GELU()]
        self.stem = nn.Sequential(*layers)
        self.film = nn.Linear(text_dim, 2 * channels)
        nn.init.zeros_(self.film.weight)
        nn.init.zeros_(self.film.bias)
        context: list[nn.Module] = []
        for d in GOAL_DILATIONS:
            context += [nn.Conv2d(channels, channels, 3, padding=d, dilation=d), nn.GELU()]
        self.context = nn.Sequential(*context)
        self.out = nn.Conv2d(channels, places, 1)
        # Depth maps read the heatmaps' features, detached: their regression loss must not reshape the
        # features that find the places (measured: trained through them, the goal place went 2.2 -> 19.5 px).
        self.depth_out = nn.Conv2d(channels, GOAL_PLACES, 1) if depth_maps else None

    def forward(self, pixels: torch.Tensor, instruction: torch.Tensor) -> Places:
        side = self.grid * 2**GOAL_STRIDES
        x = nn.functional.interpolate(pixels.float(), size=(side, side), mode="area")
        h = self.stem(x)
        scale, shift = self.film(instruction.to(h.dtype)).chunk(2, dim=-1)
        h = h * (1.0 + scale[..., None, None]) + shift[..., None, None]
        features = self.context(h)
        logits = self.out(features).float().flatten(2)  # (B, P, grid²)
        with torch.no_grad():
            positions = windowed_soft_argmax(logits, self.grid, GOAL_WINDOW_CELLS)
        depth_maps = None if self.depth_out is None else self.depth_out(features.detach()).float()
        return Places(positions, logits, depth_maps)


class LeadPrior(nn.Module):
    """Moves the points that go with the lead by the goal net's displacement: an additive prior on the
    predicted clean trace, so "carry this to the goal" is an output the decoder corrects, not a mapping
    it has to discover (it did not: given the offsets only, a swap of the places between samples moved
    its traces by ~1 px).

    prior (B, N, L, 3) = gate_n * profile_l * (du, dv, w_z dz), in the normalised target units: gate_n in
    (0, 1) from the point's local condition (is it on the gripper or what it holds?), profile_l a learned
    monotone schedule from 0 to 1 at the last step, (du, dv, dz) the step from the start place to the goal
    place divided by the target scale, and w_z a learned gain (0 at first when dz is the depth image's
    difference between the places — the depth under the goal place is the table's, not where the gripper
    ends — and 1 when the goal net's depth maps say where in depth the places are).
    """

    def __init__(self, local_dim: int, steps: int, hidden: int, z_gain: float = 0.0) -> None:
        super().__init__()
        self.gate = nn.Sequential(
            nn.LayerNorm(local_dim), nn.Linear(local_dim, hidden), nn.GELU(), nn.Linear(hidden, 1)
        )
        self.profile_logits = nn.Parameter(torch.zeros(steps))
        self.z_gain = nn.Parameter(torch.full((), float(z_gain)))

    def profile(self) -> torch.Tensor:
        """(L,) the share of the displacement reached at each output step: increasing, last = 1."""
        return self.profile_logits.float().softmax(dim=0).cumsum(dim=0)

    def forward(
        self, local: torch.Tensor, step: torch.Tensor, path: torch.Tensor | None = None
    ) -> torch.Tensor:
        """local (B, N, D), step (B, 3) normalised goal - start -> prior (B, N, L, 3). With ``path``
        (B, L, 3), the end-effector's own predicted displacement from its start (normalised), the gated
        points follow it instead of the straight, scheduled step (``fusion.prior_path="ee_track"``)."""
        gate = torch.sigmoid(self.gate(local.float()))  # (B, N, 1)
        if path is not None:
            return gate[..., None] * path.float()[:, None]
        gain = torch.stack([torch.ones_like(self.z_gain), torch.ones_like(self.z_gain), self.z_gain])
        d = step.float() * gain.float()  # (B, 3)
        return gate[..., None] * self.profile()[None, None, :, None] * d[:, None, None, :]
