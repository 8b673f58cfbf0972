"""``tracegen forge``: turn videos and RGB-D episodes into a forged Parquet dataset (TraceForge)."""

from __future__ import annotations

import argparse
import sys

from tracegen.commands.common import add_config, add_device, add_out, add_set, require_out


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "sources",
        nargs="+",
        metavar="SOURCE",
        help="video file, image folder, RGB-D/sim episode folder, LeRobot root, released "
        "TraceForge episode, or a folder holding any of these",
    )
    add_out(
        parser,
        "dataset folder (created; an existing one needs --resume/--overwrite)",
        metavar="DIR",
        aliases=("--output",),
    )
    parser.add_argument(
        "--kind",
        default="auto",
        help="force the source kind: auto, video, images, rgbd, sim, lerobot, released",
    )
    parser.add_argument(
        "--source-name", help="dataset name recorded per sample (default: the source path's name)"
    )
    add_config(parser, "default", "forge preset (default, tiny, paper) or a YAML file")
    add_set(parser, "tracking.window_frames=32")
    parser.add_argument(
        "--depth-backend",
        choices=["auto", "sensor", "rgbd-odometry", "monocular", "none"],
        help="depth/pose backend (shortcut for depth_pose.backend)",
    )
    parser.add_argument("--tracker", choices=["lk", "cotracker3"], help="point tracker (tracking.backend)")
    parser.add_argument(
        "--depth-unit", help="depth PNG unit for folders that do not state it: mm, 0.1mm, m, ..."
    )
    add_device(parser, "the learned parts (CoTracker3, monocular depth)")
    parser.add_argument("--fps", type=float, help="frame rate for sources that do not state it")
    parser.add_argument("--embodiment", help="embodiment recorded per sample (human, fr3, ...)")
    parser.add_argument("--camera", help="LeRobot video key to read (default: the first)")
    parser.add_argument(
        "--vlm-url", help="OpenAI-compatible endpoint for instructions, e.g. http://localhost:8000/v1"
    )
    parser.add_argument("--vlm-model", help="model name served at --vlm-url")
    parser.add_argument("--workers", type=int, default=1, help="parallel worker processes (or Ray CPUs)")
    parser.add_argument("--engine", choices=["local", "ray"], default="local", help="local processes or Ray")
    parser.add_argument("--ray-address", help="Ray cluster address (default: start Ray locally)")
    parser.add_argument(
        "--resume",
        action="store_true",
        help="continue an existing dataset (same settings; damaged shards redone)",
    )
    parser.add_argument(
        "--overwrite", action="store_true", help="replace an existing, non-empty output folder"
    )
    parser.add_argument("--no-resume", action="store_true", help=argparse.SUPPRESS)  # the default now
    parser.add_argument(
        "--previews", type=int, default=0, metavar="N", help="write N trace-overlay PNGs to OUT/previews"
    )
    parser.add_argument(
        "--report", action="store_true", help="write OUT/report.html (counts, rejections, overlays)"
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    import math

    from tracegen import rundir
    from tracegen.errors import InputError
    from tracegen.forge.config import resolve_config
    from tracegen.forge.pipeline import run_forge
    from tracegen.forge.sources import discover

    output = require_out(args)
    overrides = list(args.overrides)
    if args.depth_backend:
        overrides.append(f"depth_pose.backend={args.depth_backend}")
    if args.tracker:
        overrides.append(f"tracking.backend={args.tracker}")
    if args.device != "cpu":
        from tracegen.devices import pick_device

        device = str(pick_device(args.device))  # a missing GPU fails before any output exists
        overrides += [f"tracking.device={device}", f"depth_pose.monocular.device={device}"]
    if args.vlm_url:
        overrides += ["instructions.backend=vlm", f"instructions.base_url={args.vlm_url}"]
    if args.vlm_model:
        overrides.append(f"instructions.model={args.vlm_model}")
    config = resolve_config(args.config, overrides)
    if args.source_name and len(args.sources) > 1:
        raise InputError("--source-name: give one SOURCE when naming it")
    if args.workers < 1:
        raise InputError(f"--workers: expected >= 1, got {args.workers}")
    if args.no_resume and args.resume:
        raise InputError("--resume and --no-resume: pass one of them")
    if args.depth_unit is not None:
        from tracegen.units import depth_unit_m

        depth_unit_m(args.depth_unit, "--depth-unit")
    if args.fps is not None and not (math.isfinite(args.fps) and args.fps > 0):
        raise InputError(f"--fps: expected a positive number, got {args.fps}")
    if args.previews < 0:
        raise InputError(f"--previews: expected >= 0, got {args.previews}")
    options = {
        "depth_unit": args.depth_unit,
        "fps": args.fps,
        "embodiment": args.embodiment,
        "camera": args.camera,
        "depth_range_m": tuple(config.depth_pose.depth_range_m),
    }
    refs = []
    for source in args.sources:
        refs.extend(discover(source, kind=args.kind, source=args.source_name, options=options))
    if not refs:
        raise InputError(f"{', '.join(args.sources)}: no episode found to forge")
    rundir.prepare_output(output, args.resume, args.overwrite, inputs=args.sources)
    workers = rundir.cap_workers(args.workers, len(refs)) if args.engine == "local" else args.workers
    summary = run_forge(
        refs,
        output,
        config,
        workers=workers,
        engine=args.engine,
        ray_address=args.ray_address,
        resume=True,  # prepare_output has applied --resume / --overwrite
        progress=not args.quiet and sys.stderr.isatty(),
    )
    for line in summary.lines():
        print(line)
    if args.previews > 0 and summary.samples + summary.episodes_resumed > 0:
        from pathlib import Path

        from tracegen.forge.preview import write_previews

        paths = write_previews(output, Path(output) / "previews", args.previews)
        print(f"previews: {len(paths)} PNG(s) in {Path(output) / 'previews'}")
    if args.report:
        from pathlib import Path

        from tracegen.viz.report import write_report

        if (Path(output) / "dataset.json").is_file():
            print(f"report: {write_report(output, Path(output) / 'report.html', summary)}")
    return 0 if summary.samples or summary.episodes_resumed or not summary.failed else 1
