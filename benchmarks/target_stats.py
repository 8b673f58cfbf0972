"""Distribution of a forged dataset's network targets: what the data-fitted scale sees, and depth jumps.

For each target type (per-step increments, displacements from step 0) prints the scale that
``flow.normalization=data`` would fit and the 50/90/99/99.9 % quantiles and maximum of |target| per axis
(u/W, v/H, z metres) over valid elements of up to ``--samples`` evenly spaced samples.

    .venv/bin/python benchmarks/target_stats.py DATA/train
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from tracegen.model.normalization import fit_target_scale, raw_targets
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
    args = parser.parse_args()
    torch.set_num_threads(1)
    data = DataConfig(paths=(args.dataset,), val_fraction=0.0, image_size=32)
    train = open_datasets(data, TraceSpec()).train
    picks = sorted({int(i) for i in np.linspace(0, len(train) - 1, min(len(train), args.samples))})
    items = [train[i] for i in picks]
    print(f"{args.dataset}: {len(train)} samples, {len(items)} read")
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


if __name__ == "__main__":
    main()
