"""Learning works end to end: the ``tiny`` structure (real MiniLM text encoder, conv encoders from scratch)
overfits one synthetic sample, and its sampled trace matches it far better than zero motion."""

from __future__ import annotations

import pytest
import torch

from tracegen.model import TraceGen, load_config
from tracegen.model.synthetic import SyntheticSpec, average_displacement_error, synthetic_batch
from tracegen.train.trainer import fit_normalization

STEPS = 300
REPEAT = 4


@pytest.fixture(scope="module")
def trained():
    torch.manual_seed(0)
    cfg = load_config(
        "tiny",
        [
            "rgb_primary.image_size=32", "rgb_primary.conv_channels=[16,32,64]",
            "depth.image_size=32", "depth.conv_channels=[8,16,16]", "text.max_length=8",
            "fusion.width=64", "decoder.num_layers=2", "decoder.num_heads=2", "decoder.head_dim=64",
            "decoder.time_embed_dim=64", "trace.grid_size=10", "flow.cond_drop_prob=0",
            # the generative schedule (the paper presets'): the solver test below compares ODE integrators,
            # which tiny's regression limit (time_shift 1000) collapses onto one step
            "flow.time_shift=1.0",
            # without the end-point head: this module tests the flow (losses, solvers), not the head, and
            # the head's 32 x 32 maps would dominate these tiny 32 px images (benchmarks/model_overfit.py
            # measures the full preset); nor the goal net, its lead prior, the end-effector head and the
            # motion gate (their own tests)
            "fusion.endpoints=false", "fusion.goal_prior=false", "fusion.prior_path=step",
            "fusion.ee_path_loss=0.0", "fusion.ee_via=false", "fusion.ee_height_legs=false",
            "fusion.ee_height=false", "fusion.ee_track=false", "fusion.goal=false",
            "fusion.motion_gate=false",
        ],
    )  # fmt: skip
    spec = SyntheticSpec(height=32, width=32, speed=0.04, block=0.5, min_valid=20)
    one = synthetic_batch(1, trace=cfg.trace, spec=spec, seed=3)
    # the preset fits its target scale on the training data (what the trainer does before step 1)
    cfg = fit_normalization([{k: v[0] for k, v in one.items()}], cfg, 1)
    model = TraceGen(cfg).train()
    # the same sample REPEAT times per step: fresh t and noise for each copy (a lower-variance gradient)
    batch = {
        k: (v.repeat_interleave(REPEAT, 0) if isinstance(v, torch.Tensor) else v * REPEAT)
        for k, v in one.items()
    }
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
    return model.eval(), one, {k: v[:1] for k, v in frozen.items()}, losses


def _moving_ade(pred, target, valid):
    moving = (target[0, :, -1, :2] - target[0, :, 0, :2]).norm(dim=-1) > 1e-6
    return average_displacement_error(pred[:, :, moving], target[:, moving], valid)


def test_loss_falls(trained):
    _, _, _, losses = trained
    first, last = sum(losses[:20]) / 20, sum(losses[-20:]) / 20
    assert last < 0.2 * first, (first, last)


def test_sampled_trace_reproduces_the_training_trace(trained):
    model, batch, frozen, _ = trained
    pred = model.sample(batch, num_samples=4, steps=20, solver="heun", seed=0, frozen=frozen)
    zero_motion = batch["uvz"][:, :, :1].expand_as(batch["uvz"])
    ade = average_displacement_error(pred, batch["uvz"], batch["valid"]).item()
    baseline = average_displacement_error(zero_motion, batch["uvz"], batch["valid"]).item()
    ade_moving = _moving_ade(pred, batch["uvz"], batch["valid"]).item()
    baseline_moving = _moving_ade(zero_motion[:, None], batch["uvz"], batch["valid"]).item()
    assert baseline_moving > 0.2
    assert ade_moving < 0.35 * baseline_moving, (ade_moving, baseline_moving)
    assert ade < baseline, (ade, baseline)  # static points (most of the grid) included


def test_euler_1000_and_heun_20_agree_on_a_trained_model(trained):
    model, batch, frozen, _ = trained
    euler = model.sample(batch, num_samples=1, steps=1000, solver="euler", seed=1, frozen=frozen)
    heun = model.sample(batch, num_samples=1, steps=20, solver="heun", seed=1, frozen=frozen)
    euler10 = model.sample(batch, num_samples=1, steps=10, solver="euler", seed=1, frozen=frozen)
    gap = (euler - heun)[..., :2].abs().mean().item()
    gap_coarse = (euler - euler10)[..., :2].abs().mean().item()
    # how far the moving points move (the static majority of the grid would make any gap look large)
    disp = (batch["uvz"] - batch["uvz"][:, :, :1])[..., :2].abs()
    moving = disp.amax(dim=(2, 3)) > 1e-6  # (B, N)
    motion = disp[moving].mean().item()
    assert gap < 0.05 * motion, (gap, motion, gap_coarse)
    assert gap < gap_coarse  # and Heun 20 is closer to the fine solution than a coarse Euler
