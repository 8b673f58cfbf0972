"""Feature cache: same features as the encoders, hits on reuse, invalidation by encoder id, repair."""

from __future__ import annotations

from pathlib import Path

import torch
from standin import SPEC, Standin, StandinConfig

from tracegen.train.config import DataConfig
from tracegen.train.datasets import collate, open_datasets
from tracegen.train.feature_cache import FeatureCache, encoder_id, probe_dependencies


def _batch(dataset: Path, n: int = 4) -> dict:
    ds = open_datasets(DataConfig(paths=(str(dataset),), image_size=32, val_fraction=0.0), SPEC).train
    return collate([ds[(i, i)] for i in range(n)])


def test_cache_returns_the_encoder_features(small_dataset: Path, tmp_path: Path):
    model = Standin()
    batch = _batch(small_dataset)
    cache = FeatureCache.for_model(tmp_path / "cache", model, batch)
    first = cache.get_or_compute(model, batch)
    second = cache.get_or_compute(model, batch)
    direct = model.encode_frozen(batch)
    assert cache.stats.misses == 4 and cache.stats.hits == 4
    for key in direct:
        assert torch.equal(first[key], direct[key]) and torch.equal(second[key], direct[key])
    assert len(list(cache.dir.rglob("*.safetensors"))) == len(set(batch["instruction"]))


def test_keys_follow_what_the_frozen_part_sees(small_dataset: Path, tmp_path: Path):
    """Text-only frozen encoders: the image is not in the key; image-seeing encoders: it is."""
    batch = _batch(small_dataset)
    assert probe_dependencies(Standin(), batch) == ("instruction",)
    seeing = Standin(StandinConfig(frozen_sees_image=True))
    assert probe_dependencies(seeing, batch) == ("image", "instruction")
    cache = FeatureCache.for_model(tmp_path / "c", seeing, batch)
    cache.get_or_compute(seeing, batch)
    brighter = {**batch, "image": (batch["image"] * 0.5)}
    out = cache.get_or_compute(seeing, brighter)
    assert cache.stats.misses == 8
    assert torch.allclose(out["text"], seeing.encode_frozen(brighter)["text"])


def test_changed_encoder_invalidates(small_dataset: Path, tmp_path: Path):
    model = Standin()
    batch = _batch(small_dataset)
    old = encoder_id(model, batch)
    FeatureCache(tmp_path / "c", old, ("instruction",)).get_or_compute(model, batch)
    with torch.no_grad():
        model.text_encoder.weight.mul_(1.01)  # new frozen weights
    new = encoder_id(model, batch)
    assert new != old
    cache = FeatureCache(tmp_path / "c", new, ("instruction",))
    out = cache.get_or_compute(model, batch)
    assert cache.stats.hits == 0 and torch.equal(out["text"], model.encode_frozen(batch)["text"])
    assert encoder_id(Standin(), batch) == old  # deterministic for the same encoder


def test_damaged_entry_is_recomputed(small_dataset: Path, tmp_path: Path):
    model = Standin()
    batch = _batch(small_dataset, n=1)
    cache = FeatureCache.for_model(tmp_path / "c", model, batch)
    cache.get_or_compute(model, batch)
    entry = next(cache.dir.rglob("*.safetensors"))
    entry.write_bytes(b"garbage")
    out = cache.get_or_compute(model, batch)
    assert cache.stats.damaged == 1 and torch.equal(out["text"], model.encode_frozen(batch)["text"])
