"""The ``paper`` preset's code path (DINOv3 + SigLIP + depth SigLIP with 1x1 stem + T5) with tiny random
Hugging Face encoders saved to disk and loaded back exactly as real checkpoints are."""

from __future__ import annotations

import pytest
import torch

from tracegen.model import TraceGen


@pytest.fixture(scope="module")
def paper_model(make_paper_config):
    torch.manual_seed(0)
    return TraceGen(make_paper_config())


def test_paper_streams_tokens_and_sharing(paper_model, paper_batch):
    batch = paper_batch
    m = paper_model
    assert type(m.streams["rgb_primary"].backbone).__name__ == "DINOv3ViTModel"
    assert type(m.streams["rgb_secondary"].backbone).__name__ == "SiglipVisionModel"
    assert type(m.text.backbone).__name__ == "T5EncoderModel"
    # the depth stream is the same frozen SigLIP (one copy in memory) behind its own trainable 1x1 stem
    assert m.streams["depth"].backbone is m.streams["rgb_secondary"].backbone
    assert (
        m.streams["depth"].stem.weight.shape == (3, 1, 1, 1) and m.streams["depth"].stem.weight.requires_grad
    )
    # 32 px / patch 8 -> 16 patch tokens; DINOv3's CLS + 4 register tokens are dropped
    image = batch["image"]
    tokens = m.streams["rgb_primary"].backbone_tokens(image)
    assert tokens.shape == (3, 16, 32)
    from tracegen.model.preprocessing import preprocess

    full = (
        m.streams["rgb_primary"]
        .backbone(pixel_values=preprocess(image, m.config.rgb_primary))
        .last_hidden_state
    )
    assert full.shape[1] == 1 + 4 + 16 and torch.allclose(tokens, full[:, 5:])
    assert m.num_cond_tokens == 16 + 16


def test_paper_frozen_cache_and_gradients(paper_model, paper_batch):
    batch = paper_batch
    m = paper_model.train()
    frozen = m.encode_frozen(batch)
    # the depth SigLIP sits behind a trainable stem, so it is recomputed, never cached
    assert set(frozen) == {"rgb_primary", "rgb_secondary", "text", "text_mask"}
    out = m.loss(batch, frozen=frozen)
    out["loss"].backward()
    assert m.streams["depth"].stem.weight.grad.abs().sum() > 0
    assert all(p.grad is None for p in m.streams["rgb_secondary"].backbone.parameters())
    assert all(p.grad is None for p in m.text.backbone.parameters())
    assert m.streams["rgb_primary"].norm.weight.grad is not None  # the output LayerNorms train
    assert m.text.norm.weight.grad is not None  # (in the authors' code the T5 LayerNorm never trains)
    m.zero_grad()
    m.eval()


def test_paper_save_load_round_trip_through_from_pretrained(paper_model, paper_batch, tmp_path):
    batch = paper_batch
    path = paper_model.save_pretrained(tmp_path / "paper")
    from safetensors import safe_open

    with safe_open(str(path / "model.safetensors"), "pt") as f:
        keys = list(f.keys())
    assert not any(".backbone." in k or k.startswith("text.backbone") for k in keys)
    assert "streams.depth.stem.weight" in keys
    loaded = TraceGen.from_pretrained(path)
    a = paper_model.sample(batch, num_samples=2, steps=1, guidance_scale=2.0, seed=0)
    b = loaded.sample(batch, num_samples=2, steps=1, guidance_scale=2.0, seed=0)
    assert torch.equal(a, b)
    counts = loaded.parameter_counts()
    assert counts["depth.backbone (shared)"] == (0, 0) and counts["rgb_secondary.backbone"][1] == 0
