"""``tracegen train`` and ``tracegen warmup`` end to end with the real ``tiny`` TraceGen (2 steps each)."""

from __future__ import annotations

from pathlib import Path

import pytest

from tracegen.cli import main
from tracegen.trace import TraceSpec
from tracegen.train.synthetic import SyntheticConfig, make_dataset

QUICK = [
    "--steps",
    "2",
    "--batch-size",
    "2",
    "--no-progress",
    "--set",
    "val.steps=2",
    "--set",
    "val.batch_size=2",
    "--set",
    "val.max_batches=1",
    "--set",
    "log_every=1",
    "--set",
    "schedule.warmup_steps=1",
]


@pytest.fixture(scope="module")
def datasets(tmp_path_factory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("cli")
    cfg = SyntheticConfig(image_size=48, block_size=12, queries_per_episode=1)
    pre = make_dataset(root / "pre", 6, TraceSpec(), cfg, seed=0)
    demos = make_dataset(
        root / "demos",
        3,
        TraceSpec(),
        SyntheticConfig(image_size=48, block_size=12, variant=1),
        seed=1,
        prefix="demo",
    )
    return pre, demos


def test_train_then_warmup(datasets, tmp_path: Path, capsys):
    from tracegen.model import TraceGen

    pre, demos = datasets
    run = tmp_path / "pre"
    assert main(["train", "--data", str(pre), "--out", str(run), "--val-fraction", "0.3", *QUICK]) == 0
    assert (run / "final" / "model.safetensors").is_file() and (run / "best").is_dir()
    warm = tmp_path / "warm"
    args = [
        "warmup",
        "--from",
        str(run / "final"),
        "--data",
        str(demos),
        "--out",
        str(warm),
        "--adapt",
        "fusion-last",
    ]
    assert main([*args, *QUICK]) == 0
    err = capsys.readouterr().err
    assert "checkpoint:" in err and str(warm / "final") in err
    model = TraceGen.from_pretrained(warm / "final")  # what predict / sim eval load
    assert model.config == TraceGen.from_pretrained(run / "final").config


def test_the_end_effector_adapt_preset_trains_what_the_controller_follows():
    """--adapt end-effector: the end-effector objective, its 1200 steps and model settings; --steps and
    other flags still win."""
    from tracegen.train.warmup import warmup_config

    cfg = warmup_config("ckpt", ("demos",), adapt="end-effector")
    assert cfg.objective == "end_effector" and cfg.steps == 1200 and cfg.train_only == ()
    assert cfg.model_overrides == ("fusion.ee_end_at_goal=true", "fusion.goal_noise=0.0")
    assert warmup_config("ckpt", ("demos",), adapt="end-effector", overrides=("steps=50",)).steps == 50
    assert warmup_config("ckpt", ("demos",)).objective == "trace"


def test_warmup_from_scratch_needs_an_architecture(datasets, tmp_path: Path, capsys):
    _, demos = datasets
    assert main(["warmup", "--from", "scratch", "--data", str(demos), "--out", str(tmp_path / "w")]) == 1
    assert "--from scratch needs --model" in capsys.readouterr().err


def test_train_bad_data_is_one_line(tmp_path: Path, capsys):
    assert (
        main(["train", "--data", str(tmp_path / "missing"), "--out", str(tmp_path / "r"), "--no-progress"])
        == 1
    )
    assert "dataset directory not found" in capsys.readouterr().err


def test_data_normalisation_is_fitted_once_and_kept_by_warmup(datasets, tmp_path: Path):
    """flow.normalization=data: a run from scratch stores the training set's target scale in its
    checkpoint; a warm-up from it on other data keeps that scale."""
    import json

    import torch

    from tracegen.model.normalization import fit_target_scale, raw_targets
    from tracegen.train.config import DataConfig
    from tracegen.train.datasets import open_datasets

    pre, demos = datasets
    run, warm = tmp_path / "pre", tmp_path / "warm"
    overrides = ["--set", "model_overrides=[flow.normalization=data,flow.target=displacement]"]
    args = ["train", "--data", str(pre), "--out", str(run), "--val-fraction", "0", *QUICK, *overrides]
    assert main(args) == 0
    scale = json.loads((run / "final" / "config.json").read_text())["trace"]["increment_scale"]
    # independent of the trainer: every training sample's displacements (the padding held at the last valid
    # step, as the preset trains it), RMS without the top 0.1 %
    train = open_datasets(DataConfig(paths=(str(pre),), val_fraction=0.0, image_size=48), TraceSpec()).train
    items = [train[i] for i in range(len(train))]
    pairs = [
        raw_targets(
            it["uvz"][None],
            it["valid"][None],
            it["visible"][None],
            it["has_depth"][None],
            "displacement",
            hold_end=True,
        )
        for it in items
    ]
    expected = fit_target_scale(pairs)
    assert scale == pytest.approx(list(expected), rel=1e-6) and scale != [0.05, 0.05, 0.04]
    report = json.loads((run / "data_report.json").read_text())["target_normalization"]
    assert report["mode"] == "data" and report["scale"] == scale and report["target"] == "displacement"
    u = torch.cat([x[..., 0][m[..., 0]] for x, m in pairs])
    assert 0.3 < scale[0] / float(u.pow(2).mean().sqrt()) <= 1.0 + 1e-6  # an RMS, trimmed of outliers only
    args = ["warmup", "--from", str(run / "final"), "--data", str(demos), "--out", str(warm), *QUICK]
    assert main(args) == 0
    assert json.loads((warm / "final" / "config.json").read_text())["trace"]["increment_scale"] == scale
