"""Speed of the shared trace operations on this machine (median of repeats).

Run: .venv/bin/python benchmarks/trace_ops.py [--repeats 20]
Prints milliseconds per call for speed retargeting (400 tracks x 128 source steps), projection of a whole
track set into the reference camera, and trace save/load.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from tracegen import geometry
from tracegen.trace import Trace, TraceMeta, speed_retarget


def median_ms(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append((time.perf_counter() - start) * 1e3)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=20)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    n, steps = 400, 128
    world = rng.uniform([-0.5, -0.5, 0.8], [0.5, 0.5, 1.5], (n, 1, 3)) + np.cumsum(
        rng.normal(scale=0.003, size=(n, steps, 3)), axis=1
    )
    K = geometry.intrinsics_from_fov(256, 256, 1.0)
    T_world_cam = np.eye(4)
    uvz = geometry.world_to_reference_uvz(world, T_world_cam, K)
    fractions = uvz / np.array([256, 256, 1.0])
    meta = TraceMeta(image_size=(256, 256), K=K)
    trace = Trace.from_pixels(uvz[:, :33, :2], uvz[:, :33, 2], meta)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "t.npz"
        rows = {
            "world -> reference (u, v, z), 400 x 128": median_ms(
                lambda: geometry.world_to_reference_uvz(world, T_world_cam, K), args.repeats
            ),
            "speed_retarget, 400 x 128 -> 33": median_ms(lambda: speed_retarget(fractions, 33), args.repeats),
            "Trace.save (.npz, compressed)": median_ms(lambda: trace.save(path), args.repeats),
            "Trace.load": median_ms(lambda: Trace.load(path), args.repeats),
        }
    width = max(map(len, rows))
    print(f"{'operation':<{width}}  median ms")
    for name, ms in rows.items():
        print(f"{name:<{width}}  {ms:9.3f}")


if __name__ == "__main__":
    main()
