"""The end-point head: per query point a distribution over image cells of where that point ends."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from tracegen.errors import ConfigError
from tracegen.model import TraceGen
from tracegen.model.endpoints import EndpointHead, Endpoints
from tracegen.model.keypoints import cell_centres


def _head() -> EndpointHead:
    torch.manual_seed(0)
    return EndpointHead(point_dim=2, cell_dim=1, grid=4, dim=8, num_frequencies=1)


def test_a_strong_stay_keeps_each_point_on_its_own_cell():
    head = _head()
    with torch.no_grad():
        head.q_out.weight.zero_()
        head.q_out.bias.zero_()
        head.stay.weight.zero_()
        head.stay.bias.fill_(20.0)
    query = cell_centres(4)[[0, 5, 14]][None]  # three points on three cell centres
    out = head(torch.zeros(1, 3, 2), query, torch.zeros(1, 16, 1))
    torch.testing.assert_close(out.positions, query, atol=1e-4, rtol=0)
    assert out.logits.shape == (1, 3, 16)


def test_without_stay_a_point_goes_to_the_cell_its_query_matches():
    head = _head()
    with torch.no_grad():
        for lin in (head.q_out, head.stay):
            lin.weight.zero_()
            lin.bias.zero_()
        head.stay.bias.fill_(-30.0)  # softplus ~ 0: no pull to the own cell
        head.q_out.bias.fill_(1.0)  # every query is (1, ..., 1)
        head.key[0] = torch.nn.Identity()  # no LayerNorm: keys see the raw cell feature
        head.key[1].weight.zero_()
        head.key[1].bias.zero_()
        head.key[1].weight[:, 0] = 60.0  # key = 60 x the cell's feature
    cells = torch.zeros(1, 16, 1)
    cells[0, 9] = 1.0  # cell (row 2, col 1)
    out = head(torch.zeros(1, 2, 2), cell_centres(4)[[0, 15]][None], cells)
    torch.testing.assert_close(out.positions[0], cell_centres(4)[[9, 9]], atol=1e-4, rtol=0)


def _with_endpoints(make_small_config, **kw):
    cfg = make_small_config()
    fusion = dataclasses.replace(cfg.fusion, endpoints=True, keypoint_grid=8, **kw)
    return dataclasses.replace(cfg, fusion=fusion)


def test_endpoints_need_the_local_condition(make_small_config):
    cfg = _with_endpoints(make_small_config)
    with pytest.raises(ConfigError, match="local_condition_dim"):
        dataclasses.replace(cfg, decoder=dataclasses.replace(cfg.decoder, local_condition_dim=0))


def test_the_local_condition_holds_the_step_to_each_points_expected_end(make_small_config, batch):
    torch.manual_seed(0)
    m = TraceGen(_with_endpoints(make_small_config)).eval()
    m.local_proj = torch.nn.Identity()
    visual = [torch.zeros(3, s.num_tokens, s.dim) for s in m.streams.values()]
    raw, ends = m._local_condition(batch, visual, None, torch.zeros(3, m.text.dim))
    grid = m._query_grid(batch)
    query = (grid[:, 0] + 1.0) / 2.0
    torch.testing.assert_close(raw[..., -3:-1], ends.positions - query, atol=1e-6, rtol=0)
    assert m.locate(batch).endpoints.positions.shape == (3, query.shape[1], 2)


def test_endpoint_loss_prefers_maps_on_where_the_traces_end_and_trains_the_head(make_small_config, batch):
    torch.manual_seed(0)
    m = TraceGen(_with_endpoints(make_small_config, endpoint_supervision=1.0))
    ends, _ = m.trace_ends(batch)
    centres = cell_centres(8)
    nearest = (ends[..., None, :] - centres).pow(2).sum(-1).argmin(-1)  # (B, N) cell of each end
    good = torch.full((*nearest.shape, 64), -10.0).scatter(-1, nearest[..., None], 10.0)
    bad = torch.full((*nearest.shape, 64), -10.0).scatter(-1, (nearest[..., None] + 27) % 64, 10.0)
    pos = torch.zeros(*nearest.shape, 2)
    assert m.endpoint_loss(batch, Endpoints(pos, good)) < m.endpoint_loss(batch, Endpoints(pos, bad))
    m.train()
    out = m.loss(batch)
    assert out["loss_endpoints"] > 0
    out["loss"].backward()
    assert m.endpoint_head.q_out.weight.grad.abs().sum() > 0
    assert m.endpoint_net.net[0].weight.grad.abs().sum() > 0


def test_a_strong_follow_sends_each_point_along_the_lead():
    """follow: with a strong "moves with the lead" strength and no stay, every point ends at its query
    position plus the lead's displacement."""
    torch.manual_seed(0)
    head = EndpointHead(point_dim=2, cell_dim=1, grid=4, dim=8, num_frequencies=1, follow=True)
    with torch.no_grad():
        for lin in (head.q_out, head.stay, head.follow):
            lin.weight.zero_()
            lin.bias.zero_()
        head.stay.bias.fill_(-30.0)
        head.follow.bias.fill_(20.0)
    query = cell_centres(4)[[0, 5]][None]  # cells (0, 0) and (1, 1)
    lead = torch.tensor([[0.5, 0.25]])  # two cells right, one down
    out = head(torch.zeros(1, 2, 2), query, torch.zeros(1, 16, 1), lead)
    torch.testing.assert_close(out.positions, query + lead[:, None], atol=1e-4, rtol=0)
    with pytest.raises(ValueError, match="lead"):
        head(torch.zeros(1, 2, 2), query, torch.zeros(1, 16, 1))


def test_follow_needs_supervised_keypoints_and_trains(make_small_config, batch):
    with pytest.raises(ConfigError, match="endpoint_follow"):
        _with_endpoints(make_small_config, endpoint_follow=True)
    cfg = _with_endpoints(
        make_small_config,
        endpoint_follow=True,
        keypoints=2,
        keypoint_source="pixels",
        keypoint_supervision=0.05,
        keypoint_target="lead",
    )
    torch.manual_seed(0)
    m = TraceGen(cfg).train()
    m.loss(batch)["loss"].backward()
    assert m.endpoint_head.follow.weight.grad.abs().sum() > 0


def test_endpoint_target_lead_ignores_the_ends_of_the_slower_moving_points(make_small_config, batch):
    """endpoint_target=lead: a map wrong only on a slow mover (an arm link) costs nothing; wrong on a
    lead point it does."""
    cfg = _with_endpoints(make_small_config, endpoint_target="lead", lead_fraction=0.7)
    m = TraceGen(cfg)
    b = {k: (v.clone() if isinstance(v, torch.Tensor) else v) for k, v in batch.items()}
    steps = b["uvz"].shape[2]
    b["valid"] = torch.ones_like(b["valid"])
    b["visible"] = torch.ones_like(b["visible"])
    b["uvz"][..., :2] = 0.5
    b["uvz"][:, 0, :, 0] = torch.linspace(0.5, 0.9, steps)  # point 0: the lead
    b["uvz"][:, 1, :, 1] = torch.linspace(0.5, 0.6, steps)  # point 1: a slow mover
    assert m.lead_points(b)[:, :2].tolist() == [[True, False]] * 3
    ends, _ = m.trace_ends(b)
    nearest = (ends[..., None, :] - cell_centres(8)).pow(2).sum(-1).argmin(-1)
    good = torch.full((*nearest.shape, 64), -10.0).scatter(-1, nearest[..., None], 10.0)
    pos = torch.zeros(*nearest.shape, 2)
    for point, costs in ((1, False), (0, True)):
        bad = good.clone()
        bad[:, point] = good[:, point].roll(27, dims=-1)
        worse = m.endpoint_loss(b, Endpoints(pos, bad)) - m.endpoint_loss(b, Endpoints(pos, good))
        assert bool(worse > 1e-3) is costs, point


def test_keys_without_position_score_the_same_content_the_same_anywhere():
    """endpoint_key_position=False: two cells showing the same thing get the same logit (no stay pull),
    so the head cannot tie an end to a place; with position codes they differ."""
    torch.manual_seed(0)
    cells = torch.zeros(1, 16, 1)
    cells[0, [2, 13]] = 1.0  # the same content at two far-apart cells
    for key_position, same in ((False, True), (True, False)):
        head = EndpointHead(2, 1, 4, 8, 2, key_position=key_position)
        with torch.no_grad():
            head.stay.weight.zero_()
            head.stay.bias.fill_(-30.0)
        logits = head(torch.randn(1, 3, 2), cell_centres(4)[[0, 6, 9]][None], cells).logits[0]
        assert torch.allclose(logits[:, 2], logits[:, 13], atol=1e-5) is same
