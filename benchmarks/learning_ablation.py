"""Which changes make TraceGen learn (issue 11): each change on and off, on unseen layouts.

Trains the ``tiny`` model once per variant on a forged training set (``--train``) and evaluates it on a
forged held-out set (``--heldout``, unseen layouts) beside the baselines fitted on the training set
(zero motion, mean trace, nearest-neighbour retrieval): moving-point ADE/FDE, static-point drift,
conditioning sensitivity (how much the prediction changes when the image changes), and, with
``--rollouts N``, closed-loop success on the simulated FR3 tasks (seeds ``--eval-seed``..), where the
held-out set should come from the same seeds.

Variants (``--variants``, comma separated): ``paper`` (fixed 0.05 scale, increments, velocity, joint
attention only) and ``full`` (every change of issue 11 on: the ``tiny`` preset), followed by any number of
``-X`` (change X off) and ``+Y`` (candidate change Y on), e.g. ``full-local``, ``full-clip20+shift5``.
X in ``norm`` (data-fitted scale, clip 20), ``local``, ``tokens``, ``disp``, ``weight``, ``sample`` (the
network predicts the clean trace, not the velocity), ``hold`` (padding after a window's end trained as "stay
there"), ``clip20`` (clip 5 instead of 20), ``regress`` (the generative schedule, shift 1, instead of
``tiny``'s shift 1000, which puts every time at t ~ 1: a deterministic regressor from image and instruction),
``ends`` (the end-point head: per query point a distribution over image cells of where it ends, supervised by
the traces at weight 0.05, its expected end in the point's local condition), ``goal`` (the goal net,
``model/goal.py``: heatmaps of where the lead ends and starts, read as offsets, and the lead prior that moves
the points it gates by the start-to-goal step), ``prior`` (the lead prior alone off: offsets only), ``ee``
(the end-effector head), ``height`` (its heights over the table plane, and the via place), ``via`` (the via
place alone), ``legs`` (heights on the path's schedules), ``pathloss`` (the track's chamfer loss),
``eeprior`` (the lead prior along the straight step instead of the end-effector's path), ``gate`` (the
motion gate).
Y in ``keypoints`` (16 spatial soft-argmax keypoints on the fused
tokens: condition tokens and offsets from every query point), ``pkeypoints`` (the same on a shallow conv of
the RGB-D pixels), ``shift5`` / ``shift10`` (training and sampling times shifted by 5 / 10 instead),
``goalkp`` (``pkeypoints`` with keypoints 0 / 1 supervised to where the moving points end / start),
``goalhm`` (``goalkp`` with the heatmap loss instead of the position loss, weight 0.05: at weight 1 its
gradient is ~25x the trace loss's and the global gradient clipping starves the decoder), ``goalhm2`` (the
same with only the two supervised keypoints), ``ends02`` (the end-point head's loss at weight 0.2 instead
of 0.05), ``endsfree`` (the head trained by the trace loss alone), ``lead`` (``goalhm2`` with keypoints 0 / 1
supervised to where the *lead* ends / starts: the moving points travelling at least 70 % of the farthest,
the end-effector and what it holds), ``deep`` (four-layer dilated pixel nets for keypoints and end points),
``endlead`` (the end-point head trained on the lead and the static points only), ``nokeypos`` (the head's cell
keys without the cell's position code: appearance only), ``follow`` (``lead`` + the
end-point head scoring "moves with the lead": query point + keypoint 0 - 1), ``noteacher`` (the decoder
reads the goal net's places in training too, not the training trace's own).

    .venv/bin/python benchmarks/learning_ablation.py --train DATA/train --heldout DATA/heldout \
        --steps 1500 --variants paper,full,full-norm,full-local,full-tokens,full-disp,full-weight

Make the data with ``tracegen sim generate`` + ``tracegen forge`` (see docs/training.md).
"""

from __future__ import annotations

import argparse
import json
import re
import time
from pathlib import Path

FULL = {
    "norm": ("flow.normalization=data", "trace.increment_clip=20.0"),
    "local": ("decoder.local_condition_dim=64",),
    "tokens": ("decoder.steps_per_frame=0", "decoder.patch_size=1"),
    "disp": ("flow.target=displacement",),
    "weight": ("flow.moving_weight=3.0",),
    "sample": ("flow.prediction=sample",),
    "hold": ("flow.hold_end=true",),
    "regress": ("flow.time_shift=1000.0",),
    "ends": ("fusion.endpoints=true",),
    "goal": ("fusion.goal=true", "fusion.goal_prior=true"),
}
OFF = {
    "norm": ("flow.normalization=fixed", "trace.increment_clip=1.0"),
    "local": ("decoder.local_condition_dim=0",),
    "tokens": ("decoder.steps_per_frame=8", "decoder.patch_size=2"),
    "disp": ("flow.target=increments",),
    "weight": ("flow.moving_weight=1.0",),
    "sample": ("flow.prediction=velocity",),
    "hold": ("flow.hold_end=false",),
    "clip20": ("trace.increment_clip=5.0",),
    "regress": ("flow.time_shift=1.0",),
    "ends": ("fusion.endpoints=false",),
    "goal": (
        "fusion.goal=false",
        "fusion.goal_prior=false",
        "fusion.ee_track=false",
        "fusion.ee_height=false",
        "fusion.ee_height_legs=false",
        "fusion.ee_via=false",
        "fusion.prior_path=step",
    ),
    "prior": ("fusion.goal_prior=false",),
    "ee": (
        "fusion.ee_track=false",
        "fusion.ee_height=false",
        "fusion.ee_height_legs=false",
        "fusion.ee_via=false",
        "fusion.prior_path=step",
    ),
    "height": ("fusion.ee_height=false", "fusion.ee_height_legs=false", "fusion.ee_via=false"),
    "legs": ("fusion.ee_height_legs=false",),
    "pathloss": ("fusion.ee_path_loss=0.0",),
    "eeprior": ("fusion.prior_path=step",),
    "via": ("fusion.ee_via=false",),
    "gate": ("fusion.motion_gate=false",),
}
EXTRA = {
    "keypoints": ("fusion.keypoints=16",),
    "shift5": ("flow.time_shift=5.0",),
    "shift10": ("flow.time_shift=10.0",),
    "goalkp": (
        "fusion.keypoints=16",
        "fusion.keypoint_source=pixels",
        "fusion.keypoint_supervision=1.0",
    ),
    "pkeypoints": ("fusion.keypoints=16", "fusion.keypoint_source=pixels"),
    "goalhm": (
        "fusion.keypoints=16",
        "fusion.keypoint_source=pixels",
        "fusion.keypoint_supervision=0.05",
        "fusion.keypoint_loss=heatmap",
    ),
    "ends02": ("fusion.endpoint_supervision=0.2",),
    "endsfree": ("fusion.endpoint_supervision=0.0",),
    "goalhm2": (
        "fusion.keypoints=2",
        "fusion.keypoint_source=pixels",
        "fusion.keypoint_supervision=0.05",
        "fusion.keypoint_loss=heatmap",
    ),
    "lead": (
        "fusion.keypoints=2",
        "fusion.keypoint_source=pixels",
        "fusion.keypoint_supervision=0.05",
        "fusion.keypoint_loss=heatmap",
        "fusion.keypoint_target=lead",
    ),
    "deep": ("fusion.keypoint_layers=4",),
    "endlead": ("fusion.endpoint_target=lead",),
    "nokeypos": ("fusion.endpoint_key_position=false",),
    "noteacher": ("fusion.goal_teacher=false",),
    "follow": (
        "fusion.keypoints=2",
        "fusion.keypoint_source=pixels",
        "fusion.keypoint_supervision=0.05",
        "fusion.keypoint_loss=heatmap",
        "fusion.keypoint_target=lead",
        "fusion.endpoint_follow=true",
    ),
}
"""Candidate changes on top of ``full`` (variant ``full+X``), not (yet) in the ``tiny`` preset."""
PAPER = tuple(o for name, group in OFF.items() if name != "clip20" for o in group)
"""Every change off: the ``tiny`` model as it was before issue 11."""
COLUMNS = ("ade_px_moving", "fde_px_moving", "fde_px_lead", "static_drift_px", "ade_px")


def variant_overrides(name: str) -> tuple[str, ...]:
    """Model overrides of a variant name (see the module docstring)."""
    full = tuple(o for group in FULL.values() for o in group)
    if name == "paper":
        return PAPER
    if not name.startswith("full"):
        raise SystemExit(f"--variants: unknown variant {name!r}")
    out = full
    for sign, change in re.findall(r"([+-])([a-z0-9]+)", name[4:]):
        table = OFF if sign == "-" else EXTRA
        if change not in table:
            raise SystemExit(f"--variants: {name!r}: unknown change {sign}{change}")
        out += table[change]
    if "".join(f"{a}{b}" for a, b in re.findall(r"([+-])([a-z0-9]+)", name[4:])) != name[4:]:
        raise SystemExit(f"--variants: unknown variant {name!r}")
    return out


def run_variant(args, name: str, baselines, heldout) -> dict:
    import torch

    from tracegen.bench.heldout import evaluate_heldout
    from tracegen.model import TraceGen
    from tracegen.train.config import load_train_config
    from tracegen.train.trainer import train

    run_dir = args.out / name
    final = run_dir / "final"
    started = time.perf_counter()
    if not (final / "model.safetensors").is_file():
        overrides = [
            f"data.paths=[{str(args.train)!r}]",
            "data.val_fraction=0.0",
            f"data.image_size={args.image_size}",
            f"steps={args.steps}",
            f"batch_size={args.batch_size}",
            f"optim.lr={args.lr}",
            f"schedule.warmup_steps={max(1, args.steps // 20)}",
            "val.every=0",
            "save_every=100000",
            "progress=false",
            "log_every=50",
            f"model_overrides={list(variant_overrides(name))}",
            *args.train_override,
        ]
        train(load_train_config("tiny", overrides), run_dir)
    train_s = time.perf_counter() - started
    model = TraceGen.from_pretrained(final)
    torch.manual_seed(0)
    metrics = evaluate_heldout(model, heldout, baselines, steps=10, solver="heun", seed=0)
    row = {"variant": name, "train_s": round(train_s, 1), "metrics": metrics}
    if args.rollouts:
        row["success"] = rollouts(args, model)
    (run_dir / "ablation.json").write_text(json.dumps(row, indent=1) + "\n")
    return row


def rollouts(args, model) -> dict:
    from tracegen.control.policy import ModelPredictor, PolicyConfig, TracePolicy
    from tracegen.sim.config import sim_config
    from tracegen.sim.eval import evaluate

    sim_cfg = sim_config("default", [f"render.width={args.render}", f"render.height={args.render}"])
    out = {}
    for task in args.tasks.split(","):

        def factory() -> TracePolicy:
            return TracePolicy(ModelPredictor(model, 4, 10, "heun", seed=0), PolicyConfig(), name="tracegen")

        ev = evaluate(task, factory, args.rollouts, args.eval_seed, sim_cfg, progress=False)
        out[task] = [int(sum(ev.successes)), len(ev.successes)]
    return out


def table(rows: list[dict]) -> str:
    head = (
        "| variant | moving ADE px | moving FDE px | lead FDE px | static drift px | ADE px | sensitivity px"
        " | success |"
    )
    lines = [head, "|---|---|---|---|---|---|---|---|"]
    baselines = rows[0]["metrics"] if rows else {}
    for name in ("zero_motion", "mean_trace", "nearest"):
        if name in baselines:
            m = baselines[name]
            lines.append(
                f"| *{name}* | " + " | ".join(f"{m.get(c, float('nan')):.2f}" for c in COLUMNS) + " | | |"
            )
    for r in rows:
        m = r["metrics"]["tracegen"]
        succ = ", ".join(f"{t} {s}/{n}" for t, (s, n) in r.get("success", {}).items())
        lines.append(
            f"| {r['variant']} | "
            + " | ".join(f"{m.get(c, float('nan')):.2f}" for c in COLUMNS)
            + f" | {m.get('sensitivity_px', float('nan')):.2f} | {succ} |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--train", type=Path, required=True)
    parser.add_argument("--heldout", type=Path, required=True)
    parser.add_argument("--out", type=Path, default=Path("/tmp/tracegen_learning_ablation"))
    parser.add_argument("--variants", default="paper,full")
    parser.add_argument("--steps", type=int, default=1500)
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--image-size", type=int, default=128)
    parser.add_argument("--rollouts", type=int, default=0, help="closed-loop episodes per task (0: none)")
    parser.add_argument("--tasks", default="block,ball,brush")
    parser.add_argument("--eval-seed", type=int, default=100_000)
    parser.add_argument("--render", type=int, default=128)
    parser.add_argument("--threads", type=int, default=0)
    parser.add_argument("--train-override", action="append", default=[], help="extra training key=value")
    args = parser.parse_args()
    import torch

    if args.threads:
        torch.set_num_threads(args.threads)
    from tracegen.bench.baselines import TrainingSetBaselines
    from tracegen.trace import TraceSpec
    from tracegen.train.config import DataConfig
    from tracegen.train.datasets import open_datasets

    spec = TraceSpec()
    data = DataConfig(paths=(str(args.train),), val_fraction=0.0, image_size=args.image_size)
    train_set = open_datasets(data, spec).train
    held = DataConfig(paths=(str(args.heldout),), val_fraction=0.0, image_size=args.image_size)
    heldout = open_datasets(held, spec).train
    baselines = TrainingSetBaselines.fit(train_set)
    print(f"train {len(train_set)} samples, held-out {len(heldout)} samples", flush=True)
    rows = []
    for name in args.variants.split(","):
        rows.append(run_variant(args, name, baselines, heldout))
        print(table(rows), flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "table.md").write_text(table(rows) + "\n")


if __name__ == "__main__":
    main()
