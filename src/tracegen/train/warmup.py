"""Few-shot warm-up: fine-tune a pretrained checkpoint on a handful of demonstrations (paper §5).

``warmup(source, data, run_dir)`` is :func:`tracegen.train.trainer.train` with the ``warmup`` preset (short
schedule, lower lr, light EMA, colour jitter), ``init_from`` = the pretrained checkpoint, and optional
freezing. ``source="scratch"`` trains the same architecture from random weights (the paper's
"Random init." row); give the architecture with ``model`` (a preset or a checkpoint directory).

The result's ``final_dir`` (``RUN/final``) is a checkpoint that ``predict`` and ``sim eval`` load as is.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from tracegen.errors import ConfigError
from tracegen.train.config import (
    END_EFFECTOR_WARMUP_MODEL,
    END_EFFECTOR_WARMUP_STEPS,
    TrainConfig,
    load_train_config,
)
from tracegen.train.trainer import TrainResult, train

ADAPT_PRESETS: dict[str, dict[str, object]] = {
    "all": {"train_only": (), "train_last_blocks": 0},
    # the fusion layer, the last two decoder blocks and the decoder's output head
    "fusion-last": {
        "train_only": ("fusion.*", "*norm_final*", "*norm_out*", "*proj_out*"),
        "train_last_blocks": 2,
    },
    # only what the controller follows: the goal net and the end-effector head, on their own losses
    # (demonstrations that log the end-effector; the decoder stays as initialised)
    "end-effector": {
        "train_only": (),
        "train_last_blocks": 0,
        "objective": "end_effector",
        "steps": END_EFFECTOR_WARMUP_STEPS,
        "model_overrides": END_EFFECTOR_WARMUP_MODEL,
    },
}


def warmup_config(
    source: str,
    data: tuple[str, ...],
    model: str | None = None,
    adapt: str = "all",
    preset: str | Path = "warmup",
    overrides: tuple[str, ...] = (),
) -> TrainConfig:
    """The warm-up config: ``preset`` + data + initialisation + the ``adapt`` freezing preset + overrides."""
    if adapt not in ADAPT_PRESETS:
        raise ConfigError(f"--adapt {adapt!r}: expected one of {sorted(ADAPT_PRESETS)}")
    if source == "scratch" and not model:
        raise ConfigError(
            "--from scratch needs --model: a preset or the pretrained checkpoint whose architecture to copy"
        )
    base = load_train_config(preset)
    base = dataclasses.replace(
        base,
        data=dataclasses.replace(base.data, paths=tuple(data)),
        init_from=None if source == "scratch" else source,
        model=model or base.model,
        **ADAPT_PRESETS[adapt],
    )
    if overrides:
        from tracegen.config import apply_overrides

        base = apply_overrides(base, list(overrides))
    return base


def warmup(
    source: str,
    data: tuple[str, ...],
    run_dir: str | Path,
    model: str | None = None,
    adapt: str = "all",
    overrides: tuple[str, ...] = (),
    resume: bool = False,
) -> TrainResult:
    """Fine-tune ``source`` (a checkpoint directory or "scratch") on ``data``; returns the run's result."""
    config = warmup_config(source, data, model=model, adapt=adapt, overrides=overrides)
    return train(config, run_dir, resume=resume)
