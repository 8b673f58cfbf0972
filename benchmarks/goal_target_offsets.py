"""Where do the goal net's candidate targets end, relative to the task's own target in the image?

For simulated demo episodes (an episodes folder with ``sim/`` ground truth and ``robot.npz``, and the
dataset forged from it), per task: the distance (px at 256) from the projection of the task's target (block:
the purple region's centre; ball: the box's centre; brush: the dustpan's centre) to (1) the mean end of the
"lead" (the moving grid points that travel at least ``fusion.lead_fraction`` of the farthest's 2D distance,
``TraceGen.lead_points``) and (2) the end-effector's own end (its logged TCP at the trace's last valid step),
with the mean and spread of (2)'s offset vector: an offset that barely varies is one a convolution learns.

    .venv/bin/python benchmarks/goal_target_offsets.py --root DEMO_DIR
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

REFERENCE_PX = 256.0


def target_world(task: str, layout: dict) -> np.ndarray:
    """The task's target point on the table (world, metres)."""
    if task == "block":
        return np.array([*layout["regions"][0]["center"], 0.0])
    if task == "ball":
        return np.array([*layout["box_center"], 0.0])
    if task == "brush":
        return np.array([*layout["pan_center"], 0.0])
    raise SystemExit(f"goal_target_offsets: no target known for task {task!r}")


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--root", type=Path, required=True, help="a demo folder (episodes/ and dataset/)")
    parser.add_argument("--image-size", type=int, default=128)
    args = parser.parse_args()

    from tracegen.model import TraceGen, load_config
    from tracegen.trace import TraceSpec
    from tracegen.train.config import DataConfig
    from tracegen.train.datasets import collate, open_datasets

    model = TraceGen(load_config("tiny", []))
    data = DataConfig(paths=(str(args.root / "dataset"),), val_fraction=0.0, image_size=args.image_size)
    ds = open_datasets(data, TraceSpec()).train
    batch = collate([ds[i] for i in range(len(ds))])
    lead = model.lead_points(batch)
    ends, _ = model.trace_ends(batch)
    ee, has_ee = model.end_effector_places(batch)
    rows: dict[str, list[tuple[float, np.ndarray | None]]] = {}
    for i, episode_id in enumerate(batch["episode_id"]):
        name = episode_id.split(".")[-1]
        folder = args.root / "episodes" / name
        task = json.loads((folder / "meta.json").read_text())["task"]
        layout = json.loads((folder / "sim" / "scene.json").read_text())["layout"]
        cams = np.load(folder / "cameras.npz")
        q = int(batch["sample_id"][i].split("/")[-1])
        K, T_world_cam = cams["K"][q], cams["T_world_cam"][q]
        cam = np.linalg.inv(T_world_cam) @ np.append(target_world(task, layout), 1.0)
        w, h = batch["image_wh"][i].tolist()
        target = (K @ (cam[:3] / cam[2]))[:2] / np.array([w, h])  # image fractions
        if not bool(lead[i].any()):
            continue
        lead_end = ends[i][lead[i]].mean(0).numpy()
        offset = None
        if ee is not None and bool(has_ee[i]):
            offset = (ee[i, 0, :2].numpy() - target) * REFERENCE_PX
        rows.setdefault(task, []).append((float(np.linalg.norm(lead_end - target)) * REFERENCE_PX, offset))
    for task, items in sorted(rows.items()):
        lead_d = np.array([d for d, _ in items])
        line = (
            f"{task:<6} {len(items)} samples: lead end {np.median(lead_d):.1f} px from the target "
            f"(p20 {np.percentile(lead_d, 20):.1f}, p80 {np.percentile(lead_d, 80):.1f})"
        )
        offsets = np.array([o for _, o in items if o is not None])
        if len(offsets):
            line += (
                f"; end-effector end - target: mean "
                f"({offsets[:, 0].mean():.1f}, {offsets[:, 1].mean():.1f}) px, "
                f"std ({offsets[:, 0].std():.1f}, {offsets[:, 1].std():.1f})"
            )
        print(line, flush=True)


if __name__ == "__main__":
    main()
