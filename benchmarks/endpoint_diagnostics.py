"""Does the end-point head find where the trace ends? Its errors on training and held-out layouts.

For a checkpoint (``--checkpoint``): per dataset, the median / mean 2D error (px at 256) of the head's
expected end and of its most likely cell, for the lead points (``TraceGen.lead_points``: the moving points
that travel at least ``fusion.lead_fraction`` of the farthest, the gripper) and for every moving point, with
the maps' entropy (nats; uniform is ln(grid²)). With ``--head-only STEPS`` a fresh ``tiny`` model is instead
trained on the head's own loss alone (lead target, weight 1) and evaluated every ``--every`` steps: can the
head localise the lead's end at all, and does that carry over to unseen layouts?

    .venv/bin/python benchmarks/endpoint_diagnostics.py --checkpoint RUN/final --data DATA/train DATA/heldout
    .venv/bin/python benchmarks/endpoint_diagnostics.py --head-only 400 --data DATA/train DATA/heldout
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

REFERENCE_PX = 256.0


def head_errors(model, batch) -> dict[str, float]:
    """Head errors on one batch (module docstring); px at 256."""
    import torch

    from tracegen.model.keypoints import cell_centres

    with torch.no_grad():
        located = model.locate(batch)
        ends, moving = model.trace_ends(batch)
        lead = model.lead_points(batch)
    probs = located.endpoints.logits.softmax(-1)
    entropy = -(probs * probs.clamp_min(1e-12).log()).sum(-1)
    centres = cell_centres(model.config.fusion.keypoint_grid)
    expected = (located.endpoints.positions - ends).norm(dim=-1) * REFERENCE_PX
    argmax = (centres[probs.argmax(-1)] - ends).norm(dim=-1) * REFERENCE_PX
    out = {}
    for name, points in (("lead", lead), ("moving", moving)):
        out[f"{name}_points"] = int(points.sum())
        out[f"{name}_expected_median_px"] = float(expected[points].median())
        out[f"{name}_expected_mean_px"] = float(expected[points].mean())
        out[f"{name}_argmax_median_px"] = float(argmax[points].median())
        out[f"{name}_entropy_nats"] = float(entropy[points].mean())
    out["uniform_entropy_nats"] = math.log(probs.shape[-1])
    return out


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--data", type=Path, nargs="+", required=True, help="forged datasets (train first)")
    parser.add_argument("--checkpoint", type=Path, help="a trained model with an end-point head")
    parser.add_argument(
        "--head-only", type=int, default=0, help="train a fresh head alone for this many steps"
    )
    parser.add_argument("--every", type=int, default=100)
    parser.add_argument("--samples", type=int, default=24, help="samples per dataset evaluated")
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--image-size", type=int, default=128)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--set", dest="overrides", action="append", default=[], help="model key=value")
    args = parser.parse_args()
    if (args.checkpoint is None) == (args.head_only == 0):
        raise SystemExit("endpoint_diagnostics: give exactly one of --checkpoint and --head-only")
    import torch

    torch.set_num_threads(args.threads)
    from tracegen.model import TraceGen
    from tracegen.model.config import load_config
    from tracegen.trace import TraceSpec
    from tracegen.train.config import DataConfig
    from tracegen.train.datasets import collate, open_datasets

    sets = {}
    for path in args.data:
        data = DataConfig(paths=(str(path),), val_fraction=0.0, image_size=args.image_size)
        sets[path.name] = open_datasets(data, TraceSpec()).train
    batches = {name: collate([ds[i] for i in range(min(args.samples, len(ds)))]) for name, ds in sets.items()}

    def report(model, label: str) -> None:
        model.eval()
        for name, batch in batches.items():
            e = head_errors(model, batch)
            print(
                f"{label} {name}: lead ({e['lead_points']} points) expected "
                f"{e['lead_expected_median_px']:.1f} / {e['lead_expected_mean_px']:.1f} px (median / mean), "
                f"argmax {e['lead_argmax_median_px']:.1f}, "
                f"entropy {e['lead_entropy_nats']:.2f} of {e['uniform_entropy_nats']:.2f} nats; moving "
                f"expected {e['moving_expected_median_px']:.1f} / {e['moving_expected_mean_px']:.1f} px",
                flush=True,
            )

    if args.checkpoint is not None:
        report(TraceGen.from_pretrained(args.checkpoint), "checkpoint")
        return
    overrides = ["fusion.endpoint_target=lead", "fusion.endpoint_supervision=1.0", *args.overrides]
    torch.manual_seed(0)
    model = TraceGen(load_config("tiny", overrides))
    train_set = sets[args.data[0].name]
    params = model.trainable_parameters()
    optim = torch.optim.AdamW(params, lr=args.lr, weight_decay=0.05)
    generator = torch.Generator().manual_seed(0)
    started = time.perf_counter()
    torch.set_flush_denormal(True)  # the softmax maps underflow; subnormals make CPU steps ~4x slower
    try:
        for step in range(1, args.head_only + 1):
            model.train()
            idx = torch.randint(len(train_set), (args.batch_size,), generator=generator).tolist()
            batch = collate([train_set[i] for i in idx])
            with model._autocast():  # `locate` runs without gradients; the head needs them here
                located = model._conditions(batch)[3]
            loss = model.endpoint_loss(batch, located.endpoints)
            optim.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(params, 1.0)
            optim.step()
            if step % args.every == 0 or step == args.head_only:
                print(
                    f"step {step} loss {loss.item():.3f} ({time.perf_counter() - started:.0f} s)", flush=True
                )
                report(model, f"step {step}")
    finally:
        torch.set_flush_denormal(False)


if __name__ == "__main__":
    main()
