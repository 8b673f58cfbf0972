"""``tracegen predict``: checkpoint + RGB (+ depth + K) + instruction -> trace files and pictures."""

from __future__ import annotations

import argparse

from tracegen.commands.common import add_device, add_out

SAMPLER_NAMES = ("euler", "heun", "midpoint", "dpm2m", "ab2")
"""The names of ``tracegen.model.samplers.SAMPLERS`` (kept here so that ``--help`` needs no torch)."""


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--checkpoint", required=True, help="checkpoint folder (config.json + model.safetensors)"
    )
    parser.add_argument("--rgb", required=True, help="query image (PNG/JPG)")
    parser.add_argument("--instruction", required=True, help="what to do, in words")
    parser.add_argument("--depth", help="depth map (16-bit PNG or .npy) of the same size as the image")
    parser.add_argument("--depth-unit", help="unit of the depth values: m, mm, 0.1mm, cm or metres per unit")
    parser.add_argument(
        "--K", dest="intrinsics", help="intrinsics JSON ({'K': 3x3} or fx/fy/cx/cy); needed with depth"
    )
    parser.add_argument("--samples", type=int, default=4, help="traces to sample (default 4)")
    parser.add_argument("--steps", type=int, help="sampler steps (default: the checkpoint's)")
    parser.add_argument("--sampler", choices=SAMPLER_NAMES, help="ODE solver (default: the checkpoint's)")
    parser.add_argument("--guidance", type=float, help="classifier-free guidance scale (1 = off)")
    parser.add_argument("--seed", type=int, default=0)
    add_device(parser, "the model")
    add_out(parser, "output folder", metavar="DIR")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing, non-empty --out")


def run(args: argparse.Namespace) -> int:
    from tracegen import rundir
    from tracegen.control.predict import check_sampling, load_observation, predict_traces, write_prediction
    from tracegen.devices import pick_device

    check_sampling(args.samples, args.steps, args.guidance, args.seed)
    device = pick_device(args.device)  # a missing GPU fails before any output exists
    inputs = [p for p in (args.rgb, args.depth, args.intrinsics, args.checkpoint) if p]
    # written to a temporary folder, then moved in: --overwrite replaces files only once all are ready
    rundir.prepare_output(args.out, overwrite=args.overwrite, inputs=inputs, clear=False, can_resume=False)
    observation = load_observation(args.rgb, args.instruction, args.depth, args.depth_unit, args.intrinsics)
    from tracegen.model import TraceGen

    model = TraceGen.from_pretrained(args.checkpoint, device=device)
    traces = predict_traces(
        model, observation, args.samples, args.steps, args.sampler, args.guidance, args.seed
    )
    summary = write_prediction(args.out, observation, traces, {"checkpoint": str(args.checkpoint)})
    print(
        f"{summary['samples']} sample(s), {summary['moving_points']} moving points; disagreement: endpoint "
        f"{summary['endpoint_spread_px']:.1f} px"
        + (f" / {summary['endpoint_spread_cm']:.1f} cm" if "endpoint_spread_cm" in summary else "")
        + f", mean {summary['mean_spread_px']:.1f} px"
    )
    print(
        f"wrote {args.out}/trace.npz (medoid sample), samples/, overlay.png, overlay_samples.png, trace3d.png"
    )
    return 0
