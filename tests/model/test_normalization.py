"""Targets (increments / displacements), their data-fitted scale, and the inverse used by sampling."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tracegen.errors import InputError
from tracegen.model.normalization import (
    fit_target_scale,
    hold_after_end,
    moving_points,
    raw_targets,
    to_absolute,
)


def _trace(seed: int = 0, b: int = 2, n: int = 5, steps: int = 7):
    g = torch.Generator().manual_seed(seed)
    uvz = torch.rand(b, n, steps, 3, generator=g)
    valid = torch.ones(b, steps, dtype=torch.bool)
    valid[1, 5:] = False
    visible = torch.ones(b, n, steps, dtype=torch.bool)
    return uvz, valid, visible, torch.tensor([True, False])


@pytest.mark.parametrize("target", ["increments", "displacement"])
def test_targets_round_trip_to_the_absolute_trace(target):
    uvz, valid, visible, has_depth = _trace()
    raw, _ = raw_targets(uvz, valid, visible, has_depth, target)
    back = to_absolute(uvz[:, :, 0], raw, target)
    torch.testing.assert_close(back, uvz, rtol=0, atol=1e-6)


def test_displacement_targets_are_offsets_from_step_zero_and_mask_like_the_reference():
    uvz, valid, visible, has_depth = _trace()
    raw, mask = raw_targets(uvz, valid, visible, has_depth, "displacement")
    np.testing.assert_allclose(raw[0, 2, 3].numpy(), (uvz[0, 2, 4] - uvz[0, 2, 0]).numpy(), atol=1e-7)
    assert mask[1, :, :4, :2].all() and not mask[1, :, 4:].any()  # steps 5.. of sample 1 are invalid
    assert not mask[1, ..., 2].any() and mask[0, ..., 2].all()  # z only with depth


def test_invisible_reference_point_drops_every_displacement_with_mask_invisible():
    uvz, valid, visible, has_depth = _trace()
    visible[0, 1, 0] = False
    _, mask = raw_targets(uvz, valid, visible, has_depth, "displacement", mask_invisible=True)
    assert not mask[0, 1].any() and mask[0, 0].all()
    _, inc_mask = raw_targets(uvz, valid, visible, has_depth, "increments", mask_invisible=True)
    assert not inc_mask[0, 1, 0].any() and inc_mask[0, 1, 1].all()  # increments: only the first step


def test_fit_target_scale_is_the_rms_without_outliers():
    g = torch.Generator().manual_seed(0)
    x = torch.randn(1, 100, 200, 3, generator=g) * torch.tensor([0.01, 0.02, 0.005])
    x[0, 0, 0, 2] = 50.0  # one depth jump
    mask = torch.ones_like(x, dtype=torch.bool)
    scale = fit_target_scale([(x, mask)])
    np.testing.assert_allclose(scale, [0.01, 0.02, 0.005], rtol=0.05)
    naive = float(x[..., 2].pow(2).mean().sqrt())
    assert naive > 0.1  # the outlier alone would have set a 20x larger scale


def test_fit_target_scale_floors_an_axis_that_never_moves():
    x = torch.zeros(1, 4, 6, 3)
    x[..., 0] = 0.1
    scale = fit_target_scale([(x, torch.ones_like(x, dtype=torch.bool))], floor=(1e-4, 1e-4, 1e-3))
    assert scale[1] == 1e-4 and scale[2] == 1e-3 and scale[0] == pytest.approx(0.1)


def test_fit_target_scale_refuses_no_data():
    with pytest.raises(InputError, match="no training targets"):
        fit_target_scale([])


def test_moving_points_measures_motion_from_the_start_for_both_targets():
    uvz = torch.zeros(1, 3, 5, 3)
    uvz[0, 1, 3:, 0] = 0.1  # point 1 moves 0.1 in u from step 3 on
    valid, visible, has_depth = (
        torch.ones(1, 5, dtype=torch.bool),
        torch.ones(1, 3, 5, dtype=torch.bool),
        torch.ones(1, dtype=torch.bool),
    )
    for target in ("increments", "displacement"):
        raw, mask = raw_targets(uvz, valid, visible, has_depth, target)
        assert moving_points(raw, mask, 0.05, target).tolist() == [[False, True, False]]


def test_hold_end_trains_the_padding_as_staying_at_the_last_valid_step():
    uvz = torch.zeros(1, 2, 5, 3)
    uvz[0, :, 1] = 0.1
    uvz[0, :, 2] = torch.tensor([0.3, 0.2, 1.0])
    uvz[0, :, 3:] = float("nan")  # whatever a writer left in the padding
    valid = torch.tensor([[True, True, True, False, False]])
    visible = torch.ones(1, 2, 5, dtype=torch.bool)
    visible[0, 1, 2] = False
    has_depth = torch.tensor([True])
    held, held_valid, held_vis = hold_after_end(uvz, valid, visible)
    assert held_valid.all()
    for t in (3, 4):
        assert torch.equal(held[0, :, t], uvz[0, :, 2]) and torch.equal(held_vis[0, :, t], visible[0, :, 2])
    targets, mask = raw_targets(uvz, valid, visible, has_depth, "displacement", hold_end=True)
    assert mask.all()
    torch.testing.assert_close(targets[0, 0, 3], torch.tensor([0.3, 0.2, 1.0]))  # step 4 - step 0
    # without hold_end the padding is masked out, as in the paper
    _, mask_paper = raw_targets(uvz, valid, visible, has_depth, "displacement")
    assert mask_paper[0, :, :2].all() and not mask_paper[0, :, 2:].any()
