"""The motion gate: a per-point probability of moving that multiplies the predicted displacement."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from tracegen.errors import ConfigError
from tracegen.model import TraceGen


def _gated(make_small_config):
    cfg = make_small_config()
    return dataclasses.replace(cfg, fusion=dataclasses.replace(cfg.fusion, motion_gate=True))


def test_motion_gate_needs_clean_trace_prediction(make_small_config):
    cfg = _gated(make_small_config)
    with pytest.raises(ConfigError, match="motion_gate"):
        dataclasses.replace(cfg, flow=dataclasses.replace(cfg.flow, prediction="velocity"))


def test_a_closed_gate_keeps_every_point_still_and_an_open_one_changes_nothing(make_small_config, batch):
    torch.manual_seed(0)
    m = TraceGen(_gated(make_small_config)).eval()
    obs = {k: v for k, v in batch.items() if k not in ("uvz", "valid", "visible")}
    start = m.start_points(obs)  # (B, N, 3)
    with torch.no_grad():
        m.motion_gate.net[-1].bias.fill_(-60.0)  # sigmoid = 0: nothing moves
        still = m.sample(obs, num_samples=2, steps=3, seed=0)
        torch.testing.assert_close(still, start[:, None, :, None].expand_as(still))
        m.motion_gate.net[-1].bias.fill_(60.0)  # sigmoid = 1: the ungated model
        gated = m.sample(obs, num_samples=2, steps=3, seed=0)
        gate, m.motion_gate = m.motion_gate, None
        ungated = m.sample(obs, num_samples=2, steps=3, seed=0)
    torch.testing.assert_close(gated, ungated)
    assert float((ungated - start[:, None, :, None]).abs().amax()) > 1e-3  # it did move something
    m.motion_gate = gate


def test_the_gate_learns_which_points_move(make_small_config, batch):
    """Trained on its cross-entropy alone, the gate opens on the moving points and closes on the rest."""
    torch.manual_seed(0)
    m = TraceGen(_gated(make_small_config)).train()
    _, moving = m.trace_ends(batch)
    assert bool(moving.any()) and bool((~moving).any())
    assert float(m.loss(batch)["loss_motion_gate"]) > 0  # part of the model's loss
    opt = torch.optim.Adam(m.motion_gate.parameters(), lr=1e-2)
    for _ in range(150):
        loss = m.motion_gate_loss(batch, m._conditions(batch)[3].motion_logits)
        opt.zero_grad()
        loss.backward()
        opt.step()
    m.eval()
    with torch.no_grad():
        gain = torch.sigmoid(m.locate(batch).motion_logits)
    assert float(gain[moving].mean()) > 0.8
    assert float(gain[~moving].mean()) < 0.2
