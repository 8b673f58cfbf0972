"""The goal net: heatmaps of where the lead ends and starts, read by the decoder as offsets, detached."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from tracegen.errors import ConfigError
from tracegen.model import TraceGen
from tracegen.model.goal import GOAL_WINDOW_CELLS, GoalNet, LeadPrior, Places, windowed_soft_argmax
from tracegen.model.keypoints import cell_centres, heatmap_divergence


def test_windowed_soft_argmax_ignores_mass_far_from_the_best_cell():
    grid = 8
    logits = torch.full((1, grid * grid), -20.0)
    logits[0, 2 * grid + 3] = 5.0  # the peak: row 2, column 3
    logits[0, 7 * grid + 7] = 4.5  # a second mode in the far corner
    centres = cell_centres(grid)
    plain = logits.softmax(-1) @ centres  # pulled towards the corner
    assert (plain - centres[2 * grid + 3]).norm() > 0.1
    torch.testing.assert_close(windowed_soft_argmax(logits, grid, GOAL_WINDOW_CELLS), centres[[2 * grid + 3]])


def test_windowed_soft_argmax_averages_inside_the_window():
    grid = 8
    logits = torch.full((1, grid * grid), -30.0)
    logits[0, [3 * grid + 3, 3 * grid + 4]] = 2.0  # two equal neighbours: halfway between them
    expected = (cell_centres(grid)[3 * grid + 3] + cell_centres(grid)[3 * grid + 4]) / 2
    torch.testing.assert_close(windowed_soft_argmax(logits, grid, 1)[0], expected)


def _squares(n: int, side: int, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """n RGB-D images (B, 5, side, side) of grey noise with one purple 6-px square; its centre (B, 2)."""
    pixels = torch.rand(n, 5, side, side, generator=generator) * 0.2 + 0.4
    pixels[:, 3] = 1.0  # depth, metres
    pixels[:, 4] = 1.0  # valid
    centre = torch.empty(n, 2)
    for i in range(n):
        x0, y0 = torch.randint(0, side - 6, (2,), generator=generator).tolist()
        pixels[i, :3, y0 : y0 + 6, x0 : x0 + 6] = torch.tensor([0.5, 0.1, 0.6])[:, None, None]
        centre[i] = torch.tensor([x0 + 3.0, y0 + 3.0]) / side
    return pixels, centre


def test_goal_net_learns_to_find_a_coloured_square_on_unseen_images():
    """What a table-top goal is: a place that looks a certain way. Trained on 64 images, tested on others."""
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    net = GoalNet(grid=8, channels=16, text_dim=4)
    train_px, train_goal = _squares(64, 32, g)
    test_px, test_goal = _squares(16, 32, g)
    text = torch.zeros(64, 4)
    before = (net(test_px, text[:16]).positions[:, 0] - test_goal).norm(dim=-1).median()
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    for _ in range(150):
        idx = torch.randint(64, (16,), generator=g)
        places = net(train_px[idx], text[idx])
        target = torch.stack([train_goal[idx], train_goal[idx]], dim=1)
        loss = heatmap_divergence(places.logits, target, 1.0).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    after = (net(test_px, text[:16]).positions[:, 0] - test_goal).norm(dim=-1).median()
    assert after < 0.06 < before  # within ~half a cell (1/8 = 0.125) of the square on unseen images


def _with_goal(make_small_config):
    cfg = make_small_config()
    fusion = dataclasses.replace(cfg.fusion, goal=True, keypoint_grid=8)
    return dataclasses.replace(cfg, fusion=fusion)


def test_goal_needs_the_local_condition(make_small_config):
    cfg = _with_goal(make_small_config)
    with pytest.raises(ConfigError, match="local_condition_dim"):
        dataclasses.replace(cfg, decoder=dataclasses.replace(cfg.decoder, local_condition_dim=0))


def test_the_local_condition_holds_the_offsets_to_both_places(make_small_config, batch):
    torch.manual_seed(0)
    m = TraceGen(_with_goal(make_small_config)).eval()
    m.local_proj = torch.nn.Identity()
    visual = [torch.zeros(3, s.num_tokens, s.dim) for s in m.streams.values()]
    places = torch.tensor([[0.2, 0.3], [0.7, 0.6]]).expand(3, 2, 2)
    raw, _ = m._local_condition(batch, visual, None, torch.zeros(3, m.text.dim), places)
    query = (m._query_grid(batch)[:, 0] + 1.0) / 2.0
    offsets = raw[..., -6:].reshape(3, -1, 2, 3)
    torch.testing.assert_close(offsets[..., :2], places[:, None] - query[:, :, None], atol=1e-6, rtol=0)
    assert m.locate(batch).places.positions.shape == (3, 2, 2)


def test_goal_loss_prefers_maps_on_the_lead_and_only_it_trains_the_net(make_small_config, batch):
    torch.manual_seed(0)
    m = TraceGen(_with_goal(make_small_config))
    target, has = m.keypoint_places(batch, "lead")
    assert bool(has.all())
    centres = cell_centres(8)
    nearest = (target[..., None, :] - centres).pow(2).sum(-1).argmin(-1)  # (B, 2)
    good = torch.full((3, 2, 64), -10.0).scatter(-1, nearest[..., None], 10.0)
    bad = torch.full((3, 2, 64), -10.0).scatter(-1, (nearest[..., None] + 27) % 64, 10.0)
    pos = torch.zeros(3, 2, 2)
    assert m.goal_loss(batch, Places(pos, good)) < m.goal_loss(batch, Places(pos, bad))
    m.train()
    _, _, local, _ = m._conditions(batch)
    local.sum().backward()  # the decoder's input: no gradient may reach the goal net through it
    assert all(p.grad is None or p.grad.abs().sum() == 0 for p in m.goal_net.parameters())
    m.zero_grad()
    out = m.loss(batch)
    assert out["loss_goal"] > 0
    out["loss"].backward()
    assert m.goal_net.out.weight.grad.abs().sum() > 0


def test_in_training_the_decoder_reads_the_traces_places_with_noise_and_in_eval_the_nets(
    make_small_config, batch
):
    torch.manual_seed(0)
    cfg = _with_goal(make_small_config)
    m = TraceGen(dataclasses.replace(cfg, fusion=dataclasses.replace(cfg.fusion, goal_noise=0.0)))
    target, _ = m.keypoint_places(batch, "lead")
    places = m.locate(batch).places
    m.train()
    torch.testing.assert_close(m._places_read(batch, places)[0], target)
    m.eval()
    torch.testing.assert_close(m._places_read(batch, places)[0], places.positions)
    noisy = TraceGen(cfg).train()  # goal_noise 0.03 by default
    read, _ = noisy._places_read(batch, places, torch.Generator().manual_seed(0))
    spread = (read - target).std().item()
    assert 0.01 < spread < 0.06


def test_lead_prior_moves_gated_points_by_the_step_on_a_schedule_that_ends_there():
    torch.manual_seed(0)
    prior = LeadPrior(local_dim=4, steps=5, hidden=8)
    with torch.no_grad():
        prior.profile_logits.copy_(torch.tensor([0.0, 1.0, -1.0, 2.0, 0.5]))
        prior.gate[-1].weight.zero_()
        prior.gate[-1].bias.fill_(30.0)  # gate = 1
    profile = prior.profile()
    assert bool((profile[1:] > profile[:-1]).all()) and profile[-1].item() == pytest.approx(1.0)
    step = torch.tensor([[2.0, -1.0, 3.0]])
    out = prior(torch.randn(1, 3, 4), step)  # (1, 3 points, 5 steps, 3)
    expected = profile[:, None] * torch.tensor([2.0, -1.0, 0.0])  # z gain starts at 0
    torch.testing.assert_close(out[0, 1], expected)


def test_with_the_prior_and_a_silent_decoder_every_gated_point_ends_at_start_plus_goal_step(
    make_small_config, batch
):
    """The whole path: places -> normalised step -> prior -> sampler -> de-normalised absolute trace."""
    torch.manual_seed(0)
    cfg = _with_goal(make_small_config)
    cfg = dataclasses.replace(cfg, fusion=dataclasses.replace(cfg.fusion, goal_prior=True))
    m = TraceGen(cfg).eval()
    with torch.no_grad():
        m.lead_prior.gate[-1].weight.zero_()
        m.lead_prior.gate[-1].bias.fill_(30.0)
    places = torch.tensor([[0.6, 0.7], [0.2, 0.3]]).expand(3, 2, 2)  # goal, start
    m.goal_net.forward = lambda pixels, instruction: Places(places.clone(), torch.zeros(3, 2, 64))
    m.decoder.forward = lambda x, t, cond, mask=None, local=None: torch.zeros_like(x)
    uvz = m.sample(batch, steps=3, seed=0)[:, 0]  # (B, N, L+1, 3)
    moved = uvz[:, :, -1, :2] - uvz[:, :, 0, :2]
    torch.testing.assert_close(
        moved, (places[:, 0] - places[:, 1])[:, None].expand_as(moved), atol=1e-5, rtol=0
    )


def test_goal_prior_needs_the_goal_and_clean_trace_prediction(make_small_config):
    cfg = make_small_config()
    with pytest.raises(ConfigError, match="goal_prior"):
        dataclasses.replace(cfg.fusion, goal_prior=True)
    with_goal = _with_goal(make_small_config)
    fusion = dataclasses.replace(with_goal.fusion, goal_prior=True)
    with pytest.raises(ConfigError, match="goal_prior"):
        dataclasses.replace(
            with_goal, fusion=fusion, flow=dataclasses.replace(with_goal.flow, prediction="velocity")
        )


def _with_end_effector(batch, has=(True, False, True)):
    """The batch plus an end-effector track: it moves from (0.3, 0.4, 0.9) to (0.7, 0.2, 0.8) over the
    valid steps (held after them); sample 1 has none."""
    valid = batch["valid"]
    frac = (valid.long().cumsum(1) - 1).clamp_min(0).float()
    frac = frac / frac.amax(dim=1, keepdim=True).clamp_min(1.0)
    start, end = torch.tensor([0.3, 0.4, 0.9]), torch.tensor([0.7, 0.2, 0.8])
    ee = start + frac[..., None] * (end - start)
    out = dict(batch)
    out["ee_uvz"] = torch.where(torch.tensor(has)[:, None, None], ee, torch.zeros_like(ee))
    out["has_ee"] = torch.tensor(has)
    return out


def test_goal_places_are_the_end_effectors_own_where_the_sample_has_its_track(make_small_config, batch):
    m = TraceGen(_with_goal(make_small_config))
    lead, _ = m.keypoint_places(batch, "lead")
    with_ee = _with_end_effector(batch)
    places, has = m.keypoint_places(with_ee, "lead")
    expected = torch.tensor([[0.7, 0.2], [0.3, 0.4]])
    torch.testing.assert_close(places[0], expected)
    torch.testing.assert_close(places[2], expected)
    torch.testing.assert_close(places[1], lead[1])  # no track: the lead
    assert bool(has.all())
    cfg = _with_goal(make_small_config)
    by_lead = TraceGen(dataclasses.replace(cfg, fusion=dataclasses.replace(cfg.fusion, goal_source="lead")))
    torch.testing.assert_close(by_lead.keypoint_places(with_ee, "lead")[0], lead)


def test_goal_depth_maps_learn_where_in_depth_the_end_effector_is_and_set_the_priors_depth_step(
    make_small_config, batch
):
    torch.manual_seed(0)
    cfg = _with_goal(make_small_config)
    fusion = dataclasses.replace(cfg.fusion, goal_depth=True, goal_prior=True, goal_noise=0.0)
    m = TraceGen(dataclasses.replace(cfg, fusion=fusion))
    with_ee = _with_end_effector(batch)
    with_ee["depth"] = torch.full_like(batch["depth"], 1.0)  # a wall 1 m away
    logits = torch.zeros(3, 2, 64)
    # The end-effector ends 0.2 m and starts 0.1 m in front of the wall: maps of -0.2 / -0.1 are right.
    right = torch.stack([torch.full((3, 8, 8), -0.2), torch.full((3, 8, 8), -0.1)], dim=1)
    assert m.goal_depth_loss(with_ee, right).item() == pytest.approx(0.0, abs=1e-6)
    assert m.goal_depth_loss(with_ee, torch.zeros_like(right)).item() > 0.5
    assert m.goal_depth_loss(batch, right).item() == 0.0  # no track, no depth supervision
    places = Places(torch.tensor([[0.5, 0.5], [0.2, 0.2]]).expand(3, 2, 2), logits, right)
    m.eval()  # the net's places: the depth image there plus its maps
    _, z = m._places_read(with_ee, places)
    torch.testing.assert_close(z, torch.tensor([0.8, 0.9]).expand(3, 2))
    m.train()  # the teacher: the track's own depths where there is one
    _, z = m._places_read(with_ee, places)
    torch.testing.assert_close(z[0], torch.tensor([0.8, 0.9]))
    step = m._place_step(with_ee, torch.tensor([[0.7, 0.2], [0.3, 0.4]]).expand(3, 2, 2), z)
    scale = torch.tensor(m.config.trace.increment_scale)
    torch.testing.assert_close(step[0] * scale, torch.tensor([0.4, -0.2, -0.1]), atol=1e-5, rtol=0)
    assert m.lead_prior.z_gain.item() == 1.0  # the depth step is meaningful: the prior starts using it


def test_the_lead_prior_can_follow_a_given_path_instead_of_the_straight_step():
    """``fusion.prior_path="ee_track"``: each gated point moves by its gate times the given path, whatever
    the step; without a path, along the step on the learned schedule."""
    torch.manual_seed(0)
    prior = LeadPrior(local_dim=4, steps=5, hidden=8)
    local = torch.randn(1, 3, 4)
    step = torch.tensor([[1.0, 2.0, 0.0]])
    path = torch.tensor(
        [[[0.0, 1.0, -1.0], [1.0, 2.0, -2.0], [3.0, 1.0, 0.5], [2.0, 0.0, 1.0], [1.0, 2.0, 0.0]]]
    )
    out = prior(local, step, path)  # (1, 3, 5, 3)
    gate = torch.sigmoid(prior.gate(local))[0, :, 0]  # (3,)
    torch.testing.assert_close(out[0], gate[:, None, None] * path[0][None])
    straight = prior(local, step)
    torch.testing.assert_close(straight[0, :, -1], gate[:, None] * step[0])  # ends at the step
