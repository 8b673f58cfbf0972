"""TraceForge throughput: frames per second per stage and end to end, one core vs 2 workers (local, Ray).

Input: synthetic 256x256 RGB-D episodes (hand-held camera, textured wall and moving card; rendered once
into a temporary folder), forged with the default config (20x20 grid, 48-frame windows, a query frame
every 5 frames) and each depth/pose backend.

    nice -n 19 .venv/bin/python benchmarks/forge_speed.py --episodes 4 --frames 48

``--before`` adds, per backend, a row with the previous tracker and camera-motion handling
(``tracking.occlusion.enabled=false``, ``depth_pose.camera_motion.detect_still=false``,
``depth_pose.camera_motion.background_only=false``), run right after the new one; ``--single`` runs one
local worker only.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

BEFORE = (
    "tracking.occlusion.enabled=false",
    "depth_pose.camera_motion.detect_still=false",
    "depth_pose.camera_motion.background_only=false",
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=4)
    parser.add_argument("--frames", type=int, default=48)
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--backends", default="sensor,rgbd-odometry,none")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--before", action="store_true", help="also time the previous tracker (same run)")
    parser.add_argument("--single", action="store_true", help="one local worker only")
    parser.add_argument("--repeats", type=int, default=1, help="alternate new/before this many times")
    args = parser.parse_args()

    import cv2
    import torch

    cv2.setNumThreads(1)
    torch.set_num_threads(1)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from tracegen.errors import BackendUnavailableError
    from tracegen.forge.config import resolve_config, with_overrides
    from tracegen.forge.pipeline import run_forge
    from tracegen.forge.sources import discover
    from tracegen.forge.synthetic import make_scene, write_rgbd_episode
    from tracegen.forge.timing import STAGES

    tmp = Path(tempfile.mkdtemp(prefix="forge_speed_"))
    for i in range(args.episodes):
        scene = make_scene(num_frames=args.frames, size=(args.size, args.size), camera="handheld", seed=i)
        write_rgbd_episode(scene, tmp / "src" / f"ep{i}", extra_meta={"camera": "handheld"})
    refs = discover(tmp / "src")
    total_frames = args.episodes * args.frames
    print(
        f"{args.episodes} episodes x {args.frames} frames of {args.size}x{args.size} RGB-D, "
        f"default config (grid 20x20, window 48, query stride 5), CPU threads per worker = 1\n"
    )
    print(
        "| backend | tracker | engine | workers | end-to-end frames/s | windows/s | wall s | speed-up | "
        "efficiency |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    stage_rows = []
    runs = [("local", 1)] if args.single else [("local", 1), ("local", args.workers), ("ray", args.workers)]
    labels = [("new", ())] + ([("before", BEFORE)] if args.before else [])
    for backend, (label, extra), repeat in (
        (b, v, r) for b in args.backends.split(",") for r in range(args.repeats) for v in labels
    ):
        config = with_overrides(resolve_config("default", list(extra)), depth_pose={"backend": backend})
        base_wall = None
        for engine, workers in runs:
            out = tmp / f"out_{backend}_{label}_{repeat}_{engine}_{workers}"
            start = time.perf_counter()
            try:
                summary = run_forge(refs, out, config, workers=workers, engine=engine)
            except BackendUnavailableError as err:
                cells = f"| {backend} | {label} | {engine} | {workers} |"
                print(f"{cells} unavailable: {str(err)[:60]}... | | | | |")
                continue
            wall = time.perf_counter() - start
            base_wall = base_wall or wall
            speedup = base_wall / wall
            print(
                f"| {backend} | {label} | {engine} | {workers} | {total_frames / wall:.1f} | "
                f"{summary.windows / wall:.2f} | "
                f"{wall:.1f} | {speedup:.2f}x | {speedup / workers:.0%} |"
            )
            if engine == "local" and workers == 1:
                stage_rows.append((f"{backend} {label}", summary))
    print(
        "\nPer stage, one core (frames/s = source frames / seconds in that stage; windows overlap, so "
        "tracking and lifting see each frame about window/stride = 9.6 times):\n"
    )
    print("| backend | " + " | ".join(STAGES) + " |")
    print("|---|" + "---|" * len(STAGES))
    for backend, summary in stage_rows:
        cells = []
        for stage in STAGES:
            sec = summary.stage_seconds.get(stage, 0.0)
            cells.append(f"{total_frames / sec:.0f}" if sec > 1e-6 else "-")
        print(f"| {backend} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
