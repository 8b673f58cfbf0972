"""How well, and how fast, can the goal net alone learn where the end-effector (or the lead) ends and starts?

Trains only ``TraceGen.goal_net`` (and the text head that feeds its FiLM) of a model preset with its own
heatmap loss (``TraceGen.goal_loss``) on a forged dataset, and reports the median 2D error (px at 256) of
its two places on the training samples and on held-out datasets every ``--every`` steps — against its own
target (``fusion.goal_source``) and, in brackets, against the end-effector's own end and start where the
samples carry its track — with the time per step. A cheap way to try goal-net changes
(``--set fusion.goal_channels=64``) before a full training run.

    .venv/bin/python benchmarks/goal_net_fit.py --train DEMO/dataset --heldout DEMO/dataset_val \
        --steps 600 --batch-size 16 [--set fusion.goal_channels=64]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

REFERENCE_PX = 256.0


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--train", type=Path, required=True)
    parser.add_argument("--heldout", type=Path, nargs="*", default=[])
    parser.add_argument("--preset", default="tiny")
    parser.add_argument("--init", default="", help="start from this checkpoint's goal net (else random)")
    parser.add_argument("--set", action="append", default=[], dest="overrides")
    parser.add_argument("--steps", type=int, default=600)
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--every", type=int, default=150)
    parser.add_argument("--image-size", type=int, default=128)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--hflip", action="store_true", help="add a mirrored copy of every training sample")
    args = parser.parse_args()
    import torch

    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    from tracegen.model import TraceGen, load_config
    from tracegen.trace import TraceSpec
    from tracegen.train.config import DataConfig
    from tracegen.train.datasets import collate, open_datasets

    if args.init:
        model = TraceGen.from_pretrained(args.init)
        config = model.config
    else:
        config = load_config(args.preset, args.overrides)
        model = TraceGen(config)
    if not config.fusion.goal:
        raise SystemExit("goal_net_fit: the model has no goal net (fusion.goal=false)")

    def load(path: Path) -> dict:
        data = DataConfig(paths=(str(path),), val_fraction=0.0, image_size=args.image_size)
        ds = open_datasets(data, TraceSpec()).train
        return collate([ds[i] for i in range(len(ds))])

    def pooled(batch: dict) -> torch.Tensor:
        with torch.no_grad():
            text, mask = model.text.backbone_tokens(list(batch["instruction"]), model.device)
        tokens = model.text.head(text.float())
        valid = mask.float()[..., None]
        return (tokens * valid).sum(1) / valid.sum(1).clamp_min(1.0)

    def subset(batch: dict, idx: torch.Tensor) -> dict:
        return {
            k: (v[idx] if isinstance(v, torch.Tensor) else [v[int(i)] for i in idx]) for k, v in batch.items()
        }

    def errors(batch: dict) -> list[float]:
        """Median goal and start errors against the configured target, then against the
        end-effector's own end and start (samples that carry its track; NaN without)."""
        model.eval()
        with torch.no_grad():
            places = model.goal_net(model._rgbd_pixels(batch), pooled(batch))
            truth, has = model.keypoint_places(batch, "lead")
        model.train()
        err = torch.linalg.vector_norm(places.positions[:, :2] - truth, dim=-1)[has] * REFERENCE_PX
        out = [float(err[:, 0].median()), float(err[:, 1].median())]
        has_ee = batch["has_ee"]
        if bool(has_ee.any()):
            last = batch["valid"].long().cumsum(1).argmax(1)
            ee = batch["ee_uvz"][torch.arange(len(last)), last, :2]
            ee = torch.stack([ee, batch["ee_uvz"][:, 0, :2]], dim=1)
            e = torch.linalg.vector_norm(places.positions[:, :2] - ee, dim=-1)[has_ee] * REFERENCE_PX
            out += [float(e[:, 0].median()), float(e[:, 1].median())]
        else:
            out += [float("nan")] * 2
        return out

    def mirrored(batch: dict) -> dict:
        """Every sample flipped left-right, its traces, track and intrinsics with it
        (:mod:`tracegen.train.augment`)."""
        from tracegen.train import augment

        out = dict(batch)
        out["image"], out["depth"] = batch["image"].flip(-1), batch["depth"].flip(-1)
        widths = [int(w) for w in batch["image_wh"][:, 0]]
        pairs = [
            augment.mirror_trace(u, v, w)
            for u, v, w in zip(batch["uvz"], batch["visible"], widths, strict=True)
        ]
        out["uvz"] = torch.stack([p[0] for p in pairs])
        out["visible"] = torch.stack([p[1] for p in pairs])
        out["ee_uvz"] = torch.stack(
            [augment.mirror_points(e, w) for e, w in zip(batch["ee_uvz"], widths, strict=True)]
        )
        out["K"] = torch.stack(
            [augment.mirror_intrinsics(k, w) for k, w in zip(batch["K"], widths, strict=True)]
        )
        out["instruction"] = [augment.swap_left_right(t) for t in batch["instruction"]]
        return out

    train = load(args.train)
    if args.hflip:
        flipped = mirrored(train)
        train = {
            k: torch.cat([v, flipped[k]]) if isinstance(v, torch.Tensor) else list(v) + list(flipped[k])
            for k, v in train.items()
        }
    heldout = {p.name: load(p) for p in args.heldout}
    n = len(train["instruction"])
    probe = subset(train, torch.arange(min(n, 100)))
    params = list(model.goal_net.parameters()) + list(model.text.norm.parameters())
    optim = torch.optim.AdamW(params, lr=args.lr, weight_decay=0.0)
    print(
        f"goal net {sum(p.numel() for p in model.goal_net.parameters()):,} parameters; {n} training samples; "
        f"overrides {args.overrides}",
        flush=True,
    )

    def report(step: int, loss: float, per_step: float) -> None:
        cells = [f"step {step:5d} loss {loss:.3f} ({1000 * per_step:.0f} ms/step)"]
        for name, batch_h in {"train": probe, **heldout}.items():
            g, s, eg, es = errors(batch_h)
            cells.append(f"{name} goal {g:5.1f} start {s:5.1f} (ee {eg:5.1f} / {es:5.1f})")
        print(" | ".join(cells), flush=True)

    def by_task(name: str, batch_h: dict) -> None:
        """Median goal error (px at 256) per task, the task read from the episode id (``<task>_<seed>``)."""
        tasks = [str(e).rsplit(".", 1)[-1].rsplit("_", 1)[0] for e in batch_h["episode_id"]]
        cells = []
        for task in sorted(set(tasks)):
            idx = torch.tensor([i for i, t in enumerate(tasks) if t == task])
            cells.append(f"{task} {errors(subset(batch_h, idx))[0]:5.1f}")
        print(f"  {name} goal per task: " + ", ".join(cells), flush=True)

    report(0, float("nan"), 0.0)
    gen = torch.Generator().manual_seed(args.seed)
    start = time.perf_counter()
    for step in range(1, args.steps + 1):
        idx = torch.randint(0, n, (args.batch_size,), generator=gen)
        batch = subset(train, idx)
        places = model.goal_net(model._rgbd_pixels(batch), pooled(batch))
        loss = model.goal_loss(batch, places)
        optim.zero_grad(set_to_none=True)
        loss.backward()
        optim.step()
        if step % args.every == 0 or step == args.steps:
            report(step, float(loss.detach()), (time.perf_counter() - start) / step)
    for name, batch_h in heldout.items():
        by_task(name, batch_h)


if __name__ == "__main__":
    main()
