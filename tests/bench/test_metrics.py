"""ADE/FDE on absolute traces: pixels of a 256-px image, cm with depth and K, masks, best-of-S."""

from __future__ import annotations

import math

import torch

from tracegen.bench.metrics import TraceErrorAccumulator, zero_motion


def _gt(b=2, n=4, steps=5):
    uvz = torch.zeros(b, n, steps, 3)
    uvz[..., 0] = torch.linspace(0.1, 0.5, steps)  # every point moves right
    uvz[..., 1] = 0.5
    uvz[..., 2] = 1.0
    valid = torch.ones(b, steps, dtype=torch.bool)
    visible = torch.ones(b, n, steps, dtype=torch.bool)
    return uvz, valid, visible


def _K(b, f=100.0, w=200.0, h=100.0):
    K = torch.tensor([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1]], dtype=torch.float64).expand(b, 3, 3)
    return K, torch.tensor([[w, h]], dtype=torch.float64).expand(b, 2)


def test_constant_offset_gives_known_errors():
    gt, valid, visible = _gt()
    pred = gt.clone()
    pred[:, :, 1:, 0] += 2.0 / 256  # 2 px of a 256-px image, on the future steps
    K, wh = _K(2)
    acc = TraceErrorAccumulator()
    acc.update(
        pred, gt, valid, visible, torch.ones(2, dtype=torch.bool), K, torch.ones(2, dtype=torch.bool), wh
    )
    m = acc.compute()
    assert math.isclose(m["ade_px"], 2.0, rel_tol=1e-9) and math.isclose(m["fde_px"], 2.0, rel_tol=1e-9)
    # du = 2/256 of W = 200 px at f = 100 px and z = 1 m -> dx = 200 * 2/256 / 100 m
    assert math.isclose(m["ade_cm"], 100 * 200 * 2 / 256 / 100, rel_tol=1e-6)


def test_masks_exclude_invalid_steps_and_hidden_points():
    gt, valid, visible = _gt(b=1)
    pred = gt.clone()
    pred[0, :, 3:, 0] += 10.0 / 256  # wrong only after the last valid step
    valid[0, 3:] = False
    pred[0, 0, 1:, 1] += 50.0 / 256  # point 0 wrong everywhere, but hidden
    visible[0, 0] = False
    acc = TraceErrorAccumulator()
    acc.update(pred, gt, valid, visible, torch.ones(1, dtype=torch.bool))
    m = acc.compute()
    assert m["ade_px"] == 0.0 and m["fde_px"] == 0.0
    assert "ade_cm" not in m  # no K given


def test_fde_uses_the_last_valid_step():
    gt, valid, visible = _gt(b=1, steps=5)
    valid[0, 4:] = False
    pred = gt.clone()
    pred[0, :, 3, 1] += 4.0 / 256  # error only at step 3, the last valid one
    acc = TraceErrorAccumulator()
    acc.update(pred, gt, valid, visible, torch.zeros(1, dtype=torch.bool))
    m = acc.compute()
    assert math.isclose(m["fde_px"], 4.0, rel_tol=1e-9) and math.isclose(m["ade_px"], 4.0 / 3, rel_tol=1e-9)


def test_best_of_samples_and_merge():
    gt, valid, visible = _gt(b=1)
    good, bad = gt.clone(), gt.clone()
    bad[:, :, 1:, 0] += 8.0 / 256
    pred = torch.stack([bad, good], dim=1)  # (B, S=2, N, L+1, 3)
    acc = TraceErrorAccumulator()
    acc.update(pred, gt, valid, visible, torch.zeros(1, dtype=torch.bool))
    m = acc.compute()
    assert math.isclose(m["ade_px"], 4.0, rel_tol=1e-9) and m["ade_px_min"] == 0.0
    other = TraceErrorAccumulator()
    other.load_tensor(acc.as_tensor() * torch.tensor([[1.0], [1.0]]))
    assert other.compute()["ade_px"] == m["ade_px"]


def test_zero_motion_baseline_and_moving_points():
    gt, valid, visible = _gt(b=1)
    gt[0, 1:, :, 0] = 0.1  # only point 0 moves
    acc = TraceErrorAccumulator(moving_threshold_px=5.0)
    acc.update(zero_motion(gt), gt, valid, visible, torch.zeros(1, dtype=torch.bool))
    m = acc.compute()
    assert math.isclose(m["fde_px_moving"], 0.4 * 256, rel_tol=1e-6)
    assert math.isclose(m["fde_px"], 0.4 * 256 / 4, rel_tol=1e-6)


def test_static_drift_is_the_predictions_own_motion_on_points_that_stay_still():
    gt, valid, visible = _gt(b=1, n=2)
    gt[:, 1, :, 0] = 0.3  # point 1 is static in the ground truth
    pred = gt.clone()
    pred[:, 1, 1:, 1] += 3.0 / 256  # the prediction moves it 3 px down
    acc = TraceErrorAccumulator()
    acc.update(pred, gt, valid, visible, torch.zeros(1, dtype=torch.bool))
    m = acc.compute()
    assert math.isclose(m["static_drift_px"], 3.0, rel_tol=1e-9)
    zero = TraceErrorAccumulator()
    zero.update(zero_motion(gt), gt, valid, visible, torch.zeros(1, dtype=torch.bool))
    assert zero.compute()["static_drift_px"] == 0.0


def test_lead_fde_counts_only_the_points_that_travel_farthest():
    """fde_px_lead: the final error over moving points whose final displacement is >= 70 % of the
    largest (the end-effector), computed by hand on two lead points and two slower movers."""
    gt, valid, visible = _gt(b=1, n=4)
    gt[0, 2:, :, 0] = torch.linspace(0.1, 0.2, 5)  # points 2, 3 move 0.1 (< 0.7 x 0.4)
    pred = gt.clone()
    pred[0, 0, -1, 0] += 4.0 / 256  # lead point 0 ends 4 px off
    pred[0, 2, -1, 0] += 40.0 / 256  # a slow mover ends 40 px off: not in the lead
    acc = TraceErrorAccumulator()
    acc.update(pred, gt, valid, visible, torch.zeros(1, dtype=torch.bool))
    m = acc.compute()
    assert math.isclose(m["fde_px_lead"], 2.0, rel_tol=1e-9)  # (4 + 0) / 2
    assert math.isclose(m["fde_px_moving"], 11.0, rel_tol=1e-6)  # (4 + 0 + 40 + 0) / 4
