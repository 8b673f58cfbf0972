"""``run_bench``: experiments over cached stages -> ``results.json``, ``report.md``, ``report.html``.

``OUT/stages/`` holds the cached stages (see :mod:`tracegen.bench.cache`), ``OUT/bench.json`` the
settings of the last run; the results and reports are written at the end, atomically, from what the
experiments returned.
"""

from __future__ import annotations

import json
import os
import platform
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

from tracegen.bench.cache import StageCache, digest
from tracegen.bench.config import EXPERIMENTS, BenchConfig, check_training_overrides
from tracegen.errors import InputError
from tracegen.io import atomic_write_text

SETTINGS_FILE = "bench.json"
RESULTS_FILE = "results.json"
RESULTS_FORMAT = "tracegen.bench.results"
RESULTS_VERSION = 1


def expand_experiments(names: Sequence[str]) -> tuple[str, ...]:
    """``paper`` -> every experiment; otherwise the names, checked and in the canonical order."""
    chosen = set()
    for name in names:
        if name == "paper":
            chosen |= set(EXPERIMENTS)
        elif name in EXPERIMENTS:
            chosen.add(name)
        else:
            raise InputError(f"experiment {name!r}: unknown (known: paper, {', '.join(EXPERIMENTS)})")
    if not chosen:
        raise InputError("no experiment named (paper, " + ", ".join(EXPERIMENTS) + ")")
    return tuple(e for e in EXPERIMENTS if e in chosen)


def _versions() -> dict[str, str]:
    import numpy
    import torch

    import tracegen

    out = {"tracegen": tracegen.__version__, "python": platform.python_version()}
    out.update(numpy=numpy.__version__, torch=torch.__version__)
    try:
        import mujoco

        out["mujoco"] = mujoco.__version__
    except ImportError:
        out["mujoco"] = "missing"
    return out


def _cpu() -> dict[str, Any]:
    """The CPU's name, torch's kernel level for it and whether it runs bf16 natively (where it does not,
    the models train and predict in fp32: emulated bf16 is tens of times slower)."""
    import torch

    from tracegen.devices import bf16_is_fast

    name = platform.processor() or ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                name = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "cpu_model": name,
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "bf16_native": bf16_is_fast("cpu"),
    }


def _load() -> float:
    return os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")


def previous_settings(out: str | Path) -> dict[str, Any] | None:
    """The settings recorded by the last run in ``out`` (None if there is none)."""
    path = Path(out) / SETTINGS_FILE
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise InputError(f"{path}: unreadable ({err})") from None


def _print(line: str) -> None:
    print(line, flush=True)


def run_bench(
    out: str | Path,
    experiments: Sequence[str],
    config: BenchConfig,
    budget: str = "custom",
    progress: bool = False,
    log: Callable[[str], None] = _print,
) -> dict[str, Any]:
    """Run ``experiments`` (names or ``paper``) into ``out``; returns what ``results.json`` holds."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # see tracegen.demo: sleeping OpenMP waits
    names = expand_experiments(experiments)
    check_training_overrides(config)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    config_dict = json.loads(json.dumps(asdict(config)))
    atomic_write_text(
        out / SETTINGS_FILE,
        json.dumps({"budget": budget, "experiments": names, "config": config_dict}, indent=1),
    )
    from tqdm import tqdm

    from tracegen.bench.experiments import EXPERIMENT_RUNNERS
    from tracegen.bench.stages import Stages

    cache = StageCache(out, log)
    stages = Stages(cache, config, progress=progress, log=log)
    start, load_start = time.perf_counter(), _load()
    done = []
    bar = tqdm(total=len(names), desc="bench", unit="exp", disable=not progress)
    for name in names:
        t = time.perf_counter()
        exp = EXPERIMENT_RUNNERS[name](stages)
        exp.seconds = round(time.perf_counter() - t, 1)
        done.append(asdict(exp))
        log(f"[bench] {name}: done in {exp.seconds:.0f} s")
        bar.update()
    bar.close()
    results = {
        "format": RESULTS_FORMAT,
        "version": RESULTS_VERSION,
        "budget": budget,
        "experiments": done,
        "config": config_dict,
        "config_digest": digest(config_dict),
        "stages": cache.summary(),
        "seconds": round(time.perf_counter() - start, 1),
        "machine": {
            "cpus": os.cpu_count(),
            "load_average_start": load_start,
            "load_average_end": _load(),
            "platform": platform.platform(),
            **_cpu(),
        },
        "versions": _versions(),
        "argv": sys.argv[1:],
    }
    from tracegen.bench.report import write_reports

    atomic_write_text(out / RESULTS_FILE, json.dumps(results, indent=1, default=str) + "\n")
    md, page = write_reports(out, results)
    log(f"[bench] results: {out / RESULTS_FILE}; reports: {md}, {page}")
    return results


__all__ = ["expand_experiments", "previous_settings", "run_bench"]
