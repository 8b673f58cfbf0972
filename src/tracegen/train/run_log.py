"""Run logging: console lines, ``train.csv`` / ``val.csv``, ``log.jsonl``, and optional TensorBoard / W&B."""

from __future__ import annotations

import csv
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

from tracegen.errors import BackendUnavailableError


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        return f"{value:.4g}"
    return str(value)


class RunLogger:
    """Writes every record to JSONL and a per-kind CSV and prints a one-line summary (rank 0: ``enabled``)."""

    def __init__(
        self,
        run_dir: Path,
        enabled: bool = True,
        tensorboard: bool = False,
        wandb: bool = False,
        wandb_project: str = "tracegen",
        config: dict[str, Any] | None = None,
        console: Any = None,
    ) -> None:
        self.run_dir = Path(run_dir)
        self.enabled = enabled
        self.console = console if console is not None else sys.stderr
        self._csv_columns: dict[str, list[str]] = {}
        self._tb = None
        self._wandb = None
        self.start = time.time()
        if not enabled:
            return
        self.run_dir.mkdir(parents=True, exist_ok=True)
        if tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter
            except ImportError:
                raise BackendUnavailableError(
                    "--tensorboard: the tensorboard package is not installed (pip install tensorboard)"
                ) from None
            self._tb = SummaryWriter(str(self.run_dir / "tensorboard"))
        if wandb:
            try:
                import wandb as wandb_lib
            except ImportError:
                raise BackendUnavailableError(
                    "--wandb: the wandb package is not installed (pip install wandb)"
                ) from None
            self._wandb = wandb_lib.init(project=wandb_project, dir=str(self.run_dir), config=config or {})

    def info(self, text: str) -> None:
        if self.enabled:
            print(text, file=self.console, flush=True)

    def log(self, kind: str, step: int, metrics: dict[str, Any], echo: bool = True) -> None:
        if not self.enabled:
            return
        record = {"kind": kind, "step": step, "time_s": round(time.time() - self.start, 3), **metrics}
        with open(self.run_dir / "log.jsonl", "a") as f:
            f.write(json.dumps(record, allow_nan=True) + "\n")
        path = self.run_dir / f"{kind}.csv"
        columns = self._csv_columns.get(kind)
        if columns is None:
            if path.is_file() and path.stat().st_size > 0:
                with open(path) as f:
                    columns = next(csv.reader(f))
            else:
                columns = list(record)
                with open(path, "w", newline="") as f:
                    csv.writer(f).writerow(columns)
            self._csv_columns[kind] = columns
        with open(path, "a", newline="") as f:
            csv.writer(f).writerow([record.get(c, "") for c in columns])
        if self._tb is not None:
            for key, value in metrics.items():
                if isinstance(value, (int, float)):
                    self._tb.add_scalar(f"{kind}/{key}", value, step)
        if self._wandb is not None:
            self._wandb.log(
                {f"{kind}/{k}": v for k, v in metrics.items() if isinstance(v, (int, float))}, step=step
            )
        if echo:
            shown = " ".join(f"{k}={_fmt(v)}" for k, v in metrics.items())
            self.info(f"[{kind} step {step}] {shown}")

    def close(self) -> None:
        if self._tb is not None:
            self._tb.close()
        if self._wandb is not None:
            self._wandb.finish()
