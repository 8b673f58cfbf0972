"""The end-effector's own track, predicted from where the goal net puts its start and its end.

A 20 x 20 grid rarely has a point on the gripper, and a controller that follows the grid points near it
follows a mix of the hand, the arm and the object it lets go of. Where the training data logged the
end-effector (``ee_uvz``, docs/data-format.md), :class:`EndEffectorHead` learns its track directly: the
goal net's places give the step from start to end (in the trace's normalised units), and a small MLP of
the pooled instruction and that step gives the schedule along it (a monotone profile per sample: how far
along the step each output step is) plus a residual (the dip down to the table and the lift after it).
With heights (``fusion.ee_height``) it also reads the start's height above the table and gives the
track's height at every step, start included (the depth image at the start place sees the gripper's
surface, not its centre point); the model turns heights into depths along each step's ray
(:mod:`tracegen.model.table_plane`); with ``fusion.ee_height_legs`` the heights change on the path's own
schedules toward two predicted heights (at the via place, at the end) plus a per-step residual. With a via
place (``fusion.ee_via``: where the end-effector first
comes down, a third map of the goal net) the path is two legs, start -> via -> end, each on its own
monotone schedule: a sweep that must come down behind the trash before it pushes.
The prediction travels with the predicted trace as ``meta.extra["ee_uvz"]``, which the controller follows
when it is there (docs/control.md).
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import nn

EE_HEIGHT_INPUT_M = 0.1
"""The unit (metres) in which the head reads the start's height above the table."""


class EndEffectorOutput(NamedTuple):
    """displacement (B, L, 3) from the start at output steps 1..L, normalised target units; heights
    (B, L+1) at steps 0..L, in normalised z units relative to the start place's height, or None without
    heights."""

    displacement: torch.Tensor
    heights: torch.Tensor | None


class EndEffectorHead(nn.Module):
    """(pooled instruction (B, D), normalised step (B, 3)[, start height (B,) metres][, normalised step
    to the via place (B, 3)]) -> :class:`EndEffectorOutput`: displacement_l = profile_l * step + residual_l,
    or with the via place a_l * via_step + b_l * (step - via_step) + residual_l (a, b monotone to 1).
    ``end_at_goal``: the u, v residual is replaced by residual_l - profile_l * residual_L, so the last
    displacement's u, v is the step's exactly."""

    def __init__(
        self,
        text_dim: int,
        steps: int,
        hidden: int,
        heights: bool = False,
        via: bool = False,
        height_legs: bool = False,
        end_at_goal: bool = False,
    ) -> None:
        super().__init__()
        self.steps = steps
        self.end_at_goal = end_at_goal
        self.via = via
        self.height_legs = height_legs
        inputs = text_dim + 3 + int(heights) + 3 * int(via)
        self.net = nn.Sequential(nn.Linear(inputs, hidden), nn.GELU(), nn.Linear(hidden, hidden), nn.GELU())
        self.profile = nn.Linear(hidden, steps)
        self.via_profile = nn.Linear(hidden, steps) if via else None
        self.residual = nn.Linear(hidden, steps * 3)
        nn.init.zeros_(self.residual.weight)
        nn.init.zeros_(self.residual.bias)
        self.heights = nn.Linear(hidden, steps + 1) if heights else None
        # With legs: the heights at the via place and at the end, reached on the path's own schedules.
        self.leg_heights = nn.Linear(hidden, 2) if heights and height_legs else None
        for layer in (self.heights, self.leg_heights):
            if layer is not None:
                nn.init.zeros_(layer.weight)
                nn.init.zeros_(layer.bias)

    def forward(
        self,
        instruction: torch.Tensor,
        step: torch.Tensor,
        start_height: torch.Tensor | None = None,
        via_step: torch.Tensor | None = None,
    ) -> EndEffectorOutput:
        inputs = [instruction.float(), step.float()]
        if self.heights is not None:
            if start_height is None:
                raise ValueError("EndEffectorHead: built with heights, needs start_height")
            inputs.append(start_height.float()[:, None] / EE_HEIGHT_INPUT_M)
        if self.via_profile is not None:
            if via_step is None:
                raise ValueError("EndEffectorHead: built with a via place, needs via_step")
            inputs.append(via_step.float())
        h = self.net(torch.cat(inputs, dim=-1))
        profile = self.profile(h).softmax(dim=-1).cumsum(dim=-1)  # (B, L), increasing to 1
        residual = self.residual(h).reshape(-1, self.steps, 3)
        if self.end_at_goal:
            # u, v: the residual is taken back along the schedule, so the last step is the step itself
            uv = residual[..., :2] - profile[..., None] * residual[:, -1:, :2]
            residual = torch.cat([uv, residual[..., 2:]], dim=-1)
        first = None
        if self.via_profile is None or via_step is None:
            displacement = profile[..., None] * step.float()[:, None, :] + residual
        else:
            first = self.via_profile(h).softmax(dim=-1).cumsum(dim=-1)  # the leg to the via place
            to_via = via_step.float()[:, None, :]
            displacement = first[..., None] * to_via + profile[..., None] * (step.float()[:, None] - to_via)
            displacement = displacement + residual
        heights = None if self.heights is None else self.heights(h)
        if heights is not None and self.leg_heights is not None:
            # the height changes on the path's schedules (0 at step 0): a dip whose timing is the
            # path's arrival at the via place, not a per-step average over when samples arrive
            legs = self.leg_heights(h)  # (B, 2) at the via place and at the end, relative to the start
            zero = torch.zeros_like(profile[:, :1])
            second = torch.cat([zero, profile], dim=1)  # (B, L+1)
            if first is None:
                heights = heights + second * legs[:, 1:2]
            else:
                first = torch.cat([zero, first], dim=1)
                heights = heights + first * legs[:, :1] + second * (legs[:, 1:2] - legs[:, :1])
        return EndEffectorOutput(displacement, heights)
