"""Flow matching with the linear stochastic interpolant, its masked loss, and the ODE samplers.

Convention: t = 0 is data, t = 1 is noise; x_t = (1 - t) x0 + t noise; the sampler integrates the
velocity v = noise - x0 (so dx/dt = v), which the network predicts or derives from its clean-sample
estimate (:func:`velocity_from_sample`), and sampling integrates from t = 1 down to t = 0 with
dt = 1 / steps for **any** number of steps (the authors' code ties dt to 1/100).
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from tracegen.errors import InputError
from tracegen.model.config import FlowConfig

VelocityFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
"""v(x (B, ...), t (B,)) -> (B, ...)."""


def shift_time(t: torch.Tensor, shift: float) -> torch.Tensor:
    """t -> s t / (1 + (s - 1) t): with s > 1 more of [0, 1] maps near t = 1 (noise); s = 1 is the identity.

    The timestep shift of Stable Diffusion 3 (Esser et al. 2024) for data whose many values are strongly
    correlated: a trace's 96 values per point and its neighbouring points reveal the clean trace at noise
    levels where single values would not, so the noise level that decides the motion is near t = 1.
    """
    if shift == 1.0:
        return t
    return shift * t / (1.0 + (shift - 1.0) * t)


def sample_time(
    batch_size: int, cfg: FlowConfig, device: torch.device, generator: torch.Generator | None = None
):
    """Continuous training times t (B,) in (0, 1): uniform, or logit-normal (``cfg.time_sampling``), then
    shifted by ``cfg.time_shift`` (:func:`shift_time`)."""
    if cfg.time_sampling == "uniform":
        t = torch.rand(batch_size, device=device, generator=generator)
    else:
        z = torch.randn(batch_size, device=device, generator=generator)
        t = torch.sigmoid(cfg.logit_normal_mean + cfg.logit_normal_std * z)
    return shift_time(t, cfg.time_shift)


def interpolate(x0: torch.Tensor, noise: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """x_t = (1 - t) x0 + t noise, with t (B,) broadcast over the remaining dims."""
    tt = t.reshape(-1, *([1] * (x0.dim() - 1))).to(x0.dtype)
    return (1.0 - tt) * x0 + tt * noise


def velocity_target(x0: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
    return noise - x0


def velocity_from_sample(
    xt: torch.Tensor, x0_hat: torch.Tensor, t: torch.Tensor, min_time: float
) -> torch.Tensor:
    """The velocity implied by a predicted clean sample: v = (x_t - x0_hat) / t, t clamped >= min_time.

    From x_t = (1 - t) x0 + t noise and v = noise - x0. With Euler, the last step (t = dt -> 0) lands
    exactly on x0_hat.
    """
    tt = t.reshape(-1, *([1] * (xt.dim() - 1))).to(xt.dtype).clamp_min(min_time)
    return (xt - x0_hat) / tt


def masked_mse(
    pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor, weight: torch.Tensor | None = None
) -> torch.Tensor:
    """(Weighted) mean squared error over the elements where ``mask`` is True only (0 if none is).

    Masked elements neither add to the sum nor to the denominator, and non-finite values there are
    ignored (``torch.where``, not a multiplication, so a NaN target in padding cannot leak in).
    ``weight`` (broadcastable to ``pred``, >= 0) weighs elements in both the sum and the denominator.
    """
    if pred.shape != target.shape or mask.shape != pred.shape:
        raise InputError(
            f"masked_mse: shapes differ: {tuple(pred.shape)}, {tuple(target.shape)}, {tuple(mask.shape)}"
        )
    zero = torch.zeros((), device=pred.device)
    err = torch.where(mask, (pred.float() - target.float()) ** 2, zero)
    if weight is None:
        return err.sum() / mask.sum().clamp_min(1)
    w = torch.where(mask, weight.float().expand_as(err), zero)
    return (err * w).sum() / w.sum().clamp_min(1e-12)


def solve(
    velocity: VelocityFn,
    x1: torch.Tensor,
    steps: int,
    solver: str = "euler",
    progress: Callable[[int], None] | None = None,
    euler_last_step: bool = False,
    time_shift: float = 1.0,
) -> torch.Tensor:
    """Integrate dx/dt = v from t = 1 (noise ``x1``) to t = 0 in ``steps`` steps with the named sampler of
    :data:`tracegen.model.samplers.SAMPLERS` (``euler``, ``heun``, ``midpoint``, ``dpm2m``, ``ab2``).

    The time grid is uniform (dt = 1/steps), then shifted by ``time_shift`` (:func:`shift_time`, as in
    training), so that more steps fall at high noise. ``euler``: one velocity evaluation per step.
    ``heun``: Heun's second-order method (explicit trapezoid), two evaluations per step, including the last
    (v is defined at t = 0 for flow matching) unless ``euler_last_step``: a network that predicts the clean
    sample has no velocity at t = 0 (x_0 carries no trace of the noise), so its last step is an Euler step,
    as in EDM's sampler.
    """
    from tracegen.model.samplers import get_sampler

    if steps < 1:
        raise InputError(f"steps: expected >= 1, got {steps}")
    return get_sampler(solver, euler_last_step)(velocity, x1, steps, time_shift, progress)
