"""The end-effector's own track, predicted from where the goal net puts its start and its end.

A 20 x 20 grid rarely has a point on the gripper, and a controller that follows the grid points near it
follows a mix of the hand, the arm and the object it lets go of. Where the training data logged the
end-effector (``ee_uvz``, docs/data-format.md), :class:`EndEffectorHead` learns its track directly: the
goal net's places give the step from start to end (in the trace's normalised units), and a small MLP of
the pooled instruction and that step gives the schedule along it (a monotone profile per sample: how far
along the step each output step is) plus a residual (the dip down to the table and the lift after it).
The prediction travels with the predicted trace as ``meta.extra["ee_uvz"]``, which the controller follows
when it is there (docs/control.md).
"""

from __future__ import annotations

import torch
from torch import nn


class EndEffectorHead(nn.Module):
    """(pooled instruction (B, D), normalised step (B, 3)) -> (B, L, 3) the end-effector's displacement
    from its start at output steps 1..L, in normalised target units: profile_l * step + residual_l."""

    def __init__(self, text_dim: int, steps: int, hidden: int) -> None:
        super().__init__()
        self.steps = steps
        self.net = nn.Sequential(
            nn.Linear(text_dim + 3, hidden), nn.GELU(), nn.Linear(hidden, hidden), nn.GELU()
        )
        self.profile = nn.Linear(hidden, steps)
        self.residual = nn.Linear(hidden, steps * 3)
        nn.init.zeros_(self.residual.weight)
        nn.init.zeros_(self.residual.bias)

    def forward(self, instruction: torch.Tensor, step: torch.Tensor) -> torch.Tensor:
        h = self.net(torch.cat([instruction.float(), step.float()], dim=-1))
        profile = self.profile(h).softmax(dim=-1).cumsum(dim=-1)  # (B, L), increasing to 1
        residual = self.residual(h).reshape(-1, self.steps, 3)
        return profile[..., None] * step.float()[:, None, :] + residual
