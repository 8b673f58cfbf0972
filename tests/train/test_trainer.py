"""Trainer: loss goes down, exact resume, best checkpoint, layout, logs, schedule, EMA, freezing."""

from __future__ import annotations

import csv
import dataclasses
import json
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file
from standin import Standin, factory

from tracegen.errors import ConfigError
from tracegen.train.config import DataConfig, OptimConfig, ScheduleConfig, TrainConfig, ValConfig
from tracegen.train.schedule import EMA, lr_factor
from tracegen.train.trainer import select_trainable, train


def _config(data: Path, **kw) -> TrainConfig:
    base = TrainConfig(
        model="standin",
        data=DataConfig(paths=(str(data),), image_size=32, val_fraction=0.25),
        optim=OptimConfig(lr=3e-3),
        schedule=ScheduleConfig(warmup_steps=2),
        val=ValConfig(every=4, batch_size=8, steps=4),
        steps=8,
        batch_size=4,
        ema_decay=0.9,
        save_every=4,
        log_every=2,
        progress=False,
        device="cpu",
    )
    return dataclasses.replace(base, **kw)


def _run(cfg, run_dir, **kw):
    return train(cfg, run_dir, model_factory=factory, model_loader=Standin.from_pretrained, **kw)


def test_training_reduces_the_validation_loss(small_dataset: Path, tmp_path: Path):
    cfg = _config(small_dataset, steps=30, val=ValConfig(every=0, batch_size=8, steps=2), ema_decay=0.0)
    cfg = dataclasses.replace(cfg, optim=OptimConfig(lr=1e-2))
    cfg = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, val_paths=(str(small_dataset),)))
    before = _run(dataclasses.replace(cfg, steps=1, optim=OptimConfig(lr=1e-9)), tmp_path / "a").last_val[
        "loss"
    ]
    after = _run(cfg, tmp_path / "b").last_val["loss"]
    assert after < 0.85 * before


def test_resume_reproduces_the_uninterrupted_run(small_dataset: Path, tmp_path: Path):
    """8 steps straight == 5 steps, stop, resume, 3 more (same seed): identical weights, EMA and moments."""
    cfg = _config(small_dataset, grad_accum=2, save_every=0)
    full = _run(cfg, tmp_path / "full")
    _run(cfg, tmp_path / "split", stop_at_step=5)
    resumed = _run(cfg, tmp_path / "split", resume=True)
    assert full.step == resumed.step == 8
    a = load_file(str(tmp_path / "full" / "final" / "training_state.safetensors"))
    b = load_file(str(tmp_path / "split" / "final" / "training_state.safetensors"))
    assert (
        a.keys() == b.keys()
        and any(k.startswith("ema.") for k in a)
        and any(k.startswith("optim.") for k in a)
    )
    for key in a:
        assert torch.equal(a[key], b[key]), key
    init = Standin().state_dict()
    assert not torch.equal(a["param.head.weight"], init["head.weight"])  # it did train


def test_checkpoint_layout_best_and_logs(small_dataset: Path, tmp_path: Path):
    result = _run(_config(small_dataset), tmp_path / "run")
    run = tmp_path / "run"
    for name in ("final", "best", "checkpoints/step-000004", "checkpoints/step-000008"):
        files = {p.name for p in (run / name).iterdir()}
        assert {
            "config.json",
            "model.safetensors",
            "training_state.safetensors",
            "trainer_state.json",
        } <= files
    weights = load_file(str(run / "final" / "model.safetensors"))
    assert not any(k.startswith("text_encoder.") for k in weights)  # frozen encoder never stored
    assert Standin.from_pretrained(run / "final") is not None
    ades = [h["ade_px"] for h in result.history]
    assert len(ades) == 2 and result.best_metric == min(ades)
    best_state = json.loads((run / "best" / "trainer_state.json").read_text())
    assert best_state["val_metrics"]["ade_px"] == min(ades)
    rows = list(csv.DictReader(open(run / "train.csv")))
    assert [int(r["step"]) for r in rows] == [2, 4, 6, 8] and all(float(r["loss"]) > 0 for r in rows)
    assert {"ade_px", "fde_px", "ade_cm", "zero_motion_ade_px"} <= set(
        next(csv.DictReader(open(run / "val.csv")))
    )
    report = json.loads((run / "data_report.json").read_text())
    assert report["train"]["kept"] == report["train_samples"] + report["val_samples"]


def test_final_weights_are_the_ema(small_dataset: Path, tmp_path: Path):
    _run(_config(small_dataset, val=ValConfig(every=0, steps=2)), tmp_path / "run")
    saved = load_file(str(tmp_path / "run" / "final" / "model.safetensors"))
    state = load_file(str(tmp_path / "run" / "final" / "training_state.safetensors"))
    assert torch.equal(saved["head.weight"], state["ema.head.weight"])
    assert not torch.equal(saved["head.weight"], state["param.head.weight"])


def test_fp32_and_bf16_both_train_and_bf16_really_autocasts(small_dataset: Path, tmp_path: Path, monkeypatch):
    seen: list[bool] = []
    original_loss = Standin.loss

    def spying_loss(self, *args, **kwargs):
        if self.training:
            seen.append(
                torch.is_autocast_enabled("cpu") and torch.get_autocast_dtype("cpu") == torch.bfloat16
            )
        return original_loss(self, *args, **kwargs)

    monkeypatch.setattr(Standin, "loss", spying_loss)
    for precision in ("fp32", "bf16"):
        seen.clear()
        cfg = _config(small_dataset, steps=2, precision=precision, val=ValConfig(every=0, steps=1))
        assert _run(cfg, tmp_path / precision).train_loss > 0
        assert seen and all(seen) == (precision == "bf16") and any(seen) == (precision == "bf16")


def test_freezing_keeps_other_weights(small_dataset: Path, tmp_path: Path):
    """Training only the fusion layer and the last block leaves every other weight untouched."""
    cfg = _config(small_dataset, steps=3, train_only=("fusion.*",), train_last_blocks=1, ema_decay=0.0)
    _run(cfg, tmp_path / "pre")
    warm = dataclasses.replace(cfg, init_from=str(tmp_path / "pre" / "final"))
    _run(warm, tmp_path / "warm")
    before = load_file(str(tmp_path / "pre" / "final" / "model.safetensors"))
    after = load_file(str(tmp_path / "warm" / "final" / "model.safetensors"))
    for key in before:
        changed = not torch.equal(before[key], after[key])
        assert changed == (key.startswith("fusion.") or key.startswith("blocks.2.")), key


def test_lr_scales_train_matching_parameters_at_their_factor(small_dataset: Path, tmp_path: Path, capsys):
    """optim.lr_scales: AdamW's first step moves each weight by its group's lr (sign of the gradient), so
    fusion weights at 10x move 10x as far as the others; the run's logged lr stays the base lr."""
    optim = OptimConfig(lr=1e-3, weight_decay=0.0, grad_clip=1e6, lr_scales=(("fusion.*", 10.0),))
    cfg = _config(small_dataset, steps=1, ema_decay=0.0, optim=optim, val=ValConfig(every=0))
    _run(cfg, tmp_path / "pre")
    cfg = dataclasses.replace(cfg, init_from=str(tmp_path / "pre" / "final"))
    _run(dataclasses.replace(cfg, optim=dataclasses.replace(optim, lr_scales=())), tmp_path / "plain")
    capsys.readouterr()
    _run(cfg, tmp_path / "scaled")
    said = "".join(capsys.readouterr())
    assert "optim.lr_scales: 'fusion.*' at 10x lr: 2 trained tensor(s)\n" in said
    missing = dataclasses.replace(optim, lr_scales=(("fuson.*", 10.0),))
    _run(dataclasses.replace(cfg, optim=missing), tmp_path / "typo")
    assert "'fuson.*' at 10x lr: 0 trained tensor(s) (matches none" in "".join(capsys.readouterr())
    init = load_file(str(tmp_path / "pre" / "final" / "model.safetensors"))
    after = load_file(str(tmp_path / "scaled" / "final" / "model.safetensors"))
    plain = load_file(str(tmp_path / "plain" / "final" / "model.safetensors"))

    def step_size(weights, key):
        delta = (weights[key] - init[key]).abs()
        return float(delta[delta > 0].median())

    assert step_size(after, "fusion.weight") == pytest.approx(
        10 * step_size(after, "blocks.0.weight"), rel=0.05
    )
    assert step_size(plain, "fusion.weight") == pytest.approx(step_size(plain, "blocks.0.weight"), rel=0.05)
    logged = [json.loads(line) for line in (tmp_path / "scaled" / "log.jsonl").read_text().splitlines()]
    plain_logged = [json.loads(line) for line in (tmp_path / "plain" / "log.jsonl").read_text().splitlines()]
    lrs = [r["lr"] for r in logged if r.get("kind") == "train"]
    assert lrs and lrs == [r["lr"] for r in plain_logged if r.get("kind") == "train"]
    with pytest.raises(ConfigError, match="lr_scales"):
        OptimConfig(lr_scales=(("fusion.*", 0.0),))


def test_select_trainable_errors():
    with pytest.raises(ConfigError, match="no parameter left to train"):
        select_trainable(Standin(), ("nothing*",), 0, ())
    chosen = select_trainable(Standin(), (), 2, ())
    assert set(chosen) == {"blocks.1.weight", "blocks.1.bias", "blocks.2.weight", "blocks.2.bias"}


def test_schedule_warmup_then_cosine():
    cfg = ScheduleConfig(warmup_steps=10, warmup_start=0.1, final_ratio=0.01)
    assert lr_factor(0, 100, cfg) == pytest.approx(0.1)
    assert lr_factor(10, 100, cfg) == pytest.approx(1.0)
    assert lr_factor(55, 100, cfg) == pytest.approx(0.505, abs=1e-3)
    assert lr_factor(100, 100, cfg) == pytest.approx(0.01)
    assert lr_factor(5, 100, cfg) < lr_factor(9, 100, cfg)


def test_ema_average():
    p = torch.nn.Parameter(torch.zeros(3))
    ema = EMA([("p", p)], decay=0.5)
    with torch.no_grad():
        p.fill_(1.0)
    ema.update()  # decay min(0.5, 1/10) = 0.1
    assert torch.allclose(ema.shadow["p"], torch.full((3,), 0.9))
    ema.swap()
    assert torch.allclose(p, torch.full((3,), 0.9))
    ema.swap()
    assert torch.allclose(p, torch.ones(3))


def test_warmup_freezing_keeps_the_pretraining_cache(small_dataset: Path, tmp_path: Path):
    """Freezing parts for a warm-up keeps the encoder id, so the pretraining cache is reused."""
    from tracegen.train.trainer import Trainer

    ids = []
    for train_only in ((), ("fusion.*",)):
        cfg = _config(small_dataset, feature_cache=str(tmp_path / "cache"), train_only=train_only)
        trainer = Trainer(
            cfg, tmp_path / f"run{len(ids)}", model_factory=factory, model_loader=Standin.from_pretrained
        )
        ids.append(trainer.cache.encoder)
    assert ids[0] == ids[1]


def test_subnormal_flushing_is_on_only_while_training(tmp_path, monkeypatch):
    """A run on CPU flushes subnormals (softmax maps underflow into them and run several times slower) and
    leaves the process as it found it (hypothesis-based tests elsewhere need subnormals)."""
    import torch

    from tracegen.train.trainer import Trainer

    seen = []

    def fake_run(self, stop_at_step):
        seen.append(torch.tensor([1e-40], dtype=torch.float32).item())
        return None

    monkeypatch.setattr(Trainer, "_run", fake_run)
    trainer = Trainer.__new__(Trainer)
    trainer.config = type("C", (), {"flush_denormal": True})()
    trainer.ctx = type("X", (), {"device": torch.device("cpu")})()
    trainer.run()
    assert seen == [0.0]
    assert torch.tensor([1e-40], dtype=torch.float32).item() > 0


def test_the_end_effector_objective_reaches_the_models_loss(small_dataset: Path, tmp_path: Path, monkeypatch):
    """``objective="end_effector"`` is passed to ``model.loss`` on every training step (the default
    ``trace`` calls it as before), and without ``train_only`` it trains END_EFFECTOR_PARAMETERS, which a
    model without those parts cannot satisfy (one clear error)."""
    seen = []
    plain_loss = Standin.loss

    def loss(self, batch, frozen=None, generator=None, objective="trace"):
        if self.training:  # validation reports the trace's own loss and metrics
            seen.append(objective)
        return plain_loss(self, batch, frozen, generator)

    monkeypatch.setattr(Standin, "loss", loss)
    cfg = _config(small_dataset, steps=2, objective="end_effector", train_only=("fusion.*",))
    cfg = dataclasses.replace(cfg, val=ValConfig(every=0))
    _run(cfg, tmp_path / "ee")
    assert seen and set(seen) == {"end_effector"}
    with pytest.raises(ConfigError, match="goal_net"):
        _run(dataclasses.replace(cfg, train_only=()), tmp_path / "ee2")
    with pytest.raises(ConfigError, match="objective"):
        dataclasses.replace(cfg, objective="decoder")
