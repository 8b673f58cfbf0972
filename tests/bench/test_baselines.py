"""Baselines fitted on a training set: mean trace, nearest-neighbour retrieval, and their policies."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tracegen.bench.baselines import BaselinePredictor, TrainingSetBaselines
from tracegen.bench.heldout import evaluate_heldout, swap_observations
from tracegen.errors import InputError


def _item(seed: int, steps: int = 5, n: int = 4, valid_steps: int = 5) -> dict:
    g = torch.Generator().manual_seed(seed)
    uvz = torch.rand(n, steps, 3, generator=g)
    valid = torch.zeros(steps, dtype=torch.bool)
    valid[:valid_steps] = True
    return {
        "image": torch.rand(3, 32, 32, generator=g),
        "depth": torch.rand(1, 32, 32, generator=g) + 0.5,
        "has_depth": torch.tensor(True),
        "uvz": uvz,
        "valid": valid,
        "visible": torch.ones(n, steps, dtype=torch.bool),
    }


def _batch(items: list[dict]) -> dict:
    return {k: torch.stack([it[k] for it in items]) for k in items[0]}


def test_nearest_returns_the_training_sample_of_the_same_image():
    train = [_item(s) for s in range(6)]
    base = TrainingSetBaselines.fit(train, thumb_size=8)
    query = _item(3)
    query["uvz"] = query["uvz"] + 0.25  # other start points: displacements are what is copied
    pred = base.predict(_batch([query]), "nearest")[0]
    expected = query["uvz"][:, :1] + (train[3]["uvz"] - train[3]["uvz"][:, :1])
    torch.testing.assert_close(pred, expected)


def test_mean_trace_is_the_valid_weighted_mean_displacement():
    train = [_item(0), _item(1, valid_steps=3)]
    base = TrainingSetBaselines.fit(train)
    d0 = (train[0]["uvz"] - train[0]["uvz"][:, :1]).numpy()
    d1 = (train[1]["uvz"] - train[1]["uvz"][:, :1]).numpy()
    d1[:, 3:] = d1[:, 2:3]  # past its end the last valid step is repeated, counted with weight 0
    expected = d0.copy()
    expected[:, :3] = (d0[:, :3] + d1[:, :3]) / 2
    np.testing.assert_allclose(base.mean_displacement.numpy(), expected, atol=1e-6)
    q = _item(7)
    pred = base.predict(_batch([q]), "mean_trace")[0].numpy()
    np.testing.assert_allclose(pred, q["uvz"][:, :1].numpy() + expected, atol=1e-6)


def test_unknown_baseline_and_empty_training_set_are_refused():
    with pytest.raises(InputError, match="empty"):
        TrainingSetBaselines.fit([])
    base = TrainingSetBaselines.fit([_item(0)])
    with pytest.raises(InputError, match="unknown"):
        base.predict(_batch([_item(1)]), "oracle")
    with pytest.raises(InputError, match="unknown"):
        BaselinePredictor(base, "oracle")


def test_baseline_predictor_starts_from_the_observations_grid_and_depth():
    from types import SimpleNamespace

    items = [_item(s, n=4) for s in range(3)]
    base = TrainingSetBaselines.fit(items)
    rgb = (np.random.default_rng(0).random((32, 32, 3)) * 255).astype(np.uint8)
    depth = np.full((32, 32), 1.5, np.float32)
    obs = SimpleNamespace(rgb=rgb, depth=depth, K=np.eye(3), instruction="go")
    trace = BaselinePredictor(base, "mean_trace", grid_size=2).predict(obs)
    assert trace.uvz.shape == (4, 5, 3) and trace.has_depth
    np.testing.assert_allclose(trace.uvz[:, 0, 2], 1.5 + base.mean_displacement[:, 0, 2].numpy(), atol=1e-6)
    # the 2 x 2 query grid of a 32-px image: pixel columns 0 and 31, as image fractions
    np.testing.assert_allclose(trace.uvz[:, 0, 0], [0, 31 / 32, 0, 31 / 32], atol=1e-6)


def test_swap_observations_rolls_images_and_keeps_traces():
    batch = _batch([_item(0), _item(1)])
    swapped = swap_observations(batch)
    assert torch.equal(swapped["image"][0], batch["image"][1]) and torch.equal(swapped["uvz"], batch["uvz"])


class _Copycat(torch.nn.Module):
    """Predicts the trace of the training sample whose image it sees: maximally image-dependent."""

    def __init__(self, base: TrainingSetBaselines) -> None:
        super().__init__()
        self.base = base

    def sample(self, batch, num_samples=1, steps=1, solver="euler", seed=0):
        return self.base.predict(batch, "nearest")[:, None]


def _heldout_items(count: int) -> list[dict]:
    """``_item``s with the metadata a held-out dataset's items carry."""
    items = [_item(s) for s in range(count)]
    for it in items:
        it.update(
            {
                "K": torch.eye(3, dtype=torch.float64),
                "has_K": torch.tensor(False),
                "image_wh": torch.tensor([32.0, 32.0], dtype=torch.float64),
                "sample_id": "x",
                "instruction": "go",
                "episode_id": "e",
                "source": "s",
            }
        )
    return items


def test_evaluate_heldout_reports_the_model_and_every_baseline_and_sensitivity():
    train = _heldout_items(4)
    base = TrainingSetBaselines.fit(train)
    out = evaluate_heldout(_Copycat(base), train, base, batch_size=4)
    assert set(out) == {"tracegen", "zero_motion", "mean_trace", "nearest"}
    assert (
        out["tracegen"]["ade_px"] == pytest.approx(out["nearest"]["ade_px"]) == pytest.approx(0.0, abs=1e-5)
    )
    # swapping images changes the copycat's prediction exactly as much as the ground truths differ
    assert out["tracegen"]["sensitivity_px"] == pytest.approx(out["tracegen"]["gt_sensitivity_px"], rel=1e-5)
    assert out["zero_motion"]["ade_px"] > 10


class _Locator(_Copycat):
    """A copycat with supervised keypoints: the goal keypoint 0.1 image widths right of the goal."""

    def __init__(self, base):
        super().__init__(base)
        from types import SimpleNamespace

        self.config = SimpleNamespace(fusion=SimpleNamespace(keypoint_supervision=1.0))

    def keypoint_places(self, batch):
        b = batch["uvz"].shape[0]
        places = torch.tensor([[0.3, 0.4], [0.6, 0.6]]).expand(b, -1, -1)
        return places, torch.tensor([True] * (b - 1) + [False])

    def locate(self, batch):
        from tracegen.model.keypoints import Keypoints
        from tracegen.model.tracegen import Located

        places, _ = self.keypoint_places(batch)
        kp = Keypoints(places + torch.tensor([[0.1, 0.0], [0.0, 0.0]]), torch.zeros(len(places), 2, 4))
        return Located(kp, None)


def test_evaluate_heldout_measures_supervised_keypoints_in_px_on_samples_that_move():
    train = _heldout_items(4)
    base = TrainingSetBaselines.fit(train)
    out = evaluate_heldout(_Locator(base), train, base, batch_size=4)["tracegen"]
    assert out["goal_keypoint_px"] == pytest.approx(25.6, rel=1e-5)  # 0.1 of 256 px
    assert out["start_keypoint_px"] == pytest.approx(0.0, abs=1e-6)
    assert "goal_keypoint_px" not in evaluate_heldout(_Copycat(base), train, base, batch_size=4)["tracegen"]


class _GoalLocator(_Copycat):
    """A copycat with a goal net whose start place is 0.05 image heights below the lead's start."""

    goal_net = object()

    def keypoint_places(self, batch, target=None):
        assert target == "lead"
        b = batch["uvz"].shape[0]
        return torch.tensor([[0.3, 0.4], [0.6, 0.6]]).expand(b, -1, -1), torch.ones(b, dtype=torch.bool)

    def locate(self, batch):
        from tracegen.model.goal import Places
        from tracegen.model.tracegen import Located

        places, _ = self.keypoint_places(batch, "lead")
        return Located(None, None, Places(places + torch.tensor([[0.0, 0.0], [0.0, 0.05]]), None))


def test_evaluate_heldout_measures_the_goal_nets_places_in_px():
    train = _heldout_items(4)
    base = TrainingSetBaselines.fit(train)
    out = evaluate_heldout(_GoalLocator(base), train, base, batch_size=4)["tracegen"]
    assert out["goal_px"] == pytest.approx(0.0, abs=1e-6)
    assert out["goal_start_px"] == pytest.approx(12.8, rel=1e-5)  # 0.05 of 256 px
    assert "goal_px" not in evaluate_heldout(_Copycat(base), train, base, batch_size=4)["tracegen"]


class _TrackLocator(_GoalLocator):
    """A goal locator with an end-effector head whose track is the logged one shifted 0.1 widths right
    and 3 cm deeper."""

    def locate(self, batch):
        located = super().locate(batch)
        return located._replace(ee_track=batch["ee_uvz"] + torch.tensor([0.1, 0.0, 0.03]))


def test_evaluate_heldout_measures_the_end_effector_track_on_samples_that_log_it():
    items = _heldout_items(4)
    for i, it in enumerate(items):
        steps = it["uvz"].shape[1]
        it["ee_uvz"] = torch.rand(steps, 3)
        it["has_ee"] = torch.tensor(i != 3)
    base = TrainingSetBaselines.fit(items)
    out = evaluate_heldout(_TrackLocator(base), items, base, batch_size=4)["tracegen"]
    assert out["ee_ade_px"] == pytest.approx(25.6, rel=1e-4)  # 0.1 of 256 px at every step
    assert out["ee_fde_px"] == pytest.approx(25.6, rel=1e-4)
    assert out["ee_fde_z_cm"] == pytest.approx(3.0, rel=1e-4)
    assert "ee_fde_px" not in evaluate_heldout(_GoalLocator(base), items, base, batch_size=4)["tracegen"]
