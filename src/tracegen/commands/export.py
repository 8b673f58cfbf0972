"""``tracegen export lerobot DATASET -o OUT``: a forged dataset as a LeRobot v3.0 dataset."""

from __future__ import annotations

import argparse

from tracegen.commands.common import add_out

FORMATS = ("lerobot",)


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("format", choices=FORMATS, help="target format (lerobot: LeRobot v3.0)")
    parser.add_argument("dataset", help="forged dataset folder (dataset.json + shards/)")
    add_out(parser, "output folder (must not exist; written beside it, then renamed)", required=False)
    parser.add_argument("legacy_out", nargs="?", metavar="OUT", help=argparse.SUPPRESS)  # deprecated
    parser.add_argument("--fps", type=float, help="frames per second (default: from the samples' spacing)")
    parser.add_argument("--codec", help="video codec (default libx264; libsvtav1 for AV1)")
    parser.add_argument("--robot-type", help="info.json robot_type (default: the samples' embodiment)")


def run(args: argparse.Namespace) -> int:
    import dataclasses
    import sys

    from tracegen.errors import InputError
    from tracegen.export import LeRobotExportConfig, export_lerobot

    if args.legacy_out is not None:
        if args.out is not None:
            raise InputError("OUT: give the output once, as -o/--out")
        print("tracegen export: a positional OUT is deprecated; use -o/--out", file=sys.stderr)
        args.out = args.legacy_out
    if args.out is None:
        raise InputError("-o/--out: required (the output folder)")
    config = LeRobotExportConfig()
    if args.fps is not None and args.fps < 1:
        raise InputError(f"--fps: expected >= 1, got {args.fps}")
    changes = {"fps": args.fps, "codec": args.codec, "robot_type": args.robot_type}
    config = dataclasses.replace(config, **{k: v for k, v in changes.items() if v is not None})
    summary = export_lerobot(args.dataset, args.out, config)
    print(summary.line())
    return 0
