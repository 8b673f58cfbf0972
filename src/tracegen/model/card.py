"""The model card (``README.md``) of a checkpoint folder, in the Hugging Face Hub's format.

YAML metadata (licence, library, tags, and a ``tracegen`` block: preset, trace spec, normalisation,
training data, metrics) followed by a short human-readable page. Written by ``save_pretrained``; the
training data and metrics come from ``trainer_state.json`` when the folder has one (training
checkpoints), so the card is refreshed by :func:`write_model_card` before a push.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tracegen import config as config_lib
from tracegen.io import atomic_write_text
from tracegen.model.config import PRESETS, TraceGenConfig

CARD_NAME = "README.md"
TRAINER_FILE = "trainer_state.json"


@dataclass(frozen=True)
class CardInfo:
    """What the card says beyond the config.

    license: SPDX id of the weights' licence (the Hub's ``license`` field).  preset: the preset the model
    was built from (None: found from the config, or ``trainer_state.json``).  tags: extra Hub tags.
    training_data: summary (paths, samples, episodes, sources); None: from ``trainer_state.json``.
    metrics: validation metrics by name; None: from ``trainer_state.json``.  notes: free markdown.
    """

    license: str = "apache-2.0"
    preset: str | None = None
    tags: tuple[str, ...] = ()
    training_data: dict[str, Any] | None = None
    metrics: dict[str, float] | None = None
    notes: str = ""
    base_tags: tuple[str, ...] = field(default=("robotics", "tracegen", "trace-generation", "flow-matching"))


def closest_preset(config: TraceGenConfig) -> tuple[str, int]:
    """(name, number of differing settings) of the preset nearest to ``config``."""
    flat = _flatten(config_lib.to_dict(config))
    best = ("custom", 10**9)
    for name, make in PRESETS.items():
        other = _flatten(config_lib.to_dict(make()))
        diff = sum(flat.get(k) != other.get(k) for k in set(flat) | set(other))
        if diff < best[1]:
            best = (name, diff)
    return best


def _flatten(data: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(data, dict):
        out: dict[str, Any] = {}
        for key, value in data.items():
            out.update(_flatten(value, f"{prefix}{key}."))
        return out
    return {prefix[:-1]: data}


def _public_source(source: str) -> str:
    """An encoder's Hub id as is; a local folder by its last component (no local paths in a public card)."""
    if not source:
        return "(trained from scratch)"
    path = Path(source)
    if path.is_absolute() or path.exists():
        return f"{path.name} (local folder)"
    return source


def _dataset_summary(path: str) -> dict[str, Any]:
    """Counts and sources of a forged dataset's card, or just its path when it is not readable here."""
    from tracegen.dataset_format import CARD_NAME as DATASET_CARD

    entry: dict[str, Any] = {"name": Path(path).name}  # not the local path: the card is meant for the Hub
    card_path = Path(path) / DATASET_CARD
    try:
        card = json.loads(card_path.read_text())
    except (OSError, ValueError):
        return entry
    counts = card.get("counts", {})
    entry.update(
        {
            "samples": counts.get("samples"),
            "episodes": counts.get("episodes"),
            "samples_with_depth": counts.get("samples_with_depth"),
            "sources": sorted({str(s.get("name")) for s in card.get("sources", [])}),
        }
    )
    return entry


def training_summary(
    directory: str | Path,
) -> tuple[str | None, dict[str, Any] | None, dict[str, float] | None]:
    """(preset, training data, metrics) from a checkpoint's ``trainer_state.json``, or Nones."""
    path = Path(directory) / TRAINER_FILE
    if not path.is_file():
        return None, None, None
    try:
        state = json.loads(path.read_text())
    except (OSError, ValueError):
        return None, None, None
    train = state.get("train_config", {}) or {}
    data = train.get("data", {}) or {}
    progress = state.get("state", {}) or {}
    summary = {
        "datasets": [_dataset_summary(p) for p in data.get("paths", [])],
        "validation_datasets": [_dataset_summary(p) for p in data.get("val_paths", [])],
        "init_from": _public_source(train["init_from"]) if train.get("init_from") else None,
        "steps": progress.get("step"),
        "samples_seen": progress.get("samples_seen"),
        "batch_size": train.get("batch_size"),
        "world_size": progress.get("world_size"),
    }
    metrics: dict[str, float] = {}
    for key, value in (state.get("val_metrics") or {}).items():
        if isinstance(value, (int, float)) and value == value:  # drop NaN
            metrics[f"val/{key}"] = float(value)
    if progress.get("best_metric") is not None:
        best = (train.get("val", {}) or {}).get("best_metric", "best_metric")
        metrics[f"best/{best}"] = float(progress["best_metric"])
        if progress.get("best_step") is not None:
            metrics["best/step"] = float(progress["best_step"])
    preset = train.get("model") if isinstance(train.get("model"), str) else None
    return preset, summary, metrics or None


def card_metadata(
    config: TraceGenConfig, info: CardInfo, directory: str | Path | None = None
) -> dict[str, Any]:
    """The card's YAML metadata as a dict (Hub fields + a ``tracegen`` block)."""
    preset, data, metrics = training_summary(directory) if directory is not None else (None, None, None)
    nearest, changed = closest_preset(config)
    preset = (
        info.preset or preset or (nearest if changed == 0 else f"{nearest} (+{changed} changed settings)")
    )
    trace = config.trace
    return {
        "license": info.license,
        "library_name": "tracegen",
        "pipeline_tag": "robotics",
        "tags": list(dict.fromkeys([*info.base_tags, *info.tags])),
        "tracegen": {
            "preset": preset,
            "trace_spec": config_lib.to_dict(trace),
            "normalization": {
                "target": config.flow.target,
                "mode": config.flow.normalization,
                "scale": list(trace.increment_scale),
                "clip": trace.increment_clip,
                "prediction": config.flow.prediction,
            },
            "encoders": {
                name: {"backend": enc.backend, "source": _public_source(enc.source)}
                for name, enc in (
                    ("rgb_primary", config.rgb_primary),
                    ("rgb_secondary", config.rgb_secondary),
                    ("depth", config.depth),
                )
                if enc is not None
            }
            | {"text": {"source": _public_source(config.text.source)}},
            "training_data": info.training_data if info.training_data is not None else data,
            "metrics": info.metrics if info.metrics is not None else metrics,
        },
    }


def render_model_card(
    config: TraceGenConfig, info: CardInfo | None = None, directory: str | Path | None = None
) -> str:
    """The README.md text: YAML front matter (huggingface_hub's ``ModelCardData``) + a markdown page."""
    from huggingface_hub import ModelCardData

    info = info or CardInfo()
    meta = card_metadata(config, info, directory)
    tg = meta.pop("tracegen")
    data = ModelCardData(**meta, tracegen=tg)
    trace = tg["trace_spec"]
    norm = tg["normalization"]
    lines = [
        "---",
        data.to_yaml(),
        "---",
        "",
        f"# TraceGen checkpoint (`{tg['preset']}`)",
        "",
        "Predicts the 3D trace of a "
        f"{trace['grid_size']}x{trace['grid_size']} grid of scene points over {trace['horizon']} future "
        "steps from one RGB(-D) image and a language instruction (TraceGen: world modelling in 3D trace "
        "space). Each point's trace is (u/W, v/H, z metres) in the query camera; step 0 is the grid itself.",
        "",
        "```python",
        "from tracegen.model import TraceGen",
        "",
        'model = TraceGen.from_pretrained("OWNER/NAME")   # a Hub id (offline: the local cache) or a folder',
        'traces = model.predict(rgb, depth_m, "put the block on the plate", K=K, num_samples=4)',
        "```",
        "",
        "## Trace and normalisation",
        "",
        "| setting | value |",
        "|---|---|",
        f"| grid / horizon | {trace['grid_size']} x {trace['grid_size']} points, {trace['horizon']} steps |",
        f"| target | {norm['target']} ({norm['prediction']} prediction) |",
        f"| normalisation | {norm['mode']}: scale (u, v, z) = {tuple(round(s, 6) for s in norm['scale'])}, "
        f"clip {norm['clip']} |",
        f"| speed retargeting | every {trace['retarget_interval']} of robust arc length |",
        "",
        "## Encoders (frozen ones are referenced, not included)",
        "",
        *[f"- {name}: {e.get('backend', 'hf')} `{e['source']}`" for name, e in tg["encoders"].items()],
        "",
        "## Training data",
        "",
    ]
    training = tg.get("training_data")
    if training:
        for ds in training.get("datasets", []):
            counts = ", ".join(f"{k} {ds[k]}" for k in ("samples", "episodes") if ds.get(k) is not None)
            lines.append(f"- `{ds['name']}`" + (f": {counts}" if counts else ""))
        for key in ("init_from", "steps", "samples_seen", "batch_size"):
            if training.get(key) is not None:
                lines.append(f"- {key.replace('_', ' ')}: {training[key]}")
    else:
        lines.append("Not recorded (the checkpoint was saved outside a training run).")
    lines += ["", "## Metrics", ""]
    metrics = tg.get("metrics")
    if metrics:
        lines += ["| metric | value |", "|---|---|", *[f"| {k} | {v:.4g} |" for k, v in metrics.items()]]
    else:
        lines.append("None recorded.")
    lines += ["", "## Licence", "", f"Weights: `{info.license}`.", ""]
    if info.notes:
        lines += [info.notes, ""]
    return "\n".join(lines)


def write_model_card(directory: str | Path, config: TraceGenConfig, info: CardInfo | None = None) -> Path:
    """Write (or refresh) ``directory/README.md`` atomically. Returns its path."""
    path = Path(directory) / CARD_NAME
    atomic_write_text(path, render_model_card(config, info, directory))
    return path


def read_card_metadata(directory: str | Path) -> dict[str, Any]:
    """The YAML metadata of ``directory/README.md`` (huggingface_hub's parser)."""
    from huggingface_hub import ModelCard

    return ModelCard.load(Path(directory) / CARD_NAME).data.to_dict()
