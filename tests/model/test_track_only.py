"""Track-only prediction (``predict(..., track_only=True)``): the end-effector's track the controller follows,
without the visual streams, the fusion or the decoder, in a trace whose grid claims no motion."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tracegen.errors import ConfigError, InputError
from tracegen.model import TraceGen
from tracegen.model.pipeline import NOT_SAMPLED, TraceGenPipeline, observation_batch

from .test_ee_track import _height_config, _on_a_table

INSTRUCTION = "put it on the plate"


def _observation(batch):
    """The first sample of ``_on_a_table``'s batch as predict's inputs: (rgb uint8, depth m, K)."""
    with_ee, _ = _on_a_table(batch, np.full(batch["uvz"].shape[2], 0.12))
    rgb = (with_ee["image"][0].permute(1, 2, 0).numpy() * 255).astype(np.uint8)
    return rgb, with_ee["depth"][0, 0].numpy(), with_ee["K"][0].numpy()


def _forbid_all_but_the_track(m: TraceGen) -> None:
    def forbidden(*args, **kwargs):
        raise AssertionError("a track-only prediction must not run this part")

    m.decoder.forward = forbidden
    m.fusion.forward = forbidden
    for stream in m.streams.values():
        stream.backbone_tokens = forbidden


@pytest.fixture()
def ee_model(make_small_config) -> TraceGen:
    torch.manual_seed(0)
    return TraceGen(_height_config(make_small_config, via=True)).eval()


def test_track_only_carries_the_full_predictions_track_and_never_runs_the_decoder(ee_model, batch):
    rgb, depth, K = _observation(batch)
    full = ee_model.predict(rgb, depth, INSTRUCTION, K, num_samples=2, steps=2, seed=0)
    # the track as the full model locates it (streams, fusion, local condition), independently of predict
    located = ee_model.locate(observation_batch(rgb, depth, INSTRUCTION, K)).ee_track[0].numpy()
    _forbid_all_but_the_track(ee_model)
    with pytest.raises(AssertionError, match="track-only"):  # the patch is live: a full prediction fails
        ee_model.predict(rgb, depth, INSTRUCTION, K, steps=1)
    alone = ee_model.predict(rgb, depth, INSTRUCTION, K, track_only=True)
    cached = TraceGenPipeline(ee_model)  # with the text cache, twice (the second from the cache)
    for _ in range(2):
        (piped,) = cached.predict(rgb, depth, INSTRUCTION, K, track_only=True)
        np.testing.assert_allclose(piped.meta.extra["ee_uvz"], alone[0].meta.extra["ee_uvz"], atol=1e-6)
    assert len(alone) == 1
    ee = np.asarray(alone[0].meta.extra["ee_uvz"])
    for trace in full:
        np.testing.assert_array_equal(ee, np.asarray(trace.meta.extra["ee_uvz"]))
    np.testing.assert_allclose(ee[:, :2], located[:, :2], rtol=0, atol=1e-6)
    np.testing.assert_allclose(ee[:, 2], np.maximum(located[:, 2], ee_model.config.min_predicted_depth))
    assert not np.allclose(ee[0], ee[-1])  # a track that moves, so the comparison means something


def test_the_track_only_grid_is_held_at_the_start_points_and_marked_not_sampled(ee_model, batch):
    """No fake motion: every point stays at step 0 (exactly a full prediction's step 0, which depth
    rescaling reads), visible at step 0 only; every step valid (the track's)."""
    rgb, depth, K = _observation(batch)
    (full,) = ee_model.predict(rgb, depth, INSTRUCTION, K, steps=1, seed=0)
    (alone,) = ee_model.predict(rgb, depth, INSTRUCTION, K, track_only=True)
    assert alone.uvz.shape == full.uvz.shape and alone.has_depth
    np.testing.assert_array_equal(alone.uvz[:, 0], full.uvz[:, 0])
    np.testing.assert_array_equal(alone.uvz, np.repeat(full.uvz[:, :1], full.num_steps, axis=1))
    assert alone.visible[:, 0].all() and not alone.visible[:, 1:].any()
    assert alone.valid.all() and alone.num_valid == full.num_valid
    assert alone.meta.extra["trace"] == NOT_SAMPLED and "trace" not in full.meta.extra
    assert "steps" not in alone.meta.extra and "sampler" not in alone.meta.extra
    np.testing.assert_array_equal(alone.meta.K, full.meta.K)
    assert alone.meta.image_size == full.meta.image_size


def test_track_only_without_depth_gives_a_2d_track(ee_model, batch):
    rgb, _, K = _observation(batch)
    (alone,) = ee_model.predict(rgb, None, INSTRUCTION, K, track_only=True)
    (full,) = ee_model.predict(rgb, None, INSTRUCTION, K, steps=1, seed=0)
    assert not alone.has_depth
    ee = np.asarray(alone.meta.extra["ee_uvz"])
    assert (ee[:, 2] == 0).all()
    np.testing.assert_array_equal(ee, np.asarray(full.meta.extra["ee_uvz"]))


def test_track_only_needs_the_end_effector_head_and_one_sample(small_model, ee_model, batch):
    rgb, depth, K = _observation(batch)
    assert small_model.ee_head is None
    with pytest.raises(ConfigError, match="end-effector head"):
        small_model.predict(rgb, depth, INSTRUCTION, K, track_only=True)
    with pytest.raises(ConfigError, match="end-effector head"):
        TraceGenPipeline(small_model).predict(rgb, depth, INSTRUCTION, K, track_only=True)
    with pytest.raises(InputError, match="num_samples"):
        ee_model.predict(rgb, depth, INSTRUCTION, K, num_samples=4, track_only=True)
