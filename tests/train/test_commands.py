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
