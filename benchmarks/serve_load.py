"""Load test of ``tracegen serve`` on loopback: N concurrent clients, requests/s, latency, errors, and the
gain of dynamic batching over the same load with batching off.

The model is the ``tiny`` preset with random weights (speed does not depend on them), saved to a temporary
folder and served by two ``tracegen serve`` processes on loopback, one with batching on (``--max-batch``)
and one with it off (max batch 1), both up for the whole run. The clients are threads of this process (they
never share the servers' interpreter); each client count runs against "off", then "on", back to back.
Each client sends ``--requests`` requests one after another (RGB-D, ``--size`` px, ``--steps`` sampler
steps, its own seed per request); a run stops sending after ``--time-limit`` seconds. p50/p99 are over all
requests of the run (with few requests p99 is close to the maximum). Errors must be 0; the script exits 1
otherwise.

    nice -n 19 .venv/bin/python benchmarks/serve_load.py                  # 1, 4, 16 clients
    nice -n 19 .venv/bin/python benchmarks/serve_load.py --clients 1,8 --requests 4
"""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import torch

from tracegen.client import TraceGenClient
from tracegen.model import TraceGen, load_config

STARTUP_S = 120.0


@dataclass
class RunResult:
    clients: int
    batching: bool
    latencies_s: list[float]
    errors: int
    wall_s: float
    batch_sizes: list[int]
    model_s_per_obs: list[float]

    @property
    def rps(self) -> float:
        return len(self.latencies_s) / self.wall_s if self.wall_s > 0 else 0.0

    def percentile_ms(self, q: float) -> float:
        return 1000 * float(np.percentile(self.latencies_s, q)) if self.latencies_s else float("nan")


def observation(size: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    rgb = rng.integers(0, 256, (size, size, 3), dtype=np.uint8)
    depth = rng.uniform(0.6, 1.2, (size, size)).astype(np.float32)
    K = np.array([[size, 0, size / 2], [0, size, size / 2], [0, 0, 1.0]])
    return rgb, depth, K


@contextlib.contextmanager
def serve_process(checkpoint: str, args: argparse.Namespace, batching: bool) -> Iterator[str]:
    """A ``tracegen serve`` process on a free loopback port; yields its URL, stops it with SIGINT."""
    max_batch = args.max_batch if batching else 1
    wait_ms = args.max_wait_ms if batching else 0
    cmd = [sys.executable, "-m", "tracegen", "serve", "--checkpoint", checkpoint, "--port", "0"]
    cmd += ["--threads", str(args.threads), "--max-batch", str(max_batch), "--max-wait-ms", str(wait_ms)]
    env = {**os.environ, "OMP_NUM_THREADS": str(args.threads)}
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True, env=env)
    try:
        url, end = None, time.monotonic() + STARTUP_S
        while url is None and time.monotonic() < end and proc.poll() is None:
            match = re.search(r"(http://127\.0\.0\.1:\d+)/v1", proc.stderr.readline())
            url = match.group(1) if match else None
        if url is None:
            raise RuntimeError(f"tracegen serve did not start: {' '.join(cmd)}")
        threading.Thread(target=proc.stderr.read, daemon=True).start()  # keep its pipe drained
        client = TraceGenClient(url, retries=10, backoff_s=0.2)
        rgb, depth, K = observation(args.size, 0)
        client.predict(rgb, "warm up", depth=depth, K=K, steps=args.steps, sampler=args.sampler)
        yield url
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(60)


def run_load(url: str, args: argparse.Namespace, clients: int, batching: bool) -> RunResult:
    """``clients`` threads, each with its own client, sending ``args.requests`` requests in a row."""
    latencies: list[float] = []
    batch_sizes: list[int] = []
    model_s: list[float] = []
    errors: list[str] = []
    lock = threading.Lock()
    barrier = threading.Barrier(clients + 1)
    deadline = [0.0]

    def client_loop(index: int) -> None:
        client = TraceGenClient(url, retries=0)
        rgb, depth, K = observation(args.size, index)
        barrier.wait()
        for r in range(args.requests):
            if time.monotonic() > deadline[0]:
                return
            t0 = time.perf_counter()
            try:
                answer = client.predict_samples(
                    rgb,
                    "put the block on the plate",
                    depth=depth,
                    K=K,
                    samples=args.samples,
                    steps=args.steps,
                    sampler=args.sampler,
                    seed=1000 * index + r,
                )
            except Exception as err:  # counted; the table reports it
                with lock:
                    errors.append(f"{type(err).__name__}: {err}")
                continue
            with lock:
                latencies.append(time.perf_counter() - t0)
                batch_sizes.append(int(answer.timing["batch_size"]))
                model_s.append(answer.timing["inference_s"] / answer.timing["batch_size"])

    threads = [threading.Thread(target=client_loop, args=(i,)) for i in range(clients)]
    for t in threads:
        t.start()
    deadline[0] = time.monotonic() + args.time_limit
    barrier.wait()
    start = time.perf_counter()
    for t in threads:
        t.join()
    wall = time.perf_counter() - start
    if errors:
        print(f"first error ({clients} clients, batching {batching}): {errors[0]}")
    return RunResult(clients, batching, latencies, len(errors), wall, batch_sizes, model_s)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--clients", default="1,4,16", help="comma-separated concurrent client counts")
    p.add_argument("--requests", type=int, default=8, help="requests per client")
    p.add_argument("--size", type=int, default=128, help="image side in pixels")
    p.add_argument("--steps", type=int, default=4, help="sampler steps per request")
    p.add_argument("--sampler", default="euler", choices=("euler", "heun"))
    p.add_argument("--samples", type=int, default=1, help="traces per request")
    p.add_argument("--max-batch", type=int, default=8)
    p.add_argument("--max-wait-ms", type=float, default=5.0)
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    p.add_argument("--time-limit", type=float, default=60.0, help="seconds per run before clients stop")
    args = p.parse_args()
    torch.manual_seed(0)
    tmp = tempfile.TemporaryDirectory()
    TraceGen(load_config("tiny")).save_pretrained(tmp.name)
    counts = [int(c) for c in args.clients.split(",") if c.strip()]
    print(
        f"tiny preset (random weights), {args.size}x{args.size} RGB-D, {args.steps} {args.sampler} steps, "
        f"{args.samples} sample(s), {args.requests} requests per client, torch threads {args.threads}, "
        f"batching: max {args.max_batch}, wait {args.max_wait_ms:g} ms"
    )
    print()
    print(
        "| clients | batching | requests | errors | req/s | p50 ms | p99 ms | mean batch | model ms/obs "
        "| batching gain |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    results: dict[tuple[int, bool], RunResult] = {}
    # Both servers up at once (the idle one only waits), runs interleaved so that load drift on a shared
    # machine hits both sides of each comparison alike.
    with serve_process(tmp.name, args, False) as url_off, serve_process(tmp.name, args, True) as url_on:
        for n in counts:
            for batching, url in ((False, url_off), (True, url_on)):
                results[n, batching] = run_load(url, args, n, batching)
    tmp.cleanup()
    total_errors = 0
    for n in counts:
        off, on = results[n, False], results[n, True]
        for r in (off, on):
            total_errors += r.errors
            gain = f"**{on.rps / off.rps:.2f}x**" if r is on and off.rps > 0 else ""
            mode = "on" if r.batching else "off"
            print(
                f"| {n} | {mode} | {len(r.latencies_s)} | {r.errors} | {r.rps:.2f} | "
                f"{r.percentile_ms(50):.0f} | {r.percentile_ms(99):.0f} | "
                f"{np.mean(r.batch_sizes) if r.batch_sizes else 0:.2f} | "
                f"{1000 * np.mean(r.model_s_per_obs) if r.model_s_per_obs else 0:.0f} | {gain} |",
                flush=True,
            )
    return 1 if total_errors else 0


if __name__ == "__main__":
    raise SystemExit(main())
