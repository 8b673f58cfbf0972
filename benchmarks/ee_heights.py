"""How simple is the end-effector's path in heights over the table? Per task of a forged dataset.

Fits the table plane of each sample's query frame (``tracegen.model.table_plane``, as ``fusion.ee_height``
does) and reports, per task (the episode id's task name), the camera's height over it and the logged
end-effector track's height (``ee_uvz``) at its start, its lowest and its last valid step: mean and
standard deviation over samples — beside the same track's depth (camera z) at its lowest point, which is
what the head had to predict before.

    .venv/bin/python benchmarks/ee_heights.py --data RUN/dataset [--samples 600]
"""

from __future__ import annotations

import argparse
import re
from collections import defaultdict


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--data", required=True, help="a forged dataset with end-effector tracks")
    parser.add_argument("--samples", type=int, default=600, help="samples read (evenly spread)")
    parser.add_argument("--image-size", type=int, default=128)
    args = parser.parse_args()
    import torch

    from tracegen.model.table_plane import fit_table_plane, point_height
    from tracegen.trace import TraceSpec
    from tracegen.train.config import DataConfig
    from tracegen.train.datasets import collate, open_datasets

    data = DataConfig(paths=(args.data,), val_fraction=0.0, image_size=args.image_size)
    dataset = open_datasets(data, TraceSpec()).train
    stride = max(1, len(dataset) // args.samples)
    rows: dict[str, list[list[float]]] = defaultdict(list)
    cameras = []
    for start in range(0, len(dataset), 64 * stride):
        index = list(range(start, min(len(dataset), start + 64 * stride), stride))
        batch = collate([dataset[i] for i in index])
        keep = batch["has_ee"] & batch["has_depth"] & batch["has_K"]
        K, wh = batch["K"].float(), batch["image_wh"].float()
        plane = fit_table_plane(batch["depth"], K, wh)
        ee = batch["ee_uvz"]
        heights = point_height(plane, ee[..., :2], ee[..., 2], K, wh)  # (B, L+1)
        valid = batch["valid"]
        for i in range(len(index)):
            if not (bool(keep[i]) and bool(plane.ok[i])):
                continue
            h = heights[i][valid[i]]
            z = ee[i, :, 2][valid[i]]
            low = int(h.argmin())
            task = re.split(r"[._]", batch["episode_id"][i])[-2]
            rows[task].append([float(h[0]), float(h[low]), float(h[-1]), float(z[low])])
            cameras.append(float(plane.offset[i]))
    if not rows:
        raise SystemExit(f"--data {args.data}: no sample with an end-effector track, depth and intrinsics")
    cams = torch.tensor(cameras)
    print(f"{len(cameras)} samples; camera height over the table {cams.min():.3f}-{cams.max():.3f} m")
    print("task    n    start (m)        lowest (m)       last (m)         camera z at lowest (m)")
    for task, values in sorted(rows.items()):
        t = torch.tensor(values)
        cells = "  ".join(f"{m:.3f} +- {s:.4f}" for m, s in zip(t.mean(0), t.std(0), strict=True))
        print(f"{task:6s} {len(values):4d}  {cells}")


if __name__ == "__main__":
    main()
