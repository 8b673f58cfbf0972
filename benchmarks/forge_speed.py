"""TraceForge throughput: frames per second per stage and end to end, one core vs 2 workers (local, Ray).

Input: synthetic 256x256 RGB-D episodes (hand-held camera, textured wall and moving card; rendered once
into a temporary folder), forged with the default config (20x20 grid, 48-frame windows, a query frame
every 5 frames) and each depth/pose backend.

    nice -n 10 .venv/bin/python benchmarks/forge_speed.py --episodes 4 --frames 48
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=4)
    parser.add_argument("--frames", type=int, default=48)
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--backends", default="sensor,rgbd-odometry,none")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()

    import cv2
    import torch

    cv2.setNumThreads(1)
    torch.set_num_threads(1)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from tracegen.errors import BackendUnavailableError
    from tracegen.forge.config import default_config
    from tracegen.forge.pipeline import STAGES, run_forge, with_overrides
    from tracegen.forge.sources import discover
    from tracegen.forge.synthetic import make_scene, write_rgbd_episode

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
    print("| backend | engine | workers | end-to-end frames/s | windows/s | wall s | speed-up | efficiency |")
    print("|---|---|---|---|---|---|---|---|")
    stage_rows = []
    for backend in args.backends.split(","):
        config = with_overrides(default_config(), depth_pose={"backend": backend})
        base_wall = None
        for engine, workers in (("local", 1), ("local", args.workers), ("ray", args.workers)):
            out = tmp / f"out_{backend}_{engine}_{workers}"
            start = time.perf_counter()
            try:
                summary = run_forge(refs, out, config, workers=workers, engine=engine)
            except BackendUnavailableError as err:
                print(f"| {backend} | {engine} | {workers} | unavailable: {str(err)[:60]}... | | | | |")
                continue
            wall = time.perf_counter() - start
            base_wall = base_wall or wall
            speedup = base_wall / wall
            print(
                f"| {backend} | {engine} | {workers} | {total_frames / wall:.1f} | "
                f"{summary.windows / wall:.2f} | "
                f"{wall:.1f} | {speedup:.2f}x | {speedup / workers:.0%} |"
            )
            if engine == "local" and workers == 1:
                stage_rows.append((backend, summary))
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
