"""Which query points move at all: a per-point gate on the predicted displacement.

A regressor that hedges between "this point moves" and "this point stays" leaves every static point a
little displaced (static drift, docs/training.md). :class:`MotionGate` reads each point's local condition
and gives the probability that it moves; the predicted clean trace (displacements from the start, after
the lead prior) is multiplied by it, and a binary cross-entropy on the training trace's moving points
(``flow.moving_threshold``) keeps it sharp, so points it is sure stay put stay exactly put.
"""

from __future__ import annotations

import torch
from torch import nn

MOTION_GATE_INIT_LOGIT = 3.0
"""The gate's logit at initialisation (sigmoid 0.95: open, the decoder's output passes)."""


class MotionGate(nn.Module):
    """local condition (B, N, D) -> (B, N) logits of "this point moves"."""

    def __init__(self, local_dim: int, hidden: int) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.LayerNorm(local_dim), nn.Linear(local_dim, hidden), nn.GELU(), nn.Linear(hidden, 1)
        )
        nn.init.zeros_(self.net[-1].weight)
        nn.init.constant_(self.net[-1].bias, MOTION_GATE_INIT_LOGIT)

    def forward(self, local: torch.Tensor) -> torch.Tensor:
        return self.net(local.float())[..., 0]
