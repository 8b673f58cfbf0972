"""Where a trained TraceGen falls short: under- or over-fitting, and per task, the end points.

Two measurements on a training set and a held-out set (same checkpoint):

1. **Clean-trace error per noise level**: the network's estimate of the clean (normalised) targets x0 from
   x_t at fixed t (1 = pure noise: the estimate comes from the image and instruction alone), as the loss's
   weighted MSE over the same noise draw, beside predicting zero. Train ~ held-out at t = 1 means the model
   under-fits what the image says; train << held-out means it memorises layouts.
2. **Moving-point end-point error per task** (px at 256): the mean distance, at the last valid step, between
   the predicted and true positions of points whose true trace moves more than ``--moving-px``, for the
   model (one sample, Heun, 10 steps), zero motion, the mean trace and nearest-neighbour retrieval (fitted on
   the training set, so on the training set itself nearest is 0 by construction).

    .venv/bin/python benchmarks/trace_diagnostics.py --checkpoint RUN/final --train DATA/train \
        --heldout DATA/heldout --samples 30
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

import numpy as np

REFERENCE_PX = 256


def clean_trace_errors(model, batch, times: list[float], seed: int) -> dict[str, float]:
    """Weighted MSE of the network's x0 estimate at each fixed t (normalised units), and of zero."""
    import torch

    from tracegen.model import flow
    from tracegen.model.decoder import pack, unpack

    x0, mask = model.targets(batch)
    weight = model.loss_weights(batch)
    cond, cmask, local, prior = model.conditions(batch)[:4]
    g, s = model.config.trace.grid_size, model.decoder.steps_per_frame
    noise = torch.randn(x0.shape, generator=torch.Generator().manual_seed(seed))
    out = {"zero": flow.masked_mse(torch.zeros_like(x0), x0, mask, weight).item()}
    for value in times:
        t = torch.full((x0.shape[0],), float(value))
        xt = flow.interpolate(pack(x0, g, s), pack(noise, g, s), t)
        raw = model.decoder(xt, t, cond, cmask, local).float()
        if prior is not None:  # the lead prior adds to the clean trace
            raw = raw + pack(prior, g, s)
        if model.config.flow.prediction == "velocity":
            raw = xt - t.reshape(-1, 1, 1, 1, 1) * raw  # x0 = x_t - t v
        out[f"t={value:g}"] = flow.masked_mse(unpack(raw, s), x0, mask, weight).item()
    return out


def end_point_errors(model, baselines, batch, moving_px: float, group) -> dict[str, dict[str, list[float]]]:
    """Per group, per predictor: each sample's mean end-point error of its moving points (px at 256)."""
    import torch

    pred = {"tracegen": model.sample(batch, 1, 10, "heun", seed=0)[:, 0].float()}
    for kind in ("zero_motion", "mean_trace", "nearest"):
        pred[kind] = baselines.predict(batch, kind).float()
    gt = batch["uvz"].float()
    out: dict[str, dict[str, list[float]]] = {}
    for k in range(gt.shape[0]):
        last = int(batch["valid"][k].nonzero().max())
        moved = torch.linalg.vector_norm(gt[k, :, last, :2] - gt[k, :, 0, :2], dim=-1) * REFERENCE_PX
        moving = moved > moving_px
        if not bool(moving.any()):
            continue
        rows = out.setdefault(group(batch["episode_id"][k]), {})
        for name, p in pred.items():
            err = torch.linalg.vector_norm(p[k, moving, last, :2] - gt[k, moving, last, :2], dim=-1)
            rows.setdefault(name, []).append(float(err.mean()) * REFERENCE_PX)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--checkpoint", type=Path, required=True)
    parser.add_argument("--train", type=Path, required=True)
    parser.add_argument("--heldout", type=Path, required=True)
    parser.add_argument("--samples", type=int, default=30, help="evenly spaced samples per set")
    parser.add_argument("--times", default="1,0.97,0.9,0.7,0.3")
    parser.add_argument("--moving-px", type=float, default=15.0)
    parser.add_argument("--group", default=r"(block|ball|brush|clothes|sorting)", help="regex on episode ids")
    parser.add_argument("--image-size", type=int, default=128)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", type=Path, default=None, help="JSON of every figure")
    args = parser.parse_args()
    import torch

    torch.set_num_threads(args.threads)
    from tracegen.bench.baselines import TrainingSetBaselines
    from tracegen.model import TraceGen
    from tracegen.trace import TraceSpec
    from tracegen.train.config import DataConfig
    from tracegen.train.datasets import collate, open_datasets

    pattern = re.compile(args.group)

    def group(episode: str) -> str:
        match = pattern.search(episode)
        return match.group(1) if match else "other"

    model = TraceGen.from_pretrained(args.checkpoint).eval()
    sets = {}
    for name, path in (("train", args.train), ("held-out", args.heldout)):
        data = DataConfig(paths=(str(path),), val_fraction=0.0, image_size=args.image_size)
        sets[name] = open_datasets(data, TraceSpec()).train
    baselines = TrainingSetBaselines.fit(sets["train"])
    times = [float(t) for t in args.times.split(",")]
    report: dict = {"checkpoint": str(args.checkpoint), "noise": {}, "end_point": {}}
    with torch.no_grad():
        for name, dataset in sets.items():
            picks = sorted(
                {int(i) for i in np.linspace(0, len(dataset) - 1, min(len(dataset), args.samples))}
            )
            items = [dataset[i] for i in picks]
            errors: dict[str, list[float]] = {}
            ends: dict[str, dict[str, list[float]]] = {}
            for start in range(0, len(items), 10):
                batch = collate(items[start : start + 10])
                for key, value in clean_trace_errors(model, batch, times, seed=start).items():
                    errors.setdefault(key, []).append(value * len(batch["uvz"]))
                for g, rows in end_point_errors(model, baselines, batch, args.moving_px, group).items():
                    for kind, values in rows.items():
                        ends.setdefault(g, {}).setdefault(kind, []).extend(values)
            report["noise"][name] = {k: sum(v) / len(items) for k, v in errors.items()}
            report["end_point"][name] = {
                g: {kind: float(np.median(v)) for kind, v in rows.items()}
                | {"samples": len(rows["tracegen"])}
                for g, rows in sorted(ends.items())
            }
    keys = list(report["noise"]["train"])
    print("clean-trace error (weighted MSE, normalised units; lower is better)")
    print("| set | " + " | ".join(keys) + " |\n|---|" + "---|" * len(keys))
    for name, row in report["noise"].items():
        print(f"| {name} | " + " | ".join(f"{row[k]:.3f}" for k in keys) + " |")
    kinds = ("tracegen", "zero_motion", "mean_trace", "nearest")
    print("\nmoving-point end-point error, median over samples (px at 256)")
    print("| set | task | samples | " + " | ".join(kinds) + " |\n|---|---|---|" + "---|" * len(kinds))
    for name, groups in report["end_point"].items():
        for g, row in groups.items():
            print(f"| {name} | {g} | {row['samples']} | " + " | ".join(f"{row[k]:.1f}" for k in kinds) + " |")
    if args.out:
        args.out.write_text(json.dumps(report, indent=1) + "\n")


if __name__ == "__main__":
    main()
