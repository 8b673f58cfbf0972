"""Peak memory of the streaming training reader over a large synthetic forged dataset (issue 19).

Writes ``--rows`` synthetic rows (``tracegen.train.synthetic``: grid 8 x 8, horizon 8, 32-px RGB-D images;
shards of ``--rows-per-shard`` rows in row groups of ``--row-group`` rows), then streams one whole epoch
through :class:`tracegen.train.streaming.StreamingForgedDataset` with ``--workers`` data-loader workers,
batches of ``--batch-size`` (decode, resize, collate) and one optimiser step of a small linear model per
batch. The memory (PSS: resident pages, shared ones split between the processes that share them) of the
main process plus its loader workers is sampled every
``--every`` batches; a flat curve is the point. ``--in-memory`` also indexes the same data with the
in-memory reader (``open_datasets``) and reads ``--in-memory-batches`` batches of it, for comparison.

    nice -n 19 .venv/bin/python benchmarks/stream_memory.py --rows 100000 --work /tmp/stream100k
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import torch


def write_dataset(root: Path, rows: int, rows_per_shard: int, row_group: int, spec) -> Path:
    """A forged dataset of ``rows`` synthetic rows, written shard by shard (never all in memory)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from tracegen.config import to_dict
    from tracegen.dataset_format import FORMAT_NAME, SCHEMA_VERSION
    from tracegen.train.synthetic import SyntheticConfig, forged_schema, make_episode

    if (root / "dataset.json").is_file():
        return root
    cfg = SyntheticConfig(image_size=32, block_size=10, queries_per_episode=4)
    rng = np.random.default_rng(0)
    (root / "shards").mkdir(parents=True, exist_ok=True)
    shards, episode, written = [], 0, 0
    while written < rows:
        chunk: list[dict] = []
        while len(chunk) < min(rows_per_shard, rows - written):
            chunk.extend(make_episode(cfg, spec, rng, f"ep{episode:06d}"))
            episode += 1
        chunk = chunk[: rows - written]
        name = f"shards/part-{len(shards):05d}.parquet"
        pq.write_table(
            pa.Table.from_pylist(chunk, schema=forged_schema()), root / name, row_group_size=row_group
        )
        shards.append(
            {"file": name, "rows": len(chunk), "episodes": sorted({r["episode_id"] for r in chunk})}
        )
        written += len(chunk)
    card = {
        "format": FORMAT_NAME,
        "schema_version": SCHEMA_VERSION,
        "trace_spec": to_dict(spec),
        "sources": [{"name": "synthetic", "path": "", "kind": "sim"}],
        "counts": {"episodes": episode, "samples": written, "skipped": {}},
        "shards": shards,
        "created_by": "benchmarks/stream_memory.py",
        "forge_config": {},
    }
    (root / "dataset.json").write_text(json.dumps(card))
    return root


def rss_mb() -> float:
    """Proportional set size (MB) of this process and its children (the loader workers): pages shared
    between them (torch, the forked interpreter) count once, unlike a sum of RSS."""
    import psutil

    me = psutil.Process()
    total = 0
    for p in [me, *me.children(recursive=True)]:
        try:
            total += p.memory_full_info().pss
        except psutil.Error:
            pass
    return total / 2**20


def stream_epoch(data: Path, spec, workers: int, batch: int, every: int) -> dict:
    from torch.utils.data import DataLoader

    from tracegen.train.config import DataConfig
    from tracegen.train.datasets import collate
    from tracegen.train.streaming import StreamingForgedDataset, index_stream

    config = DataConfig(paths=(str(data),), image_size=32, val_fraction=0.0)
    start = time.perf_counter()
    index = index_stream(config.paths, spec, config)
    index_s = time.perf_counter() - start
    after_index = rss_mb()
    dataset = StreamingForgedDataset(index, spec, config)
    loader = DataLoader(dataset, batch_size=batch, num_workers=workers, collate_fn=collate, drop_last=True)
    model = torch.nn.Linear(4 * 32 * 32, spec.num_points * spec.num_steps * 3)
    optim = torch.optim.SGD(model.parameters(), lr=1e-3)
    samples, curve, peak = 0, [], 0.0
    start = time.perf_counter()
    for i, b in enumerate(loader):
        x = torch.cat([b["image"], b["depth"]], 1).flatten(1)
        loss = (model(x) - b["uvz"].flatten(1)).pow(2).mean()
        optim.zero_grad()
        loss.backward()
        optim.step()
        samples += len(b["sample_id"])
        if i % every == 0:
            now = rss_mb()
            peak = max(peak, now)
            curve.append((samples, round(now, 1)))
    wall = time.perf_counter() - start
    curve.append((samples, round(rss_mb(), 1)))
    del loader  # the workers exit: their peak RSS is in RUSAGE_CHILDREN
    import resource

    peak_main = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    peak_worker = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    return {
        "rows": index.num_rows,
        "samples": samples,
        "index_s": index_s,
        "pss_after_index_mb": after_index,
        "peak_pss_mb": max(peak, curve[-1][1]),
        "peak_rss_main_mb": peak_main,
        "peak_rss_largest_worker_mb": peak_worker,
        "curve": curve,
        "samples_per_s": samples / wall,
    }


def in_memory(data: Path, spec, workers: int, batch: int, batches: int) -> dict:
    from torch.utils.data import DataLoader

    from tracegen.train.config import DataConfig
    from tracegen.train.datasets import MixtureSampler, collate, open_datasets

    config = DataConfig(paths=(str(data),), image_size=32, val_fraction=0.0)
    bundle = open_datasets(config, spec)
    after_index = rss_mb()
    sampler = MixtureSampler(len(bundle.train), seed=0)
    loader = DataLoader(
        bundle.train, batch_size=batch, sampler=sampler, num_workers=workers, collate_fn=collate
    )
    peak = after_index
    for i, _ in enumerate(loader):
        if i % 20 == 0:
            peak = max(peak, rss_mb())
        if i >= batches:
            break
    return {"pss_after_index_mb": after_index, "peak_pss_mb": max(peak, rss_mb()), "batches": batches}


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--rows", type=int, default=100_000)
    parser.add_argument("--rows-per-shard", type=int, default=2048)
    parser.add_argument("--row-group", type=int, default=256)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--every", type=int, default=100, help="batches between RSS samples")
    parser.add_argument("--in-memory", action="store_true")
    parser.add_argument("--in-memory-batches", type=int, default=200)
    parser.add_argument("--work", type=Path, default=None)
    args = parser.parse_args()
    from tracegen.trace import TraceSpec

    torch.set_num_threads(1)
    spec = TraceSpec(grid_size=8, horizon=8)
    work = args.work or Path(tempfile.mkdtemp(prefix="stream_memory_"))
    start = time.perf_counter()
    data = write_dataset(work / "data", args.rows, args.rows_per_shard, args.row_group, spec)
    print(f"dataset: {args.rows} rows in {time.perf_counter() - start:.0f} s at {data}")
    print(
        f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores; "
        f"memory before reading {rss_mb():.0f} MB"
    )
    result = stream_epoch(data, spec, args.workers, args.batch_size, args.every)
    print(json.dumps({k: v for k, v in result.items() if k != "curve"}, indent=1))
    print("PSS curve (samples read, MB):", result["curve"])
    if args.in_memory:
        print(
            "in-memory reader:",
            json.dumps(in_memory(data, spec, args.workers, args.batch_size, args.in_memory_batches)),
        )
    print(f"load average {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
