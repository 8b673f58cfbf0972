"""Learning-rate schedule (linear warm-up, cosine decay) and the EMA of trainable weights."""

from __future__ import annotations

import math
from collections.abc import Iterable

import torch

from tracegen.train.config import ScheduleConfig


def lr_factor(step: int, total_steps: int, config: ScheduleConfig) -> float:
    """Multiplier of the base lr at optimiser step ``step`` (0-based).

    Linear from ``warmup_start`` to 1 over ``warmup_steps``, then cosine from 1 to ``final_ratio`` at
    ``total_steps``.
    """
    warm = config.warmup_steps
    if warm > 0 and step < warm:
        return config.warmup_start + (1.0 - config.warmup_start) * step / warm
    span = max(total_steps - warm, 1)
    progress = min(max(step - warm, 0) / span, 1.0)
    return config.final_ratio + (1.0 - config.final_ratio) * 0.5 * (1.0 + math.cos(math.pi * progress))


def make_scheduler(optimizer: torch.optim.Optimizer, total_steps: int, config: ScheduleConfig):
    """A ``LambdaLR`` stepping once per optimiser step."""
    return torch.optim.lr_scheduler.LambdaLR(optimizer, lambda step: lr_factor(step, total_steps, config))


class EMA:
    """Exponential moving average of parameters, kept in fp32.

    The effective decay ramps up as ``min(decay, (1 + n) / (10 + n))`` with n updates so early averages are
    not dominated by the random initialisation.
    """

    def __init__(self, named_params: Iterable[tuple[str, torch.nn.Parameter]], decay: float) -> None:
        self.decay = decay
        self.params = dict(named_params)
        self.shadow = {name: p.detach().float().clone() for name, p in self.params.items()}
        self.updates = 0

    def current_decay(self) -> float:
        return min(self.decay, (1.0 + self.updates) / (10.0 + self.updates))

    @torch.no_grad()
    def update(self) -> None:
        d = self.current_decay()
        for name, p in self.params.items():
            self.shadow[name].mul_(d).add_(p.detach().float(), alpha=1.0 - d)
        self.updates += 1

    @torch.no_grad()
    def swap(self) -> None:
        """Exchange the live weights and the EMA weights (call twice to restore)."""
        for name, p in self.params.items():
            live = p.detach().clone()
            p.copy_(self.shadow[name].to(p.dtype))
            self.shadow[name].copy_(live.float())

    def state_tensors(self) -> dict[str, torch.Tensor]:
        return {f"ema.{name}": t for name, t in self.shadow.items()}

    def load_state_tensors(self, tensors: dict[str, torch.Tensor], updates: int) -> None:
        for name in self.shadow:
            key = f"ema.{name}"
            if key in tensors:
                self.shadow[name].copy_(tensors[key])
        self.updates = updates
