"""Distribution of a forged dataset's network targets: what the data-fitted scale sees, and depth jumps.

For each target type (per-step increments, displacements from step 0) prints the scale that
``flow.normalization=data`` would fit and the 50/90/99/99.9 % quantiles and maximum of |target| per axis
(u/W, v/H, z metres) over valid elements of up to ``--samples`` evenly spaced samples. Then, for the
displacements as the presets train them (padding held at the last valid step, ``flow.hold_end``), the share of
moving points per task whose last-step target exceeds each ``--clips`` value (in units of the fitted scale)
on some axis: motions a clip that small cannot represent at full length.

    .venv/bin/python benchmarks/target_stats.py DATA/train
"""

from __future__ import annotations

import argparse
import re

import numpy as np
import torch

from tracegen.model.normalization import fit_target_scale, moving_points, raw_targets
from tracegen.trace import TraceSpec
from tracegen.train.config import DataConfig
from tracegen.train.datasets import open_datasets

QUANTILES = (0.5, 0.9, 0.99, 0.999)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("dataset")
    parser.add_argument("--samples", type=int, default=300)
    parser.add_argument("--clips", default="5,20", help="clip values (units of the fitted scale)")
    parser.add_argument("--moving", type=float, default=0.02, help="moving threshold, image fractions")
    parser.add_argument("--group", default=r"(block|ball|brush|clothes|sorting)", help="regex on episode ids")
    args = parser.parse_args()
    torch.set_num_threads(1)
    data = DataConfig(paths=(args.dataset,), val_fraction=0.0, image_size=32)
    train = open_datasets(data, TraceSpec()).train
    picks = sorted({int(i) for i in np.linspace(0, len(train) - 1, min(len(train), args.samples))})
    items = [train[i] for i in picks]
    print(f"{args.dataset}: {len(train)} samples, {len(items)} read")
    valid = np.array([float(it["valid"].float().mean()) for it in items])
    print(
        "valid share of a window's steps (the rest is padding after the motion ended): "
        f"median {np.median(valid):.0%}, 10-90 % {np.quantile(valid, 0.1):.0%}-{np.quantile(valid, 0.9):.0%}"
    )
    for target in ("increments", "displacement"):
        pairs = [
            raw_targets(
                it["uvz"][None], it["valid"][None], it["visible"][None], it["has_depth"][None], target
            )
            for it in items
        ]
        scale = fit_target_scale(pairs)
        print(f"{target}: fitted scale " + ", ".join(f"{v:.4g}" for v in scale))
        for axis, name in enumerate(("u/W", "v/H", "z m")):
            v = torch.cat([x[..., axis][m[..., axis]] for x, m in pairs]).abs().double()
            if v.numel() == 0:
                continue
            q = torch.quantile(v[:1_000_000], torch.tensor(QUANTILES, dtype=torch.float64)).tolist()
            cells = "  ".join(f"q{100 * p:g} {x:.4g}" for p, x in zip(QUANTILES, q, strict=True))
            print(f"  {name:4s} {cells}  max {float(v.max()):.4g}")
    clipped_shares(items, args)


def clipped_shares(items: list[dict], args: argparse.Namespace) -> None:
    """Per task: share of moving points whose last-step displacement exceeds each clip on some axis."""
    pairs = [
        raw_targets(
            it["uvz"][None],
            it["valid"][None],
            it["visible"][None],
            it["has_depth"][None],
            "displacement",
            hold_end=True,
        )
        for it in items
    ]
    scale = torch.tensor(fit_target_scale(pairs))
    pattern = re.compile(args.group)
    clips = [float(c) for c in args.clips.split(",")]
    counts: dict[str, list[float]] = {}
    for it, (raw, mask) in zip(items, pairs, strict=True):
        match = pattern.search(it["episode_id"])
        group = match.group(1) if match else "other"
        moving = moving_points(raw, mask, args.moving, "displacement")[0]
        last = (raw[0, :, -1] / scale).abs()[moving]  # (M, 3)
        row = counts.setdefault(group, [0.0] * (1 + len(clips)))
        row[0] += len(last)
        for k, clip in enumerate(clips):
            row[1 + k] += float((last > clip).any(dim=-1).sum())
    print(
        "moving points whose last-step displacement exceeds the clip (hold_end scale "
        + ", ".join(f"{v:.4g}" for v in scale.tolist())
        + ")"
    )
    for group, row in sorted(counts.items()):
        shares = "  ".join(f"clip {c:g}: {row[1 + k] / max(row[0], 1):.1%}" for k, c in enumerate(clips))
        print(f"  {group:8s} {int(row[0])} moving points  {shares}")


if __name__ == "__main__":
    main()
