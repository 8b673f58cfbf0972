"""Scaling (issue 19): TraceForge episodes/min on 1 and 2 local processes and 1 and 2 Ray workers, training
samples/s on 1 and 2 DDP processes (torchrun, gloo), each with its scaling efficiency, and a projection to
64 cores / 8 processes from the measured per-worker rates (labelled as a projection, not a measurement).

Forge: ``--episodes`` synthetic RGB-D episodes (``tracegen.forge.synthetic``, textured planes, hand-held and
fixed cameras), the ``tiny`` forge config, one OpenCV thread per worker. A Ray row times ``run_forge`` on a
local instance already started and warmed up (its start and its workers' imports are reported apart); the
local engine's worker pool is started inside the timed run (as ``tracegen forge --workers N`` does), the
single local process needs none. Training: the real ``tiny`` TraceGen through
:class:`tracegen.train.trainer.Trainer`, bf16, one torch thread per process, median samples/s over the steps
after the first. Efficiency = rate(N) / (N x rate(1)).

    nice -n 19 .venv/bin/python benchmarks/scale.py --episodes 8 --train-steps 8 --out /tmp/scale.json
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

PROJECT_CORES = 64
PROJECT_PROCS = 8


def make_episodes(root: Path, count: int, frames: int) -> Path:
    from tracegen.forge.synthetic import make_scene, write_rgbd_episode

    for i in range(count):
        camera = "handheld" if i % 2 else "fixed"
        scene = make_scene(num_frames=frames, camera=camera, seed=i)
        write_rgbd_episode(scene, root / f"ep{i:03d}", extra_meta={"camera": camera})
    return root


def forge_rate(root: Path, out: Path, engine: str, workers: int) -> dict:
    """Episodes/min of one run (a Ray instance with ``workers`` CPUs is started before the clock)."""
    from tracegen.forge.config import tiny_config
    from tracegen.forge.pipeline import run_forge
    from tracegen.forge.sources import discover

    refs = discover(root)
    ray_start = None
    if engine == "ray":
        import ray

        start = time.perf_counter()
        ray.init(address="local", num_cpus=workers, include_dashboard=False, log_to_driver=False)
        # Ray keeps its worker processes: start them (and their imports) before the clock, as a cluster
        # that has been up a while would have them
        run_forge(
            refs[:workers], out.with_name(out.name + "-warm"), tiny_config(), workers=workers, engine="ray"
        )
        ray_start = time.perf_counter() - start
    try:
        start = time.perf_counter()
        summary = run_forge(refs, out, tiny_config(), workers=workers, engine=engine)
        wall = time.perf_counter() - start
    finally:
        if engine == "ray":
            import ray

            ray.shutdown()
    return {
        "part": "forge",
        "engine": engine,
        "workers": workers,
        "episodes": summary.episodes_written + summary.episodes_without_samples,
        "failed": len(summary.failed),
        "samples": summary.samples,
        "wall_s": wall,
        "per_min": 60.0 * len(refs) / wall,
        "ray_start_s": ray_start,
    }


def train_worker(data: Path, run: Path, steps: int, batch: int, out: Path) -> None:
    """One process of a training measurement (run alone or under torchrun)."""
    import torch

    from tracegen.train.config import DataConfig, TrainConfig, ValConfig
    from tracegen.train.distributed import init_from_env, shutdown
    from tracegen.train.trainer import Trainer

    ctx = init_from_env("cpu")
    torch.set_num_threads(1)
    cfg = TrainConfig(
        model="tiny",
        data=DataConfig(paths=(str(data),), val_fraction=0.0, image_size=0),
        val=ValConfig(every=0, max_batches=1, baselines=False, sensitivity=False),
        steps=steps,
        batch_size=batch,
        precision="bf16",
        save_every=0,
        log_every=1,
        progress=False,
        device="cpu",
    )
    Trainer(cfg, run, ctx=ctx).run()
    shutdown()
    if ctx.is_main:
        rows = [r for r in csv.DictReader(open(run / "train.csv")) if int(r["step"]) >= 2]
        rate = statistics.median(float(r["samples_per_s"]) for r in rows)
        out.write_text(json.dumps({"samples_per_s": rate}))


def train_rate(data: Path, work: Path, procs: int, steps: int, batch: int) -> dict:
    """Median samples/s of ``procs`` DDP processes together (one plain process when ``procs`` is 1)."""
    out = work / f"train-{procs}.json"
    args = [__file__, "--train-worker", str(data), str(work / f"run-{procs}"), str(out)]
    args += ["--train-steps", str(steps), "--batch-size", str(batch)]
    launcher = (
        ["-m", "torch.distributed.run", "--standalone", "--nproc_per_node", str(procs)] if procs > 1 else []
    )
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run([sys.executable, *launcher, *args], env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        print(proc.stderr[-3000:], file=sys.stderr)
        return {"part": "train", "procs": procs, "samples_per_s": float("nan")}
    return {"part": "train", "procs": procs, **json.loads(out.read_text())}


def efficiency(rows: list[dict], key: str, count: str) -> None:
    """Adds ``efficiency`` = rate / (n x rate at n = 1) to rows of the same engine."""
    base: dict = {}
    for r in rows:
        if r[count] == 1:
            base[r.get("engine", "")] = r[key]
    for r in rows:
        one = base.get(r.get("engine", ""))
        r["efficiency"] = r[key] / (r[count] * one) if one else float("nan")


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--episodes", type=int, default=8)
    parser.add_argument("--frames", type=int, default=24)
    parser.add_argument("--train-steps", type=int, default=8)
    parser.add_argument("--batch-size", type=int, default=4)
    parser.add_argument("--train-episodes", type=int, default=8, help="synthetic episodes (x 2 samples)")
    parser.add_argument("--out", type=Path, default=None, help="also write the rows as JSON")
    parser.add_argument("--train-worker", nargs=3, metavar=("DATA", "RUN", "OUT"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.train_worker:
        data, run, out = (Path(p) for p in args.train_worker)
        train_worker(data, run, args.train_steps, args.batch_size, out)
        return
    import cv2

    cv2.setNumThreads(1)
    load_before = os.getloadavg()
    work = Path(tempfile.mkdtemp(prefix="scale_"))
    root = make_episodes(work / "episodes", args.episodes, args.frames)
    forge = []
    for engine in ("local", "ray"):
        for workers in (1, 2):
            forge.append(forge_rate(root, work / f"forged-{engine}-{workers}", engine, workers))
            print(f"forge {engine} x{workers}: {forge[-1]['per_min']:.1f} episodes/min", file=sys.stderr)
    efficiency(forge, "per_min", "workers")

    from tracegen.model import load_config
    from tracegen.train.synthetic import SyntheticConfig, make_dataset

    spec = load_config("tiny").trace
    data = make_dataset(
        work / "train-data", args.train_episodes, spec, SyntheticConfig(image_size=128, block_size=25)
    )
    train = [train_rate(data, work, p, args.train_steps, args.batch_size) for p in (1, 2)]
    efficiency(train, "samples_per_s", "procs")
    load_after = os.getloadavg()

    print(
        f"machine: {os.cpu_count()} cores; load average before {load_before[0]:.2f}, "
        f"after {load_after[0]:.2f}"
    )
    print("\n| part | engine | workers | rate | wall s | efficiency |\n|---|---|---|---|---|---|")
    for r in forge:
        print(
            f"| forge | {r['engine']} | {r['workers']} | {r['per_min']:.1f} episodes/min | "
            f"{r['wall_s']:.1f} | {r['efficiency']:.0%} |"
        )
    for r in train:
        print(
            f"| train | DDP (gloo) | {r['procs']} | {r['samples_per_s']:.2f} samples/s | | "
            f"{r['efficiency']:.0%} |"
        )
    ray_start = [r["ray_start_s"] for r in forge if r["ray_start_s"]]
    print(
        "\nRay instance start + worker warm-up (not in the rates): "
        + ", ".join(f"{s:.1f} s" for s in ray_start)
    )
    best_forge = max((r for r in forge if r["workers"] == 1), key=lambda r: r["per_min"])
    eff_forge = min(1.0, max(r["efficiency"] for r in forge if r["workers"] == 2))
    eff_train = min(1.0, next(r["efficiency"] for r in train if r["procs"] == 2))
    one_train = next(r["samples_per_s"] for r in train if r["procs"] == 1)
    print(
        "\nPROJECTION (not measured): per-worker rate x workers x the measured 2-worker efficiency "
        "(capped at 100%)"
    )
    print("| what | projected |\n|---|---|")
    print(
        f"| forge, {PROJECT_CORES} cores ({best_forge['engine']}) | "
        f"{best_forge['per_min'] * PROJECT_CORES * eff_forge:.0f} episodes/min |"
    )
    print(
        f"| train, {PROJECT_PROCS} DDP processes at this CPU's per-process rate | "
        f"{one_train * PROJECT_PROCS * eff_train:.1f} samples/s |"
    )
    if args.out:
        args.out.write_text(
            json.dumps(
                {"load_before": load_before, "load_after": load_after, "forge": forge, "train": train},
                indent=2,
            )
        )


if __name__ == "__main__":
    main()
