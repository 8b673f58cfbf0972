"""`tracegen train` with data.streaming: every training sample once per epoch, a mid-epoch resume continues
with the samples not yet seen (same weights as the uninterrupted run), bad combinations refused by key."""

from __future__ import annotations

import dataclasses
import json
import math
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file
from standin import SPEC, Standin

from tracegen.errors import ConfigError
from tracegen.train.config import DataConfig, OptimConfig, ScheduleConfig, TrainConfig, ValConfig
from tracegen.train.streaming import index_stream
from tracegen.train.synthetic import SyntheticConfig, make_episode, write_forged
from tracegen.train.trainer import TrainResult, train

SEEN: list[list[str]] = []  # sample ids of each training micro-batch, in order


class Recording(Standin):
    def loss(self, batch, frozen=None, generator=None):
        if self.training:
            SEEN.append(list(batch["sample_id"]))
        return super().loss(batch, frozen, generator)


def _factory(config, init_from):
    return Recording.from_pretrained(init_from) if init_from and init_from != "scratch" else Recording()


def _rows() -> list[dict]:
    rng = np.random.default_rng(0)
    cfg = SyntheticConfig(image_size=32, block_size=10, queries_per_episode=2)
    return [r for e in range(10) for r in make_episode(cfg, SPEC, rng, f"e{e:03d}")]


@pytest.fixture(scope="module")
def forged(tmp_path_factory) -> Path:
    """20 rows in 4 shards of 5 (4 row groups: the segment order is shuffled per epoch)."""
    return write_forged(tmp_path_factory.mktemp("stream") / "ds", _rows(), SPEC, rows_per_shard=5)


def _usable(path: Path) -> list[str]:
    config = DataConfig(paths=(str(path),), image_size=32, val_fraction=0.0)
    ids = [r["sample_id"] for r in _rows()]
    assert index_stream(config.paths, SPEC, config).num_rows == len(ids)  # every synthetic row passes
    return ids


def _config(data: Path, **kw) -> TrainConfig:
    base = TrainConfig(
        model="standin",
        data=DataConfig(
            paths=(str(data),), val_paths=(str(data),), image_size=32, streaming=True, shuffle_buffer=3
        ),
        optim=OptimConfig(lr=3e-3),
        schedule=ScheduleConfig(warmup_steps=2),
        val=ValConfig(every=0, batch_size=8, steps=2, baseline_samples=6),
        steps=10,
        batch_size=4,
        ema_decay=0.9,
        save_every=0,
        log_every=5,
        progress=False,
        device="cpu",
    )
    return dataclasses.replace(base, **kw)


def _run(cfg: TrainConfig, run_dir: Path, **kw) -> tuple[TrainResult, list[str]]:
    SEEN.clear()
    result = train(cfg, run_dir, model_factory=_factory, model_loader=Recording.from_pretrained, **kw)
    seen = [sid for batch in SEEN for sid in batch]
    SEEN.clear()
    return result, seen


def test_a_streamed_run_sees_every_training_sample_once_per_epoch(forged: Path, tmp_path: Path):
    usable = _usable(forged)
    result, seen = _run(_config(forged), tmp_path / "run")  # 20 rows, batches of 4: 5 steps per epoch
    assert len(seen) == 40
    epochs = [seen[:20], seen[20:]]
    for epoch in epochs:
        assert Counter(epoch) == Counter(usable), "a sample missing or read twice in an epoch"
    assert epochs[0] != epochs[1]  # reshuffled per epoch
    assert result.step == 10 and result.train_loss is not None and math.isfinite(result.train_loss)
    assert (tmp_path / "run" / "final" / "model.safetensors").is_file()
    assert math.isfinite(result.last_val["loss"]) and "mean_trace_ade_px" in result.last_val  # baselines fit
    report = json.loads((tmp_path / "run" / "data_report.json").read_text())
    assert report["streaming"] is True and report["train_samples"] == 20


def test_a_mid_epoch_resume_continues_with_the_samples_not_yet_seen(forged: Path, tmp_path: Path):
    cfg = _config(forged, steps=7)
    _, full = _run(cfg, tmp_path / "full")
    _, first = _run(cfg, tmp_path / "split", stop_at_step=2)
    _, rest = _run(cfg, tmp_path / "split", resume=True)
    assert len(first) == 8 and first + rest == full
    assert set(rest[:12]) == set(full[:20]) - set(first)  # the rest of epoch 0, then epoch 1
    a = load_file(str(tmp_path / "full" / "final" / "training_state.safetensors"))
    b = load_file(str(tmp_path / "split" / "final" / "training_state.safetensors"))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_streaming_refuses_what_it_cannot_do_and_is_off_by_default(forged: Path):
    assert DataConfig().streaming is False
    with pytest.raises(
        ConfigError, match=r"^train\.data\.streaming: .*data\.val_paths .*data\.val_fraction=0"
    ):
        TrainConfig(data=DataConfig(paths=(str(forged),), streaming=True))
    with pytest.raises(ConfigError, match=r"^train\.data\.streaming: data\.on_corrupt=skip"):
        TrainConfig(data=DataConfig(paths=(str(forged),), streaming=True, val_fraction=0, on_corrupt="skip"))


def test_loader_workers_split_a_streamed_epoch_without_overlap(forged: Path, tmp_path: Path):
    cfg = _config(forged, steps=4, val=ValConfig(every=0, batch_size=8, steps=2, baselines=False))
    cfg = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, num_workers=2))
    _, seen = _run(cfg, tmp_path / "run")  # 2 spans of 10 rows: 2 full batches of 4 each, 2 rows dropped
    assert len(seen) == len(set(seen)) == 16 and set(seen) <= set(_usable(forged))
