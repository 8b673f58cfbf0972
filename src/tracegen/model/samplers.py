"""ODE samplers for the flow (t = 1 noise -> t = 0 data), as swappable objects (diffusers' scheduler idea).

Every sampler integrates dx/dt = v(x, t) over the same time grid, uniform in [1, 0] and then shifted by
``time_shift`` (:func:`tracegen.model.flow.shift_time`), and differs in how many velocity evaluations
(NFE, one decoder call each) a step costs:

- ``euler``: 1 per step, first order (for the linear interpolant this is DDIM);
- ``heun``: 2 per step, second order (explicit trapezoid); with ``euler_last_step`` the last step is Euler
  (a clean-sample network has no velocity at t = 0, as in EDM's sampler);
- ``midpoint``: 2 per step, second order, never evaluates at t = 0;
- ``dpm2m``: 1 per step, second order multistep (DPM-Solver++(2M), Lu et al. 2022, in data prediction,
  with alpha_t = 1 - t, sigma_t = t); the first two steps (lambda = -inf at t = 1) and the last (to
  t = 0) are first order, so it needs >= 4 steps to be better than Euler;
- ``ab2``: 1 per step, second order multistep in time (Adams-Bashforth with variable steps on v), first
  step Euler; with ``euler_last_step`` the last step is Euler too.

A sampler never looks at the network: ``velocity(x, t)`` is any callable (see :data:`VelocityFn`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import ClassVar

import torch

from tracegen.errors import InputError

VelocityFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
"""v(x (B, ...), t (B,)) -> (B, ...)."""
Progress = Callable[[int], None] | None


def time_grid(steps: int, time_shift: float = 1.0, device: torch.device | str = "cpu") -> list[float]:
    """The ``steps + 1`` times from 1 to 0 (uniform, then :func:`~tracegen.model.flow.shift_time`)."""
    from tracegen.model.flow import shift_time

    if steps < 1:
        raise InputError(f"steps: expected >= 1, got {steps}")
    grid = shift_time(torch.linspace(1.0, 0.0, steps + 1, dtype=torch.float64), time_shift)
    return [float(t) for t in grid]


class Sampler:
    """Base class: ``sampler(velocity, x1, steps, time_shift)`` -> x0 (same shape as ``x1``)."""

    name: ClassVar[str] = ""

    def __init__(self, euler_last_step: bool = False) -> None:
        self.euler_last_step = euler_last_step

    def evaluations(self, steps: int) -> int:
        """Velocity evaluations (decoder calls) of one solve with ``steps`` steps."""
        return steps

    def __call__(
        self,
        velocity: VelocityFn,
        x1: torch.Tensor,
        steps: int,
        time_shift: float = 1.0,
        progress: Progress = None,
    ) -> torch.Tensor:
        times = time_grid(steps, time_shift)
        x = x1
        self.reset()
        for i in range(steps):
            x = self.step(velocity, x, times[i], times[i + 1], i, steps)
            if progress is not None:
                progress(i)
        return x

    def reset(self) -> None:
        """Forget multistep history (called at the start of every solve)."""

    def step(self, velocity: VelocityFn, x: torch.Tensor, t: float, t_next: float, i: int, steps: int):
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"{type(self).__name__}(euler_last_step={self.euler_last_step})"


def _v(velocity: VelocityFn, x: torch.Tensor, t: float) -> torch.Tensor:
    return velocity(x, torch.full((x.shape[0],), t, device=x.device))


class EulerSampler(Sampler):
    name = "euler"

    def step(self, velocity, x, t, t_next, i, steps):
        return x + (t_next - t) * _v(velocity, x, t)


class HeunSampler(Sampler):
    name = "heun"

    def evaluations(self, steps: int) -> int:
        return 2 * steps - int(self.euler_last_step)

    def step(self, velocity, x, t, t_next, i, steps):
        dt = t_next - t
        v = _v(velocity, x, t)
        x_euler = x + dt * v
        if self.euler_last_step and i == steps - 1:
            return x_euler
        return x + dt * 0.5 * (v + _v(velocity, x_euler, t_next))


class MidpointSampler(Sampler):
    name = "midpoint"

    def evaluations(self, steps: int) -> int:
        return 2 * steps

    def step(self, velocity, x, t, t_next, i, steps):
        dt = t_next - t
        x_mid = x + 0.5 * dt * _v(velocity, x, t)
        return x + dt * _v(velocity, x_mid, t + 0.5 * dt)


class AdamsBashforth2Sampler(Sampler):
    name = "ab2"

    def reset(self) -> None:
        self._prev: tuple[torch.Tensor, float] | None = None

    def step(self, velocity, x, t, t_next, i, steps):
        dt = t_next - t
        v = _v(velocity, x, t)
        prev, self._prev = self._prev, (v, dt)
        if prev is None or (self.euler_last_step and i == steps - 1):
            return x + dt * v
        v_prev, dt_prev = prev
        return x + dt * (v + (dt / (2.0 * dt_prev)) * (v - v_prev))


def _lambda(t: float) -> float:
    """log(alpha / sigma) = log((1 - t) / t): -inf at t = 1 (noise), +inf at t = 0 (data)."""
    if t >= 1.0:
        return -math.inf
    if t <= 0.0:
        return math.inf
    return math.log((1.0 - t) / t)


class DPMSolver2MSampler(Sampler):
    name = "dpm2m"

    def reset(self) -> None:
        self._prev: tuple[torch.Tensor, float] | None = None  # (x0 estimate, h of its step)

    def step(self, velocity, x, t, t_next, i, steps):
        x0 = x - t * _v(velocity, x, t)  # data prediction from v = noise - x0 and x = (1 - t) x0 + t noise
        prev, lam, lam_next = self._prev, _lambda(t), _lambda(t_next)
        h = lam_next - lam
        self._prev = (x0, h)
        if math.isinf(lam_next):  # last step, to t = 0: the (first-order) data estimate itself
            return x0
        d = x0
        if prev is not None and math.isfinite(prev[1]) and math.isfinite(h):
            r = prev[1] / h
            d = x0 + (x0 - prev[0]) / (2.0 * r)
        # x_s = (sigma_s / sigma_t) x_t - alpha_s (e^-h - 1) D; at t = 1 (h = inf) e^-h = 0
        return (t_next / t) * x + (1.0 - t_next) * (-math.expm1(-h)) * d


SAMPLERS: dict[str, type[Sampler]] = {
    cls.name: cls
    for cls in (EulerSampler, HeunSampler, MidpointSampler, DPMSolver2MSampler, AdamsBashforth2Sampler)
}
"""Sampler classes by name (what ``--sampler`` / ``solver=`` accept)."""


def get_sampler(sampler: str | Sampler, euler_last_step: bool = False) -> Sampler:
    """A :class:`Sampler` instance from a name of :data:`SAMPLERS` (instances pass through)."""
    if isinstance(sampler, Sampler):
        return sampler
    if sampler not in SAMPLERS:
        raise InputError(f"solver: expected one of {sorted(SAMPLERS)}, got {sampler!r}")
    return SAMPLERS[sampler](euler_last_step=euler_last_step)


__all__ = [
    "SAMPLERS",
    "AdamsBashforth2Sampler",
    "DPMSolver2MSampler",
    "EulerSampler",
    "HeunSampler",
    "MidpointSampler",
    "Sampler",
    "VelocityFn",
    "get_sampler",
    "time_grid",
]
