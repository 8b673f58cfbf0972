"""Learning works end to end: the ``tiny`` structure (real MiniLM text encoder, conv encoders from scratch)
overfits one synthetic sample, and its sampled trace matches it far better than zero motion."""

from __future__ import annotations

import pytest
import torch

from tracegen.model import TraceGen, load_config
from tracegen.model.synthetic import SyntheticSpec, average_displacement_error, synthetic_batch

STEPS = 300


@pytest.fixture(scope="module")
def trained():
    torch.manual_seed(0)
    cfg = load_config(
        "tiny",
        [
            "rgb_primary.image_size=32",
            "rgb_primary.conv_channels=[16,32,64]",
            "depth.image_size=32",
            "depth.conv_channels=[8,16,16]",
            "text.max_length=8",
            "fusion.width=64",
            "decoder.num_layers=2",
            "decoder.num_heads=2",
            "decoder.head_dim=32",
            "decoder.time_embed_dim=64",
            "decoder.patch_size=4",
            "flow.cond_drop_prob=0",
        ],
    )
    model = TraceGen(cfg).train()
    batch = synthetic_batch(1, spec=SyntheticSpec(height=32, width=32, min_valid=20), seed=3)
    frozen = model.encode_frozen(batch)
    opt = torch.optim.AdamW(model.trainable_parameters(), lr=2e-3, weight_decay=0.0)
    gen = torch.Generator().manual_seed(0)
    losses = []
    for _ in range(STEPS):
        loss = model.loss(batch, frozen=frozen, generator=gen)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    return model.eval(), batch, frozen, losses


def test_loss_falls(trained):
    _, _, _, losses = trained
    first, last = sum(losses[:20]) / 20, sum(losses[-20:]) / 20
    assert last < 0.35 * first, (first, last)


def test_sampled_trace_reproduces_the_training_trace(trained):
    model, batch, frozen, _ = trained
    pred = model.sample(batch, num_samples=4, steps=20, solver="heun", seed=0, frozen=frozen)
    zero_motion = batch["uvz"][:, :, :1].expand_as(batch["uvz"])
    ade = average_displacement_error(pred, batch["uvz"], batch["valid"]).item()
    baseline = average_displacement_error(zero_motion, batch["uvz"], batch["valid"]).item()
    assert baseline > 0.02
    assert ade < 0.3 * baseline, (ade, baseline)


def test_euler_1000_and_heun_20_agree_on_a_trained_model(trained):
    model, batch, frozen, _ = trained
    euler = model.sample(batch, num_samples=2, steps=1000, solver="euler", seed=1, frozen=frozen)
    heun = model.sample(batch, num_samples=2, steps=20, solver="heun", seed=1, frozen=frozen)
    euler10 = model.sample(batch, num_samples=2, steps=10, solver="euler", seed=1, frozen=frozen)
    gap = (euler - heun)[..., :2].abs().mean().item()
    gap_coarse = (euler - euler10)[..., :2].abs().mean().item()
    motion = (batch["uvz"] - batch["uvz"][:, :, :1])[..., :2].abs().mean().item()
    assert gap < 0.05 * motion, (gap, motion)
    assert gap < gap_coarse  # and Heun 20 is closer to the fine solution than a coarse Euler
