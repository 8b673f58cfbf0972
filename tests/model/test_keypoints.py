"""Spatial soft-argmax keypoints: positions in image fractions, condition tokens, offsets per query point."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch

from tracegen.errors import ConfigError
from tracegen.model import TraceGen
from tracegen.model.config import FusionConfig
from tracegen.model.keypoints import Keypoints, SpatialKeypoints, cell_centres, fourier_features


def test_cell_centres_are_row_major_image_fractions():
    c = cell_centres(4)
    assert c.shape == (16, 2)
    # token r * 4 + col of a row-major (flatten(2)) feature map sits at u = (col + .5) / 4, v = (r + .5) / 4
    assert c[1 * 4 + 3].tolist() == [0.875, 0.375]
    assert c[0].tolist() == [0.125, 0.125]


def test_fourier_features_by_hand():
    xy = torch.tensor([[0.25, 0.5]])
    f = fourier_features(xy, 2)
    expected = [0.25, 0.5, math.sin(math.pi * 0.25), math.sin(2 * math.pi * 0.25)]
    expected += [math.sin(math.pi * 0.5), math.sin(2 * math.pi * 0.5)]
    expected += [math.cos(math.pi * 0.25), math.cos(2 * math.pi * 0.25)]
    expected += [math.cos(math.pi * 0.5), math.cos(2 * math.pi * 0.5)]
    torch.testing.assert_close(f[0], torch.tensor(expected), atol=1e-6, rtol=0)


def test_a_peaked_attention_map_returns_its_cell_and_the_features_there():
    kp = SpatialKeypoints(dim=3, grid=4, num_keypoints=2, width=8, num_frequencies=1)
    tokens = torch.zeros(1, 16, 3)
    tokens[0, 6, 0] = 1.0  # cell (row 1, col 2)
    tokens[0, 9, 1] = 1.0  # cell (row 2, col 1)
    with torch.no_grad():
        kp.logits.weight.zero_()
        kp.logits.bias.zero_()
        kp.logits.weight[0, 0] = 60.0  # keypoint 0 looks for channel 0, keypoint 1 for channel 1
        kp.logits.weight[1, 1] = 60.0
    xy, tok, logits = kp(tokens)
    torch.testing.assert_close(xy[0], torch.tensor([[0.625, 0.375], [0.375, 0.625]]), atol=1e-6, rtol=0)
    assert tok.shape == (1, 2, 8)
    assert logits.shape == (1, 2, 16) and int(logits[0, 0].argmax()) == 6 and int(logits[0, 1].argmax()) == 9
    # uniform attention (no feature) -> the image centre
    xy0, _, _ = kp(torch.zeros(1, 16, 3))
    torch.testing.assert_close(xy0, torch.full((1, 2, 2), 0.5))


def test_local_condition_holds_offsets_from_each_query_point_to_each_keypoint(make_small_config, batch):
    cfg = make_small_config()
    cfg = dataclasses.replace(cfg, fusion=dataclasses.replace(cfg.fusion, keypoints=3))
    torch.manual_seed(0)
    m = TraceGen(cfg).eval()
    assert m.num_cond_tokens == m.fusion.num_visual_tokens + 3 + m.text.num_tokens
    cond, mask = m.conditions(batch)[:2]
    assert cond.shape[1] == m.num_cond_tokens and mask[:, : m.num_visual_tokens].all()
    m.local_proj = torch.nn.Identity()  # expose the raw per-point channels
    keypoints = torch.tensor([[0.5, 0.5], [0.1, 0.9], [0.9, 0.2]]).expand(3, -1, -1)
    visual = [torch.zeros(3, s.num_tokens, s.dim) for s in m.streams.values()]
    raw, _ = m._local_condition(batch, visual, keypoints)
    per_keypoint = raw[..., -9:].reshape(3, -1, 3, 3)
    offsets = per_keypoint[..., :2]
    g = cfg.trace.grid_size
    h, w = batch["image"].shape[-2:]
    # query point 0 is the top-left grid pixel; its centre in image fractions
    from tracegen.model.preprocessing import grid_fractions

    uv0 = grid_fractions(h, w, g, torch.device("cpu"))[0]
    centre = (uv0 * torch.tensor([w, h]) + 0.5) / torch.tensor([w, h])
    torch.testing.assert_close(offsets[0, 0], keypoints[0] - centre, atol=1e-6, rtol=0)


def test_local_condition_holds_the_depth_step_to_each_keypoint(make_small_config, batch):
    cfg = make_small_config()
    cfg = dataclasses.replace(cfg, fusion=dataclasses.replace(cfg.fusion, keypoints=2))
    m = TraceGen(cfg).eval()
    m.local_proj = torch.nn.Identity()
    b = dict(batch)
    h, w = b["image"].shape[-2:]
    depth = torch.full((3, 1, h, w), 1.0)
    depth[:, :, : h // 2] = 0.6  # the top half is 0.4 m nearer
    b["depth"], b["has_depth"] = depth, torch.ones(3, dtype=torch.bool)
    keypoints = torch.tensor([[0.5, 0.25], [0.5, 0.75]]).expand(3, -1, -1)  # one in each half
    visual = [torch.zeros(3, s.num_tokens, s.dim) for s in m.streams.values()]
    dz = m._local_condition(b, visual, keypoints)[0][..., -6:].reshape(3, -1, 2, 3)[..., 2]
    last = dz.shape[1] - 1  # the bottom-right query point, on the 1.0 m half
    torch.testing.assert_close(dz[0, last], torch.tensor([-0.4, 0.0]), atol=1e-5, rtol=0)
    torch.testing.assert_close(dz[0, 0], torch.tensor([0.0, 0.4]), atol=1e-5, rtol=0)
    b["has_depth"] = torch.zeros(3, dtype=torch.bool)  # no depth: no depth step
    assert m._local_condition(b, visual, keypoints)[0][..., -6:].reshape(3, -1, 2, 3)[..., 2].abs().max() == 0


def test_heatmap_divergence_is_zero_on_the_target_and_prefers_the_right_cell():
    from tracegen.model.keypoints import heatmap_divergence

    place = torch.tensor([[0.625, 0.375]])  # the centre of cell (row 1, col 2) of a 4 x 4 grid
    d2 = (cell_centres(4) - place[:, None]).pow(2).sum(-1) * 16
    exact = -0.5 * d2 / 0.7**2
    assert heatmap_divergence(exact, place, 0.7).item() == pytest.approx(0.0, abs=1e-6)
    right, wrong = torch.full((1, 16), -5.0), torch.full((1, 16), -5.0)
    right[0, 6], wrong[0, 9] = 5.0, 5.0
    assert heatmap_divergence(right, place, 0.7) < heatmap_divergence(wrong, place, 0.7)
    assert heatmap_divergence(torch.zeros(1, 16), place, 0.7).item() > 0


def test_keypoints_train_and_need_the_local_condition(make_small_config, batch):
    cfg = make_small_config()
    with pytest.raises(ConfigError, match="local_condition_dim"):
        dataclasses.replace(
            cfg,
            fusion=dataclasses.replace(cfg.fusion, keypoints=4),
            decoder=dataclasses.replace(cfg.decoder, local_condition_dim=0),
        )
    cfg = dataclasses.replace(cfg, fusion=dataclasses.replace(cfg.fusion, keypoints=4))
    torch.manual_seed(0)
    m = TraceGen(cfg).train()
    m.loss(batch)["loss"].backward()
    assert m.keypoints.logits.weight.grad.abs().sum() > 0
    assert m.keypoints.proj.weight.grad.abs().sum() > 0


def test_pixel_keypoint_features_are_laid_out_like_the_cell_centres():
    from tracegen.model.keypoints import PixelKeypointNet

    torch.manual_seed(0)
    net = PixelKeypointNet(grid=8, channels=4)
    pixels = torch.zeros(1, 5, 64, 96)
    changed = pixels.clone()
    changed[:, :3, 8:16, 72:84] = 1.0  # a bright patch around u = 0.81, v = 0.19
    delta = (net(changed) - net(pixels)).abs().sum(-1)[0]  # (64,)
    u, v = cell_centres(8)[int(delta.argmax())].tolist()
    assert abs(u - 0.81) < 0.1 and abs(v - 0.19) < 0.1


def test_pixel_keypoints_train(make_small_config, batch):
    cfg = make_small_config()
    cfg = dataclasses.replace(
        cfg, fusion=dataclasses.replace(cfg.fusion, keypoints=2, keypoint_source="pixels", keypoint_grid=8)
    )
    torch.manual_seed(0)
    m = TraceGen(cfg).train()
    m.loss(batch)["loss"].backward()
    assert m.keypoint_net.net[0].weight.grad.abs().sum() > 0
    assert m.parameter_counts()["keypoints"][1] > 0


def test_keypoint_supervision_targets_where_the_moving_points_end_and_start(make_small_config, batch):
    cfg = make_small_config()
    cfg = dataclasses.replace(
        cfg, fusion=dataclasses.replace(cfg.fusion, keypoints=2, keypoint_supervision=1.0)
    )
    torch.manual_seed(0)
    m = TraceGen(cfg)
    b = {k: (v.clone() if isinstance(v, torch.Tensor) else v) for k, v in batch.items()}
    steps = b["uvz"].shape[2]
    b["valid"] = torch.ones_like(b["valid"])
    b["valid"][:, 20:] = False  # the last valid step is 19
    b["uvz"][..., :2] = 0.5  # everything static ...
    b["uvz"][:, :3, :, 0] = torch.linspace(0.2, 0.6, steps)  # ... but points 0-2, which move right in u
    start = torch.tensor([0.2, 0.5])
    end = torch.tensor([0.2 + 0.4 * 19 / (steps - 1), 0.5])
    exact = torch.stack([end, start])[None].expand(3, -1, -1)
    no_logits = torch.zeros(3, 2, 16)
    assert m.keypoint_loss(b, Keypoints(exact, no_logits)).item() == pytest.approx(0.0, abs=1e-9)
    off = exact + torch.tensor([[0.1, 0.0], [0.0, 0.0]])
    assert m.keypoint_loss(b, Keypoints(off, no_logits)).item() == pytest.approx(100 * 0.01, rel=1e-4)
    # the heatmap loss reads the maps: peaked on the goal's and the start's cells beats peaked elsewhere
    heat = dataclasses.replace(cfg, fusion=dataclasses.replace(cfg.fusion, keypoint_loss="heatmap"))
    mh = TraceGen(heat)
    cells = (exact * 4).long().clamp(0, 3)  # (3, 2, 2) cell column, row on a 4 x 4 grid
    good, bad = torch.full((3, 2, 16), -8.0), torch.full((3, 2, 16), -8.0)
    for k in range(2):
        good[:, k, cells[0, k, 1] * 4 + cells[0, k, 0]] = 8.0
        bad[:, k, (cells[0, k, 1] * 4 + cells[0, k, 0] + 8) % 16] = 8.0
    assert mh.keypoint_loss(b, Keypoints(exact, good)) < mh.keypoint_loss(b, Keypoints(exact, bad))
    with pytest.raises(ConfigError, match="keypoint_supervision"):
        dataclasses.replace(cfg.fusion, keypoints=1)


def test_locate_returns_the_keypoints_of_an_observation(make_small_config, small_model, batch):
    cfg = make_small_config()
    cfg = dataclasses.replace(cfg, fusion=dataclasses.replace(cfg.fusion, keypoints=2, keypoint_grid=8))
    found = TraceGen(cfg).eval().locate(batch).keypoints
    assert found.positions.shape == (3, 2, 2) and found.logits.shape[:2] == (3, 2)
    assert ((found.positions >= 0) & (found.positions <= 1)).all()
    assert all(x is None for x in small_model.locate(batch))  # nothing to locate configured


def test_lead_keypoints_follow_the_points_that_travel_farthest(make_small_config, batch):
    """keypoint_target=lead: the goal and start are those of the far-travelling points only (the
    end-effector), not the mean of every moving point (the arm's links too)."""
    cfg = make_small_config()
    fusion = dataclasses.replace(
        cfg.fusion, keypoints=2, keypoint_supervision=1.0, keypoint_target="lead", lead_fraction=0.7
    )
    m = TraceGen(dataclasses.replace(cfg, fusion=fusion))
    b = {k: (v.clone() if isinstance(v, torch.Tensor) else v) for k, v in batch.items()}
    steps = b["uvz"].shape[2]
    b["valid"] = torch.ones_like(b["valid"])
    b["uvz"][..., :2] = 0.5
    b["uvz"][:, :2, :, 0] = torch.linspace(0.2, 0.6, steps)  # the lead: 0.4 to the right
    b["uvz"][:, 2:5, :, 1] = torch.linspace(0.5, 0.6, steps)  # "arm": 0.1 down, less than 0.7 x 0.4
    places, has = m.keypoint_places(b)
    assert has.all()
    torch.testing.assert_close(places[0], torch.tensor([[0.6, 0.5], [0.2, 0.5]]), atol=1e-5, rtol=0)
    every = TraceGen(dataclasses.replace(cfg, fusion=dataclasses.replace(fusion, keypoint_target="moving")))
    goal_all = every.keypoint_places(b)[0][0, 0]
    torch.testing.assert_close(goal_all, torch.tensor([(2 * 0.6 + 3 * 0.5) / 5, (2 * 0.5 + 3 * 0.6) / 5]))
    with pytest.raises(ConfigError, match="lead_fraction"):
        dataclasses.replace(fusion, lead_fraction=0.0)


def test_dilated_pixel_layers_see_farther_than_two_plain_ones():
    """keypoint_layers=4: a cell's features change when a patch 5 cells away changes (receptive field
    2 + 2 + 4 = 8 cells), which two 3x3 layers (2 cells) cannot see."""
    from tracegen.model.keypoints import PixelKeypointNet

    torch.manual_seed(0)
    pixels = torch.zeros(1, 5, 16, 16)
    changed = pixels.clone()
    changed[:, :3, 0, 5] = 1.0  # one pixel at row 0, column 5 of a 16 x 16 grid
    for layers, sees in ((2, False), (4, True)):
        net = PixelKeypointNet(grid=16, channels=4, layers=layers)
        delta = (net(changed) - net(pixels)).abs().sum(-1)[0].reshape(16, 16)
        assert bool(delta[0, 0] > 1e-7) is sees, layers
    assert len(PixelKeypointNet(grid=8, channels=4, layers=4).net) == 8
    with pytest.raises(ConfigError, match="keypoint_layers"):
        FusionConfig(keypoint_layers=1)
