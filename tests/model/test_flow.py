"""Flow matching pieces: masked loss, time sampling, and the ODE solvers (dt = 1/steps for any step count)."""

from __future__ import annotations

import math

import pytest
import torch

from tracegen.errors import InputError
from tracegen.model.config import FlowConfig
from tracegen.model.flow import (
    interpolate,
    masked_mse,
    sample_time,
    solve,
    velocity_from_sample,
    velocity_target,
)


def test_masked_mse_averages_over_valid_elements_only():
    pred = torch.zeros(2, 4)
    target = torch.tensor([[1.0, 1.0, 5.0, 5.0], [1.0, 1.0, 5.0, 5.0]])
    mask = torch.tensor([[True, True, False, False], [True, True, False, False]])
    # the authors' code would divide by all 8 elements (0.5); the mean over the 4 valid ones is 1
    assert masked_mse(pred, target, mask).item() == pytest.approx(1.0)


def test_masked_mse_ignores_masked_values_even_nan():
    pred = torch.zeros(3)
    mask = torch.tensor([True, False, False])
    a = masked_mse(pred, torch.tensor([2.0, 100.0, float("nan")]), mask)
    b = masked_mse(pred, torch.tensor([2.0, -7.0, 3.0]), mask)
    assert a.item() == b.item() == pytest.approx(4.0)


def test_masked_mse_with_empty_mask_is_zero_not_nan():
    assert masked_mse(torch.ones(3), torch.zeros(3), torch.zeros(3, dtype=torch.bool)).item() == 0.0


def test_interpolant_endpoints_and_velocity():
    x0, noise = torch.randn(2, 5), torch.randn(2, 5)
    assert torch.allclose(interpolate(x0, noise, torch.zeros(2)), x0)
    assert torch.allclose(interpolate(x0, noise, torch.ones(2)), noise)
    t = torch.tensor([0.3, 0.7])
    eps = 1e-3
    finite_diff = (interpolate(x0, noise, t + eps) - interpolate(x0, noise, t)) / eps
    assert torch.allclose(finite_diff, velocity_target(x0, noise), atol=1e-3)


def test_time_sampling_uniform_and_logit_normal():
    gen = torch.Generator().manual_seed(0)
    u = sample_time(20000, FlowConfig(time_sampling="uniform"), torch.device("cpu"), gen)
    ln = sample_time(20000, FlowConfig(time_sampling="logit_normal"), torch.device("cpu"), gen)
    for t in (u, ln):
        assert t.dtype == torch.float32 and float(t.min()) > 0 and float(t.max()) < 1
    assert abs(float(u.mean()) - 0.5) < 0.01 and abs(float(u.std()) - math.sqrt(1 / 12)) < 0.01
    # logit-normal concentrates mass in the middle: fewer samples in the outer deciles than uniform
    assert float(((ln < 0.1) | (ln > 0.9)).float().mean()) < 0.12
    assert len(torch.unique((u * 100).long())) == 100  # continuous, not 100 integer levels only


@pytest.mark.parametrize("steps", [1, 3, 10, 50])
def test_any_step_count_integrates_the_whole_path(steps):
    # constant velocity c: x(0) = x(1) - c whatever the step count (dt tied to 1/100 would stop early)
    c = torch.tensor([[0.5, -2.0]])
    for solver in ("euler", "heun"):
        out = solve(lambda x, t: c.expand_as(x), torch.zeros(1, 2), steps, solver)
        assert torch.allclose(out, -c, atol=1e-6)


def test_heun_is_second_order_and_differs_from_euler():
    # dx/dt = x from t = 1 to 0: exact x(0) = x(1) * e^-1
    def vel(x, t):
        return x

    x1 = torch.ones(1, 1)
    exact = math.exp(-1.0)
    euler2 = solve(vel, x1, 2, "euler").item()
    heun2 = solve(vel, x1, 2, "heun").item()
    assert euler2 != pytest.approx(heun2, abs=1e-3)
    assert abs(heun2 - exact) < abs(euler2 - exact) / 3
    err_10 = abs(solve(vel, x1, 10, "heun").item() - exact)
    err_20 = abs(solve(vel, x1, 20, "heun").item() - exact)
    assert 3.0 < err_10 / err_20 < 5.0  # halving dt quarters the error


def test_time_argument_runs_from_one_to_zero():
    seen = []
    solve(lambda x, t: (seen.append(float(t[0])), torch.zeros_like(x))[1], torch.zeros(2, 1), 4, "euler")
    assert seen == pytest.approx([1.0, 0.75, 0.5, 0.25])


def test_bad_solver_arguments():
    with pytest.raises(InputError, match="steps"):
        solve(lambda x, t: x, torch.zeros(1), 0)
    with pytest.raises(InputError, match="solver"):
        solve(lambda x, t: x, torch.zeros(1), 2, "rk4")


def test_velocity_from_a_perfect_sample_prediction_recovers_the_flow_and_lands_on_it():
    x0, noise = torch.randn(3, 6), torch.randn(3, 6)
    t = torch.tensor([0.2, 0.5, 0.9])
    xt = interpolate(x0, noise, t)
    torch.testing.assert_close(velocity_from_sample(xt, x0, t, 0.05), velocity_target(x0, noise))
    # An oracle that always predicts x0: Euler lands exactly on it for any number of steps.
    for steps in (1, 3, 10):
        out = solve(lambda x, tt: velocity_from_sample(x, x0, tt, 0.05), noise, steps, "euler")
        torch.testing.assert_close(out, x0)
        # Heun too, with its last step an Euler one (there is no velocity at t = 0 to average with).
        out = solve(lambda x, tt: velocity_from_sample(x, x0, tt, 0.05), noise, steps, "heun", None, True)
        torch.testing.assert_close(out, x0)
    # Near t = 0 the division is clamped (no blow-up from a tiny t).
    v = velocity_from_sample(xt, x0 + 1.0, torch.zeros(3), 0.05)
    assert torch.isfinite(v).all() and v.abs().max() <= (xt - x0 - 1.0).abs().max() / 0.05 + 1e-4


def test_time_shift_moves_training_times_and_the_sampling_grid_towards_noise():
    from tracegen.model.flow import shift_time

    t = torch.linspace(0, 1, 11)
    torch.testing.assert_close(shift_time(t, 1.0), t)
    shifted = shift_time(t, 5.0)
    assert shifted[0] == 0 and shifted[-1] == 1 and (shifted.diff() > 0).all()
    assert shift_time(torch.tensor(0.5), 5.0).item() == pytest.approx(2.5 / 3.0)  # s t / (1 + (s-1) t)
    cfg = FlowConfig(time_shift=5.0)
    draws = sample_time(20000, cfg, torch.device("cpu"), torch.Generator().manual_seed(0))
    # P(t' > 0.9) = P(t > 0.9 / (5 - 4 * 0.9)) = 1 - 0.643 for uniform t
    assert (draws > 0.9).float().mean().item() == pytest.approx(1 - 0.9 / 1.4, abs=0.01)
    seen = []

    def vel(x, tt):
        seen.append(float(tt[0]))
        return torch.zeros_like(x)

    solve(vel, torch.zeros(1, 2), 2, "euler", time_shift=5.0)
    assert seen == pytest.approx([1.0, 2.5 / 3.0])
    with pytest.raises(Exception, match="time_shift"):
        FlowConfig(time_shift=0.5)
