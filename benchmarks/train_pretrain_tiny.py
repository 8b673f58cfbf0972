"""Pretrain ``tiny`` on a simulated corpus, warm up on 5 demos, compare with scratch + warm-up (issue 7).

The corpus is procedural (``tracegen.train.synthetic``): table scenes with two blocks and a target marker; the
instruction names the block to push onto the marker. Pretraining uses the "variant 0" look; the warm-up
demonstrations and the held-out evaluation episodes use "variant 1" (other colours, other marker shape, other
background), a new domain. Rows: zero-motion baseline, pretrained without warm-up, scratch + warm-up,
pretrained + warm-up; ADE/FDE on absolute traces over held-out episodes.

    .venv/bin/python benchmarks/train_pretrain_tiny.py --episodes 3000 --steps 3000   # about an hour here
    .venv/bin/python benchmarks/train_pretrain_tiny.py --episodes 600 --steps 300     # quick look
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

from tracegen.trace import TraceSpec
from tracegen.train.config import ValConfig, load_train_config
from tracegen.train.synthetic import SyntheticConfig, make_dataset
from tracegen.train.trainer import evaluate_checkpoint, train
from tracegen.train.warmup import warmup_config

COLUMNS = ("ade_px", "fde_px", "ade_px_moving", "fde_px_moving", "ade_cm", "fde_cm")


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--out", type=Path, default=Path("/tmp/tracegen_pretrain_tiny"))
    parser.add_argument("--episodes", type=int, default=600)
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--demos", type=int, default=5)
    parser.add_argument("--warmup-steps", type=int, default=100)
    parser.add_argument("--eval-episodes", type=int, default=30)
    parser.add_argument("--image-size", type=int, default=64)
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    args = parser.parse_args()
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)

    spec = TraceSpec()
    look0 = SyntheticConfig(
        image_size=args.image_size, block_size=args.image_size // 5, queries_per_episode=3
    )
    look1 = dataclasses.replace(look0, variant=1)
    out = args.out
    t0 = time.time()
    corpus = out / "corpus"
    if not (corpus / "dataset.json").is_file():
        make_dataset(corpus, args.episodes, spec, look0, seed=0)
    demos = out / "demos"
    if not (demos / "dataset.json").is_file():
        make_dataset(demos, args.demos, spec, look1, seed=1, prefix="demo")
    heldout = out / "heldout"
    if not (heldout / "dataset.json").is_file():
        make_dataset(heldout, args.eval_episodes, spec, look1, seed=2, prefix="test")
    print(f"data ready in {time.time() - t0:.0f} s")

    val = ValConfig(every=max(args.steps // 4, 1), max_batches=6, batch_size=16, steps=10)
    cfg = load_train_config(
        "tiny",
        [
            f"data.paths=[{corpus}]",
            "data.val_fraction=0.02",
            f"steps={args.steps}",
            f"batch_size={args.batch_size}",
            f"save_every={max(args.steps // 2, 1)}",
            "log_every=25",
            f"feature_cache={out / 'cache'}",
        ],
    )
    cfg = dataclasses.replace(cfg, val=val)
    t1 = time.time()
    pre = train(cfg, out / "pretrain", resume=(out / "pretrain" / "checkpoints").is_dir())
    pretrain_s = time.time() - t1
    pretrained = pre.best_dir or pre.final_dir
    print(
        f"pretrained {pre.step} steps in {pretrain_s / 60:.1f} min ({pre.samples_per_s or 0:.1f} samples/s)"
    )

    results: dict[str, dict[str, float]] = {}
    eval_cfg = dataclasses.replace(cfg, val=dataclasses.replace(val, max_batches=0))
    results["pretrained, no warm-up"] = evaluate_checkpoint(pretrained, (str(heldout),), eval_cfg)
    warm_overrides = (
        f"steps={args.warmup_steps}",
        "val.every=0",
        "val.max_batches=0",
        "val.batch_size=16",
        f"data.val_paths=[{heldout}]",
        f"batch_size={args.batch_size}",
        "log_every=25",
        f"feature_cache={out / 'cache'}",
    )
    timings = {"pretrain_min": pretrain_s / 60}
    for name, source in (("scratch + warm-up", "scratch"), ("pretrained + warm-up", str(pretrained))):
        wcfg = warmup_config(source, (str(demos),), model="tiny", overrides=warm_overrides)
        t2 = time.time()
        run = train(wcfg, out / name.replace(" ", "").replace("+", "_").replace(",", ""))
        timings[f"{name} min"] = (time.time() - t2) / 60
        results[name] = run.last_val
    zero = results["pretrained, no warm-up"]
    baseline = {c: zero[f"zero_motion_{c}"] for c in COLUMNS if f"zero_motion_{c}" in zero}
    rows = {"zero motion": baseline, **results}
    print(
        f"\nheld-out: {args.eval_episodes} episodes of the new look; pretrain {args.episodes} episodes x "
        f"{look0.queries_per_episode}, {pre.step} steps x {args.batch_size}; warm-up {args.demos} demos, "
        f"{args.warmup_steps} steps"
    )
    print("| model | " + " | ".join(COLUMNS) + " |")
    print("|---|" + "---|" * len(COLUMNS))
    for name, m in rows.items():
        print(f"| {name} | " + " | ".join(f"{m[c]:.2f}" if c in m else "-" for c in COLUMNS) + " |")
    (out / "results.json").write_text(
        json.dumps({"rows": rows, "timings": timings, "args": vars(args)}, indent=2, default=str)
    )


if __name__ == "__main__":
    main()
