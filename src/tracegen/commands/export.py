"""``tracegen export lerobot DATASET OUT``: a forged dataset as a LeRobot v3.0 dataset."""

from __future__ import annotations

import argparse

FORMATS = ("lerobot",)


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("format", choices=FORMATS, help="target format (lerobot: LeRobot v3.0)")
    parser.add_argument("dataset", help="forged dataset folder (dataset.json + shards/)")
    parser.add_argument("out", help="output folder (must not exist; written beside it, then renamed)")
    parser.add_argument("--fps", type=float, help="frames per second (default: from the samples' spacing)")
    parser.add_argument("--codec", help="video codec (default libx264; libsvtav1 for AV1)")
    parser.add_argument("--robot-type", help="info.json robot_type (default: the samples' embodiment)")


def run(args: argparse.Namespace) -> int:
    import dataclasses

    from tracegen.errors import InputError
    from tracegen.export import LeRobotExportConfig, export_lerobot

    config = LeRobotExportConfig()
    if args.fps is not None and args.fps < 1:
        raise InputError(f"--fps: expected >= 1, got {args.fps}")
    changes = {"fps": args.fps, "codec": args.codec, "robot_type": args.robot_type}
    config = dataclasses.replace(config, **{k: v for k, v in changes.items() if v is not None})
    summary = export_lerobot(args.dataset, args.out, config)
    print(summary.line())
    return 0
