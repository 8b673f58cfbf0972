"""The end-effector head: its track from the goal net's places, learned from the logged track, predicted."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from tracegen.errors import ConfigError
from tracegen.model import TraceGen
from tracegen.model.ee_track import EndEffectorHead

from .test_goal import _with_end_effector, _with_goal


def _with_ee_head(make_small_config):
    cfg = _with_goal(make_small_config)
    return dataclasses.replace(cfg, fusion=dataclasses.replace(cfg.fusion, ee_track=True, goal_noise=0.0))


def test_untrained_head_goes_along_the_step_and_ends_at_it():
    torch.manual_seed(0)
    head = EndEffectorHead(text_dim=6, steps=5, hidden=16)
    step = torch.tensor([[2.0, -1.0, 0.5]])
    out = head(torch.randn(1, 6), step).displacement  # (1, 5, 3)
    torch.testing.assert_close(out[0, -1], step[0])
    along = out[0] @ step[0] / step[0].norm() ** 2  # share of the step at each output step
    assert bool((along[1:] >= along[:-1]).all())


@pytest.mark.parametrize("via", [False, True])
def test_end_at_goal_lands_the_last_step_on_the_step_whatever_the_residual(via):
    """fusion.ee_end_at_goal: a trained (nonzero) residual still shapes the path but cannot move its end
    in u, v; z keeps its residual (the dip's depth). Without the flag the same weights end elsewhere."""
    torch.manual_seed(0)
    kwargs = {"text_dim": 6, "steps": 5, "hidden": 16, "via": via}
    free, exact = EndEffectorHead(**kwargs), EndEffectorHead(**kwargs, end_at_goal=True)
    for p in free.parameters():
        torch.nn.init.normal_(p, std=0.5)
    exact.load_state_dict(free.state_dict())
    text, step = torch.randn(3, 6), torch.randn(3, 3)
    via_step = torch.randn(3, 3) if via else None
    with torch.no_grad():
        a = free(text, step, via_step=via_step).displacement
        b = exact(text, step, via_step=via_step).displacement
    assert float((a[:, -1, :2] - step[:, :2]).abs().max()) > 1e-2  # the residual moves the free end
    torch.testing.assert_close(b[:, -1, :2], step[:, :2])
    torch.testing.assert_close(b[..., 2], a[..., 2])
    assert float((b[:, :-1, :2] - a[:, :-1, :2]).abs().max()) > 1e-3  # the path is not the straight step


def test_ee_end_at_goal_needs_the_head(make_small_config):
    with pytest.raises(ConfigError, match="ee_end_at_goal"):
        dataclasses.replace(_with_goal(make_small_config).fusion, ee_end_at_goal=True)


def test_ee_track_needs_the_goal_net(make_small_config):
    fusion = make_small_config().fusion
    with pytest.raises(ConfigError, match="ee_track"):
        dataclasses.replace(fusion, ee_track=True)


def test_the_head_learns_the_logged_track_from_the_places(make_small_config, batch):
    """Its loss counts only samples with a track; training the head alone fits a track with a dip."""
    torch.manual_seed(0)
    m = TraceGen(_with_ee_head(make_small_config)).train()
    with_ee = _with_end_effector(batch)
    steps = with_ee["ee_uvz"].shape[1]
    dip = torch.sin(torch.linspace(0, np.pi, steps)) * 0.1  # down (away from the camera) and back
    with_ee["ee_uvz"][..., 2] += dip * with_ee["has_ee"][:, None].float()
    assert float(m.loss(batch)["loss_ee_track"]) == 0.0  # no track in the batch: nothing to learn
    first = float(m.loss(with_ee)["loss_ee_track"])
    assert first > 0
    opt = torch.optim.Adam(m.ee_head.parameters(), lr=3e-3)
    for _ in range(150):
        _, _, _, located = m._conditions(with_ee)
        loss = m.ee_track_loss(with_ee, located.ee_track)
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert float(loss.detach()) < 0.05 * first
    track = located.ee_track.detach()
    # Teacher-forced places (no noise): step 0 is the logged start, and the dip is reproduced.
    torch.testing.assert_close(track[0, 0, :2], with_ee["ee_uvz"][0, 0, :2])
    middle = steps // 2
    truth = with_ee["ee_uvz"][0, :, 2]
    assert float(truth[middle] - truth[0]) > 0.03  # the logged track dips away from the camera
    assert float(track[0, middle, 2] - track[0, 0, 2]) == pytest.approx(
        float(truth[middle] - truth[0]), abs=0.015
    )


def test_predicted_traces_carry_the_end_effector_track(make_small_config, batch):
    torch.manual_seed(0)
    m = TraceGen(_with_ee_head(make_small_config)).eval()
    rgb = (batch["image"][0].permute(1, 2, 0).numpy() * 255).astype(np.uint8)
    traces = m.predict(rgb, batch["depth"][0, 0].numpy(), "push it", steps=2)
    ee = np.asarray(traces[0].meta.extra["ee_uvz"])
    assert ee.shape == (m.config.trace.num_steps, 3) and np.isfinite(ee).all()
    start = m.locate({k: v[:1] for k, v in batch.items() if k != "uvz"}).places.positions[0, 1]
    np.testing.assert_allclose(ee[0, :2], start.numpy(), atol=1e-5)
    assert (ee[:, 2] > 0).all()


TILT, CAMERA_HEIGHT = np.deg2rad(50.0), 0.7
"""The table scene of the height tests: a camera 0.7 m over the table, tilted 50 degrees down."""


def _on_a_table(batch, heights):
    """The batch seen by that camera over a table (depth image, intrinsics) with the end-effector track
    of :func:`_with_end_effector` at ``heights`` (L+1,) metres over the table: its depths come from
    casting each step's ray in numpy. Returns (batch, depth_on_ray(uv (M, 2), height (M,)) -> z (M,))."""
    b, _, h, w = batch["image"].shape
    K = np.array([[50.0, 0.0, w / 2], [0.0, 50.0, h / 2], [0.0, 0.0, 1.0]])
    up = np.array([0.0, -np.cos(TILT), -np.sin(TILT)])  # the table's normal in the camera frame

    def depth_on_ray(uv: np.ndarray, height) -> np.ndarray:
        rays = np.linalg.solve(K, np.c_[uv * [w, h], np.ones(len(uv))].T).T  # z = 1
        return (np.asarray(height) - CAMERA_HEIGHT) / (rays @ up)

    v, u = np.meshgrid((np.arange(h) + 0.5) / h, (np.arange(w) + 0.5) / w, indexing="ij")
    table = depth_on_ray(np.c_[u.ravel(), v.ravel()], 0.0).reshape(h, w)
    out = _with_end_effector(batch)
    out["depth"] = torch.tensor(table, dtype=torch.float32).expand(b, 1, h, w).clone()
    out["has_depth"] = torch.ones(b, dtype=torch.bool)
    out["K"] = torch.tensor(K).expand(b, 3, 3).clone()
    out["has_K"] = torch.ones(b, dtype=torch.bool)
    out["image_wh"] = torch.tensor([[w, h]], dtype=torch.float64).expand(b, 2).clone()
    ee = out["ee_uvz"]
    for i in range(b):
        ee[i, :, 2] = torch.tensor(depth_on_ray(ee[i, :, :2].numpy().astype(np.float64), heights))
    return out, depth_on_ray


def _height_config(make_small_config, via: bool = False):
    cfg = _with_ee_head(make_small_config)
    return dataclasses.replace(cfg, fusion=dataclasses.replace(cfg.fusion, ee_height=True, ee_via=via))


def test_with_heights_the_track_stands_on_the_table_the_depth_image_shows(make_small_config, batch):
    """``fusion.ee_height``: a track logged at a constant 15 cm over a tilted camera's table is learned as
    heights, and its depths are where each step's ray is 15 cm over the table (numpy ray casting)."""
    torch.manual_seed(0)
    m = TraceGen(_height_config(make_small_config)).train()
    ee_height = 0.15
    with_ee, depth_on_ray = _on_a_table(batch, np.full(batch["uvz"].shape[2], ee_height))
    opt = torch.optim.Adam(m.ee_head.parameters(), lr=3e-3)
    for _ in range(200):
        _, _, _, located = m._conditions(with_ee)
        loss = m.ee_track_loss(with_ee, located.ee_track, located.ee_heights, located.table)
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert bool(located.table.ok.all())
    np.testing.assert_allclose(located.ee_heights[0].detach().numpy(), ee_height, atol=0.01)
    track = located.ee_track[0].detach().numpy().astype(np.float64)
    np.testing.assert_allclose(track[:, 2], depth_on_ray(track[:, :2], ee_height), atol=0.01)


def test_the_via_place_is_where_the_track_first_comes_down(make_small_config, batch):
    """``fusion.ee_via``: the first step within 1 cm of the track's lowest height over the table; the
    goal net gets a third map trained on it, and the head reads it."""
    steps = batch["uvz"].shape[2]
    heights = np.full(steps, 0.3)
    down = steps // 3
    heights[down:] = 0.05
    heights[down - 1] = 0.055  # within 1 cm of the lowest: where it comes down
    heights[-2:] = 0.2  # the lift
    with_ee, _ = _on_a_table(batch, heights)
    m = TraceGen(_height_config(make_small_config, via=True)).train()
    table = m.table_plane(with_ee)
    via, has = m.via_places(with_ee, table)
    assert has.tolist() == [True, False, True]
    valid = with_ee["valid"][0].numpy()
    first = int(np.flatnonzero((heights <= heights[valid].min() + 0.01) & valid)[0])
    assert first == down - 1 or not valid[down - 1]
    torch.testing.assert_close(via[0], with_ee["ee_uvz"][0, first, :2], atol=1e-6, rtol=0)
    assert m.goal_net.out.out_channels == 3
    loss = m.loss(with_ee)
    loss["loss"].backward()
    assert m.ee_head.via_profile.weight.grad.abs().sum() > 0
    assert m.goal_net.out.weight.grad[2].abs().sum() > 0  # the via map learns


def test_a_track_that_starts_held_at_the_table_has_its_via_place_where_it_lays_the_edge_down(
    make_small_config, batch
):
    """A cloth fold starts at the table (its lowest height: the gripper holds the edge there), lifts, and
    comes down again at the far edge: the via place is that second low point, not the start."""
    steps = batch["uvz"].shape[2]
    heights = np.full(steps, 0.16)
    heights[0] = 0.03  # held at the table: the lowest height of the track
    lay = 2 * steps // 3
    heights[lay] = 0.038  # laid down at the far edge, within 1 cm of the start's height
    heights[lay + 1 :] = 0.14  # the retreat
    with_ee, _ = _on_a_table(batch, heights)
    m = TraceGen(_height_config(make_small_config, via=True)).train()
    via, has = m.via_places(with_ee, m.table_plane(with_ee))
    assert bool(has[0]) and bool(with_ee["valid"][0, lay])
    torch.testing.assert_close(via[0], with_ee["ee_uvz"][0, lay, :2], atol=1e-6, rtol=0)
    assert not torch.allclose(via[0], with_ee["ee_uvz"][0, 0, :2])


def test_ee_via_needs_heights(make_small_config):
    fusion = _with_ee_head(make_small_config).fusion
    with pytest.raises(ConfigError, match="ee_via"):
        dataclasses.replace(fusion, ee_via=True)


def test_height_legs_reach_the_via_height_with_the_path_and_end_at_the_end_height():
    """``fusion.ee_height_legs``: with no per-step residual, the height is 0 (the start's) at step 0, the via
    place's height where the path has reached the via place, and the end's at the last step."""
    torch.manual_seed(0)
    head = EndEffectorHead(text_dim=6, steps=8, hidden=16, heights=True, via=True, height_legs=True)
    with torch.no_grad():
        head.leg_heights.bias.copy_(torch.tensor([-5.0, 2.0]))  # down to the via place, then up
        head.via_profile.weight.zero_()
        head.via_profile.bias.copy_(torch.tensor([9.0] + [-9.0] * 7))  # the first leg done at step 1
        head.profile.weight.zero_()
        head.profile.bias.copy_(torch.tensor([-9.0] * 7 + [9.0]))  # the second leg at the last step
    out = head(torch.randn(2, 6), torch.randn(2, 3), torch.tensor([0.3, 0.25]), torch.randn(2, 3))
    heights = out.heights.detach()
    torch.testing.assert_close(heights[:, 0], torch.zeros(2))
    torch.testing.assert_close(heights[:, 1:-1], torch.full((2, 7), -5.0), atol=1e-3, rtol=0)
    torch.testing.assert_close(heights[:, -1], torch.full((2,), 2.0), atol=1e-3, rtol=0)


def test_the_path_chamfer_sees_the_shape_not_the_timing():
    from tracegen.model.tracegen import path_chamfer

    t = torch.linspace(0, 1, 9)
    dip = torch.stack([t, (t - 0.5).abs()], -1)[None]  # down to the table and up again
    valid = torch.ones(1, 9, dtype=torch.bool)
    late = torch.stack([t**2, (t**2 - 0.5).abs()], -1)[None]  # the same path, reached later
    shallow = torch.stack([t, torch.full_like(t, 0.3)], -1)[None]  # what a per-step average gives
    assert float(path_chamfer(dip, dip, valid)) == 0.0
    assert float(path_chamfer(late, dip, valid)) < 0.2 * float(path_chamfer(shallow, dip, valid))
    assert float((late - dip).pow(2).sum(-1).mean()) > float(path_chamfer(shallow, dip, valid))  # per-step
    # the true path's padding (invalid steps) is not part of it
    padded = torch.cat([dip, torch.full((1, 3, 2), 5.0)], dim=1)
    mask = torch.cat([valid, torch.zeros(1, 3, dtype=torch.bool)], dim=1)
    assert float(path_chamfer(torch.cat([dip, dip[:, -3:]], 1), padded, mask)) < 1e-6


def test_locating_the_end_effector_alone_gives_the_full_models_track_without_the_decoder(
    make_small_config, batch
):
    """``locate_end_effector`` skips the visual streams, the fusion and the decoder, and its track and
    heights are exactly those of ``locate``."""
    torch.manual_seed(0)
    m = TraceGen(_height_config(make_small_config, via=True)).eval()
    with_ee, _ = _on_a_table(batch, np.full(batch["uvz"].shape[2], 0.12))
    full = m.locate(with_ee)

    def forbidden(*args, **kwargs):
        raise AssertionError("the end-effector track must not run this part")

    m.decoder.forward = forbidden
    m.fusion.forward = forbidden
    for stream in m.streams.values():
        stream.backbone_tokens = forbidden
    alone = m.locate_end_effector(with_ee)
    torch.testing.assert_close(alone.ee_track, full.ee_track, rtol=0, atol=0)
    torch.testing.assert_close(alone.ee_heights, full.ee_heights, rtol=0, atol=0)


def test_the_end_effector_objective_trains_only_what_its_track_needs(make_small_config, batch):
    """``loss(objective="end_effector")`` is the goal and track losses of the full loss (same seed), and
    its gradients reach the goal net, the end-effector head and the text head only."""
    torch.manual_seed(0)
    m = TraceGen(_height_config(make_small_config, via=True)).train()
    with_ee, _ = _on_a_table(batch, np.full(batch["uvz"].shape[2], 0.12))
    torch.manual_seed(1)
    full = m.loss(with_ee)
    torch.manual_seed(1)
    alone = m.loss(with_ee, objective="end_effector")
    torch.testing.assert_close(alone["loss_goal"], full["loss_goal"])
    torch.testing.assert_close(alone["loss_ee_track"], full["loss_ee_track"])
    alone["loss"].backward()
    reached = {
        n.split(".")[0] for n, p in m.named_parameters() if p.grad is not None and p.grad.abs().sum() > 0
    }
    assert {"goal_net", "ee_head"} <= reached
    assert reached <= {"goal_net", "ee_head", "text"}
    with pytest.raises(ConfigError, match="objective"):
        m.loss(with_ee, objective="decoder")


def test_a_warm_up_turns_end_at_goal_on_over_a_pretrained_checkpoint(make_small_config, tmp_path):
    """``model_overrides`` reach a checkpoint the warm-up starts from: same weights, the new setting."""
    from tracegen.train.config import TrainConfig
    from tracegen.train.trainer import default_model_factory

    torch.manual_seed(0)
    TraceGen(_with_ee_head(make_small_config)).save_pretrained(tmp_path / "pre")
    config = TrainConfig(model="tiny", model_overrides=("fusion.ee_end_at_goal=true",))
    model = default_model_factory(config, str(tmp_path / "pre"))
    assert model.config.fusion.ee_end_at_goal and model.ee_head.end_at_goal
    plain = TraceGen.from_pretrained(tmp_path / "pre")
    assert not plain.ee_head.end_at_goal
    for (name, a), (_, b) in zip(model.state_dict().items(), plain.state_dict().items(), strict=True):
        torch.testing.assert_close(a, b, msg=name)
