"""Training checkpoints: the ``save_pretrained`` layout plus the state needed for an exact resume.

A checkpoint directory holds (docs/data-format.md §4):

- ``config.json`` + ``model.safetensors``: written by ``model.save_pretrained`` — trainable weights only
  (frozen encoders are referenced by id), the **EMA** weights when EMA is on. ``predict`` / ``sim eval`` /
  ``warmup --from`` take the directory as is.
- ``training_state.safetensors``: the live trained weights (``param.*``), the EMA (``ema.*``) and the AdamW
  moments (``optim.<index>.<key>``).
- ``trainer_state.json``: step, epoch and position in the epoch, scheduler state, optimiser hyper-parameters,
  EMA update count, best metric, the training config, world size.

Directories are written under a temporary name and renamed, so a crash never leaves a half checkpoint.
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import torch

from tracegen.errors import InputError
from tracegen.io import atomic_write_text

STATE_FILE = "training_state.safetensors"
TRAINER_FILE = "trainer_state.json"


@dataclass
class TrainerState:
    """Progress counters saved in ``trainer_state.json``."""

    step: int = 0
    epoch: int = 0
    position: int = 0
    samples_seen: int = 0
    best_metric: float | None = None
    best_step: int | None = None
    ema_updates: int = 0
    world_size: int = 1

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class LoadedState:
    trainer: TrainerState
    tensors: dict[str, torch.Tensor] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)


def optimizer_tensors(
    optimizer: torch.optim.Optimizer,
) -> tuple[dict[str, torch.Tensor], list[dict[str, Any]]]:
    """AdamW state as flat tensors (``optim.<i>.<key>``) plus its JSON-able param groups."""
    state = optimizer.state_dict()
    tensors = {}
    for index, entry in state["state"].items():
        for key, value in entry.items():
            tensors[f"optim.{index}.{key}"] = (
                value if isinstance(value, torch.Tensor) else torch.tensor(value)
            )
    groups = [
        {k: (list(v) if isinstance(v, tuple) else v) for k, v in g.items()} for g in state["param_groups"]
    ]
    return tensors, groups


def load_optimizer(
    optimizer: torch.optim.Optimizer, tensors: dict[str, torch.Tensor], groups: list[dict]
) -> None:
    state: dict[int, dict[str, torch.Tensor]] = {}
    for name, value in tensors.items():
        if not name.startswith("optim."):
            continue
        _, index, key = name.split(".", 2)
        state.setdefault(int(index), {})[key] = value
    fixed = [{k: (tuple(v) if k == "betas" else v) for k, v in g.items()} for g in groups]
    current = optimizer.state_dict()["param_groups"]
    if [len(g["params"]) for g in current] != [len(g["params"]) for g in fixed]:
        raise InputError(
            "resume: the checkpoint's optimiser groups do not match this run's trainable parameters"
        )
    optimizer.load_state_dict({"state": state, "param_groups": fixed})


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, torch.Tensor):
        return value.tolist()
    if isinstance(value, (int, float, str, bool)) or value is None:
        return value
    return None  # callables (LambdaLR's lambdas) are rebuilt from the config


def save_checkpoint(
    directory: str | Path,
    model: torch.nn.Module,
    trained: dict[str, torch.nn.Parameter],
    optimizer: torch.optim.Optimizer,
    scheduler: Any,
    ema: Any,
    state: TrainerState,
    train_config: dict[str, Any],
    extra: dict[str, Any] | None = None,
) -> Path:
    """Write one checkpoint directory atomically (rank 0 only). Returns its path."""
    from safetensors.torch import save_file

    directory = Path(directory)
    tmp = directory.parent / f".{directory.name}.tmp-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    try:
        if ema is not None:
            ema.swap()
        try:
            model.save_pretrained(tmp)
        finally:
            if ema is not None:
                ema.swap()
        tensors = {f"param.{name}": p.detach().cpu().contiguous() for name, p in trained.items()}
        if ema is not None:
            tensors.update({k: v.cpu().contiguous() for k, v in ema.state_tensors().items()})
        optim, groups = optimizer_tensors(optimizer)
        tensors.update({k: v.cpu().contiguous() for k, v in optim.items()})
        save_file(tensors, str(tmp / STATE_FILE))
        payload = {
            "format": "tracegen.trainer",
            "version": 1,
            "state": state.to_json(),
            "scheduler": _jsonable(scheduler.state_dict()),
            "optimizer_groups": _jsonable(groups),
            "trained_parameters": sorted(trained),
            "train_config": train_config,
            **(extra or {}),
        }
        atomic_write_text(tmp / TRAINER_FILE, json.dumps(payload, indent=2) + "\n")
        from tracegen.model.card import write_model_card
        from tracegen.model.config import TraceGenConfig

        if isinstance(getattr(model, "config", None), TraceGenConfig):  # again, with data and metrics
            write_model_card(tmp, model.config)
        if directory.exists():
            old = directory.parent / f".{directory.name}.old-{os.getpid()}"
            os.replace(directory, old)
            os.replace(tmp, directory)
            shutil.rmtree(old)
        else:
            os.replace(tmp, directory)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    return directory


def is_checkpoint(path: Path) -> bool:
    return (path / TRAINER_FILE).is_file() and (path / STATE_FILE).is_file()


def latest_checkpoint(run_dir: str | Path) -> Path | None:
    """The newest ``checkpoints/step-*`` of a run (or ``run_dir`` itself if it is a checkpoint)."""
    run_dir = Path(run_dir)
    if is_checkpoint(run_dir):
        return run_dir
    candidates = [p for p in (run_dir / "checkpoints").glob("step-*") if is_checkpoint(p)]
    if not candidates:
        return None
    return max(candidates, key=lambda p: int(p.name.split("-")[1]))


def load_checkpoint(directory: str | Path) -> LoadedState:
    """Read ``trainer_state.json`` and ``training_state.safetensors`` (never unpickles)."""
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    directory = Path(directory)
    if not is_checkpoint(directory):
        raise InputError(f"{directory}: not a training checkpoint (needs {TRAINER_FILE} and {STATE_FILE})")
    try:
        payload = json.loads((directory / TRAINER_FILE).read_text())
        tensors = load_file(str(directory / STATE_FILE))
    except (OSError, ValueError, SafetensorError) as err:
        raise InputError(f"{directory}: cannot read checkpoint ({err})") from None
    if not isinstance(payload, dict) or payload.get("format") != "tracegen.trainer":
        raise InputError(f"{directory / TRAINER_FILE}: not a tracegen trainer state")
    try:
        state = TrainerState(**payload["state"])
    except (KeyError, TypeError) as err:
        raise InputError(f"{directory / TRAINER_FILE}: malformed trainer state ({err})") from None
    return LoadedState(state, tensors, payload)


def prune_checkpoints(run_dir: Path, keep_last: int) -> None:
    """Delete all but the ``keep_last`` newest ``checkpoints/step-*`` directories."""
    ckpts = sorted(
        (p for p in (run_dir / "checkpoints").glob("step-*") if p.is_dir()),
        key=lambda p: int(p.name.split("-")[1]),
    )
    for old in ckpts[: max(len(ckpts) - max(keep_last, 1), 0)]:
        shutil.rmtree(old, ignore_errors=True)
