"""The sampler objects: every one integrates the whole path for any step count, the second-order ones converge
faster than Euler, evaluation counts are what the benchmarks report, and names resolve or fail clearly."""

from __future__ import annotations

import itertools
import math

import pytest
import torch

from tracegen.errors import InputError
from tracegen.model.flow import solve
from tracegen.model.samplers import SAMPLERS, get_sampler, time_grid

SECOND_ORDER = ("heun", "midpoint", "ab2")


def counting(fn):
    calls = [0]

    def velocity(x, t):
        calls[0] += 1
        return fn(x, t)

    return velocity, calls


@pytest.mark.parametrize("name", sorted(SAMPLERS))
@pytest.mark.parametrize("steps", [1, 2, 5])
def test_constant_velocity_is_integrated_exactly(name, steps):
    c = torch.tensor([[0.5, -2.0]])
    out = get_sampler(name)(lambda x, t: c.expand_as(x), torch.zeros(1, 2), steps)
    torch.testing.assert_close(out, -c, atol=1e-6, rtol=0)


@pytest.mark.parametrize("name", sorted(SAMPLERS))
@pytest.mark.parametrize("euler_last_step", [False, True])
def test_evaluations_match_the_velocity_calls(name, euler_last_step):
    sampler = get_sampler(name, euler_last_step)
    for steps in (1, 3, 6):
        velocity, calls = counting(lambda x, t: -x)
        sampler(velocity, torch.ones(2, 3), steps, time_shift=3.0)
        assert calls[0] == sampler.evaluations(steps)
    assert get_sampler("heun", True).evaluations(10) == 19 and get_sampler("dpm2m").evaluations(10) == 10


@pytest.mark.parametrize("name", SECOND_ORDER)
def test_second_order_samplers_beat_euler_on_dx_dt_equals_x(name):
    exact = math.exp(-1.0)  # dx/dt = x from t = 1 to 0

    def error(solver, steps):
        return abs(solve(lambda x, t: x, torch.ones(1, 1, dtype=torch.float64), steps, solver).item() - exact)

    assert error(name, 8) < error("euler", 8) / 10
    # order 2: halving the step divides the error by about 4
    assert 3.0 < error(name, 8) / error(name, 16) < 5.0


@pytest.mark.parametrize("name", ["euler", "dpm2m"])
def test_a_network_that_knows_the_clean_sample_lands_on_it(name):
    # v = (x - x0) / t is the exact flow towards a fixed x0: first-order in data space is exact
    x0 = torch.tensor([[0.3, -1.2, 2.0]])
    noise = torch.randn(1, 3, generator=torch.Generator().manual_seed(0))
    out = get_sampler(name)(lambda x, t: (x - x0) / t[:, None], noise, 7, time_shift=2.0)
    torch.testing.assert_close(out, x0, atol=1e-5, rtol=0)


def test_dpm2m_beats_euler_at_the_same_evaluations():
    exact = math.exp(-1.0)  # dx/dt = x from t = 1 to 0

    def error(solver, steps):
        return abs(solve(lambda x, t: x, torch.ones(1, 1, dtype=torch.float64), steps, solver).item() - exact)

    assert error("dpm2m", 8) < error("euler", 8) / 5 and error("dpm2m", 16) < error("euler", 16) / 50


def test_time_grid_runs_from_noise_to_data_and_is_shifted():
    grid = time_grid(4, 3.0)
    assert grid[0] == 1.0 and grid[-1] == 0.0 and len(grid) == 5
    assert all(a > b for a, b in itertools.pairwise(grid))
    assert grid[2] > 0.5  # the shift puts more of the grid near t = 1


def test_unknown_sampler_and_bad_steps_are_refused():
    with pytest.raises(InputError, match="solver: expected one of"):
        get_sampler("rk45")
    with pytest.raises(InputError, match="steps"):
        get_sampler("euler")(lambda x, t: x, torch.ones(1), 0)
    sampler = get_sampler("midpoint")
    assert get_sampler(sampler) is sampler


def test_the_cli_offers_every_sampler():
    from tracegen.commands.predict import SAMPLER_NAMES

    assert set(SAMPLER_NAMES) == set(SAMPLERS)
