"""Overfit check: the ``tiny`` model structure learns a few synthetic traces and sampling reproduces them.

Trains on ``--samples`` synthetic observation-trace-instruction triplets (``tracegen.model.synthetic``) for
``--steps`` AdamW steps, then samples each one (Heun) and reports the average displacement error (ADE, image
fractions, valid steps, all grid points and moving points only) against the zero-motion baseline.

    nice .venv/bin/python benchmarks/model_overfit.py                       # the full tiny preset
    nice .venv/bin/python benchmarks/model_overfit.py --small --steps 300   # the shrunk test configuration
    # one real forged sample, with the data-fitted target scale; errors also in px of a 256-px image
    nice .venv/bin/python benchmarks/model_overfit.py --data DATASET --samples 1 --repeat 8 --steps 600
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from tracegen.model import TraceGen, load_config
from tracegen.model.synthetic import SyntheticSpec, average_displacement_error, synthetic_batch

SMALL = [
    "rgb_primary.image_size=32", "rgb_primary.conv_channels=[16,32,64]",
    "depth.image_size=32", "depth.conv_channels=[8,16,16]", "text.max_length=8",
    "fusion.width=64", "decoder.num_layers=2", "decoder.num_heads=2", "decoder.head_dim=64",
    "decoder.time_embed_dim=64", "trace.grid_size=10",
]  # fmt: skip


def moving_ade(pred: torch.Tensor, target: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """ADE over the points that move in the target only, per sample."""
    moving = (target[..., -1, :2] - target[..., 0, :2]).norm(dim=-1) > 1e-6  # (B, N)
    out = []
    for i in range(target.shape[0]):
        idx = moving[i]
        p = pred[i : i + 1, :, idx] if pred.dim() == 5 else pred[i : i + 1, idx]
        out.append(average_displacement_error(p, target[i : i + 1, idx], valid[i : i + 1]))
    return torch.cat(out)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--preset", default="tiny")
    parser.add_argument("--small", action="store_true", help="shrink the model as the tests do")
    parser.add_argument("--samples", type=int, default=4)
    parser.add_argument(
        "--repeat", type=int, default=2, help="copies of each sample per batch (fresh t, noise)"
    )
    parser.add_argument("--steps", type=int, default=600)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--sample-steps", type=int, default=10)
    parser.add_argument("--image-size", type=int, default=64)
    parser.add_argument(
        "--speed", type=float, default=0.03, help="per-step motion of the block (image fraction)"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--override", action="append", default=[])
    parser.add_argument("--data", default="", help="overfit the first --samples samples of a forged dataset")
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.set_flush_denormal(True)  # as the trainer does on CPU (softmax maps underflow into subnormals)

    torch.manual_seed(args.seed)
    overrides = ([*SMALL] if args.small else []) + ["flow.cond_drop_prob=0.1", *args.override]
    cfg = load_config(args.preset, overrides)
    if args.data:
        data = forged_batch(args.data, args.samples, cfg)
        if cfg.flow.normalization == "data":
            from tracegen.train.trainer import fit_normalization

            items = [{k: v[i] for k, v in data.items()} for i in range(args.samples)]
            cfg = fit_normalization(items, cfg, args.samples)
    else:
        spec = SyntheticSpec(
            height=args.image_size, width=args.image_size, speed=args.speed, block=0.5, min_valid=16
        )
        data = synthetic_batch(args.samples, trace=cfg.trace, spec=spec, seed=args.seed)
    model = TraceGen(cfg).train()
    reps = range(args.repeat)
    train = {}
    for k, v in data.items():
        train[k] = (
            v.repeat_interleave(args.repeat, 0)
            if isinstance(v, torch.Tensor)
            else [s for s in v for _ in reps]
        )
    frozen = model.encode_frozen(train)
    opt = torch.optim.AdamW(model.trainable_parameters(), lr=args.lr, weight_decay=0.0)
    gen = torch.Generator().manual_seed(args.seed)
    counts = model.parameter_counts()
    trainable = sum(t for _, t in counts.values())
    name = args.preset + (" (small)" if args.small else "")
    print(
        f"preset {name}: {trainable / 1e6:.2f} M trainable, {cfg.num_trace_tokens} trace + "
        f"{model.num_cond_tokens} condition tokens, batch {args.samples * args.repeat}"
    )
    losses, times = [], []
    for step in range(args.steps):
        t0 = time.perf_counter()
        loss = model.loss(train, frozen=frozen, generator=gen)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
        times.append(time.perf_counter() - t0)
        losses.append(loss.item())
        if (step + 1) % max(1, args.steps // 10) == 0:
            window = statistics.mean(losses[-max(1, args.steps // 10) :])
            print(f"step {step + 1:5d}  loss {window:.4f}  {statistics.median(times):.3f} s/step", flush=True)
    model.eval()
    t0 = time.perf_counter()
    pred = model.sample(data, num_samples=4, steps=args.sample_steps, solver="heun", seed=0)
    sample_s = time.perf_counter() - t0
    zero = data["uvz"][:, :, :1].expand_as(data["uvz"])
    ade = average_displacement_error(pred, data["uvz"], data["valid"])
    ade0 = average_displacement_error(zero, data["uvz"], data["valid"])
    mov = moving_ade(pred, data["uvz"], data["valid"])
    mov0 = moving_ade(zero, data["uvz"], data["valid"])
    tenth = max(1, args.steps // 10)
    first, last = statistics.mean(losses[:tenth]), statistics.mean(losses[-tenth:])
    print(f"loss first 10% {first:.4f} -> last 10% {last:.4f}; median {statistics.median(times):.3f} s/step")
    print(f"sampling {args.samples} x 4 traces, Heun {args.sample_steps} steps: {sample_s:.2f} s")
    for label, a, b in (("all points", ade, ade0), ("moving points", mov, mov0)):
        print(
            f"ADE {label:14s} model {a.mean():.4f}  zero motion {b.mean():.4f}  "
            f"ratio {a.mean() / b.mean():.3f}"
        )
    from tracegen.bench.metrics import TraceErrorAccumulator

    acc, acc0 = TraceErrorAccumulator(), TraceErrorAccumulator()
    args_px = (data["uvz"], data["valid"], data["visible"], data["has_depth"])
    acc.update(pred, *args_px)
    acc0.update(zero, *args_px)
    m, m0 = acc.compute(), acc0.compute()
    print(
        f"px at 256 (visible, valid steps): ADE {m['ade_px']:.3f} (zero motion {m0['ade_px']:.3f}); "
        f"moving-point ADE {m.get('ade_px_moving', float('nan')):.3f} "
        f"(zero motion {m0.get('ade_px_moving', float('nan')):.3f}); static drift {m['static_drift_px']:.3f}"
    )


def forged_batch(path: str, count: int, cfg) -> dict:
    """The first ``count`` samples of a forged dataset as a training batch at the model's image size."""
    from tracegen.train.config import DataConfig
    from tracegen.train.datasets import collate, open_datasets

    data = DataConfig(paths=(path,), val_fraction=0.0, image_size=cfg.rgb_primary.image_size)
    dataset = open_datasets(data, cfg.trace).train
    return collate([dataset[i] for i in range(min(count, len(dataset)))])


if __name__ == "__main__":
    main()
