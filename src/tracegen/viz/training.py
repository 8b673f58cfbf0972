"""Training curves of a run folder: the loss, and held-out moving-point ADE against the baselines."""

from __future__ import annotations

import json
from pathlib import Path

from tracegen.errors import InputError
from tracegen.io import atomic_path

BASELINE_STYLES = {
    "zero_motion": ("zero motion", "tab:gray"),
    "mean_trace": ("mean trace", "tab:orange"),
    "nearest": ("nearest neighbour", "tab:green"),
}


def read_log(run_dir: str | Path) -> tuple[list[dict], list[dict]]:
    """(train rows, val rows) of ``run_dir/log.jsonl``, each a dict with ``step`` and the metrics."""
    path = Path(run_dir) / "log.jsonl"
    if not path.is_file():
        raise InputError(f"{run_dir}: no log.jsonl (not a training run folder)")
    train, val = [], []
    for line in path.read_text().splitlines():
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue  # a line cut by a crash
        flat = {k: v for k, v in row.items() if k != "kind"}
        if row.get("kind") == "train":
            train.append(flat)
        elif row.get("kind") == "val":
            val.append(flat)
    return train, val


def save_training_curves(run_dir: str | Path, path: str | Path, metric: str = "ade_px_moving") -> Path:
    """PNG with the training loss (left) and the validation ``metric`` with the baselines' (right)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    train, val = read_log(run_dir)
    fig = Figure(figsize=(9, 3.4), dpi=110)
    FigureCanvasAgg(fig)
    ax_loss, ax_val = fig.subplots(1, 2)
    steps = [r["step"] for r in train if "loss" in r]
    ax_loss.plot(steps, [r["loss"] for r in train if "loss" in r], color="tab:blue")
    ax_loss.set_yscale("log")
    ax_loss.set_xlabel("step")
    ax_loss.set_title("flow-matching loss (train)")
    ax_loss.grid(alpha=0.3)
    rows = [r for r in val if metric in r]
    if rows:
        x = [r["step"] for r in rows]
        ax_val.plot(x, [r[metric] for r in rows], "o-", color="tab:blue", label="TraceGen")
        for key, (label, color) in BASELINE_STYLES.items():
            values = [r.get(f"{key}_{metric}") for r in rows]
            if all(v is not None for v in values):
                ax_val.plot(x, values, "--", color=color, label=label)
        ax_val.legend(fontsize=8)
    else:
        ax_val.text(0.5, 0.5, "no validation", ha="center", va="center", transform=ax_val.transAxes)
    ax_val.set_xlabel("step")
    ax_val.set_title(f"held-out {metric} (px @ 256)")
    ax_val.grid(alpha=0.3)
    fig.tight_layout()
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    return path


__all__ = ["read_log", "save_training_curves"]
