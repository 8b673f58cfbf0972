"""TraceGenPipeline: what TraceGen.sample delegates to; swappable samplers, bf16 decoder weights, the text
cache, and predict's Trace objects."""

from __future__ import annotations

import pytest
import torch

from tracegen.errors import InputError
from tracegen.model.pipeline import TraceGenPipeline, observation_batch
from tracegen.model.samplers import MidpointSampler


def test_pipeline_sample_is_model_sample(small_model, batch):
    pipe = TraceGenPipeline(small_model, text_cache=False)
    for solver in ("euler", "heun", "dpm2m"):
        a = small_model.sample(batch, num_samples=2, steps=3, solver=solver, seed=1)
        b = pipe.sample(batch, num_samples=2, steps=3, solver=solver, seed=1)
        assert a.equal(b)
    assert not small_model.sample(batch, steps=3, solver="euler", seed=1).equal(
        small_model.sample(batch, steps=3, solver="midpoint", seed=1)
    )


def test_a_sampler_instance_and_the_pipeline_default_are_used(small_model, batch):
    by_name = TraceGenPipeline(small_model, "midpoint").sample(batch, steps=2, seed=0)
    by_object = small_model.sample(batch, steps=2, solver=MidpointSampler(), seed=0)
    torch.testing.assert_close(by_name, by_object, rtol=0, atol=1e-6)


def test_text_cache_gives_the_same_traces(small_model, batch):
    cached = TraceGenPipeline(small_model, text_cache=True)
    first = cached.sample(batch, steps=2, seed=3)
    again = cached.sample(batch, steps=2, seed=3)  # now from the cache
    plain = TraceGenPipeline(small_model, text_cache=False).sample(batch, steps=2, seed=3)
    assert len(cached._text) == len(set(batch["instruction"]))
    torch.testing.assert_close(first, again, rtol=0, atol=0)
    torch.testing.assert_close(first, plain, rtol=0, atol=1e-4)


def test_bf16_decoder_copy_stays_close_and_leaves_the_model_alone(small_model, batch):
    ref = small_model.sample(batch, steps=2, seed=0)
    pipe = TraceGenPipeline(small_model).to(dtype=torch.bfloat16)
    assert next(pipe.decoder.parameters()).dtype == torch.bfloat16
    out = pipe.sample(batch, steps=2, seed=0)
    assert out.dtype == torch.float32 and torch.isfinite(out).all()
    assert (out - ref)[..., :2].abs().max() < 0.05  # image fractions
    # the model keeps its float32 weights: its own sampling is unchanged
    assert next(small_model.decoder.parameters()).dtype == torch.float32
    assert small_model.sample(batch, steps=2, seed=0).equal(ref)
    assert pipe.to(dtype=torch.float32).sample(batch, steps=2, seed=0).equal(ref)
    with pytest.raises(InputError, match="dtype"):
        pipe.to(dtype=torch.float16)


def test_predict_returns_traces_named_after_the_sampler(small_model):
    rgb = torch.randint(0, 255, (48, 64, 3), dtype=torch.uint8).numpy()
    depth = torch.full((48, 64), 1.5).numpy()
    traces = TraceGenPipeline(small_model, "dpm2m").predict(
        rgb, depth, "push it", num_samples=3, steps=2, seed=0
    )
    assert len(traces) == 3 and all(t.meta.extra["sampler"] == "dpm2m" for t in traces)
    assert traces[0].uvz.shape[0] == small_model.config.trace.num_points
    with pytest.raises(InputError, match="rgb"):
        observation_batch(rgb[..., 0], None, "x")
