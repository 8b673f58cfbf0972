"""The streaming reader: every sample exactly once per epoch over 2 ranks (gloo) x 2 loader workers, the same
items and filtering as the in-memory reader, mixing weights kept, filesystem URIs, errors by name."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import torch
from standin import SPEC
from torch.utils.data import DataLoader

from tracegen.errors import InputError
from tracegen.train.config import DataConfig
from tracegen.train.datasets import open_datasets
from tracegen.train.streaming import StreamConfig, StreamingForgedDataset, index_stream
from tracegen.train.synthetic import SyntheticConfig, make_episode, write_forged

EPISODES = 30
ROWS_PER_SHARD = 7  # shards of 7 rows in row groups of up to 64: 9 shards, uneven spans


def _rows(n_episodes: int, prefix: str, variant: int = 0, seed: int = 0) -> list[dict]:
    rng = np.random.default_rng(seed)
    cfg = SyntheticConfig(image_size=32, block_size=10, queries_per_episode=2, variant=variant)
    return [r for e in range(n_episodes) for r in make_episode(cfg, SPEC, rng, f"{prefix}{e:03d}")]


@pytest.fixture(scope="module")
def sharded(tmp_path_factory) -> Path:
    """60 rows in 9 shards, three of them unusable (too few valid steps)."""
    rows = _rows(EPISODES, "s")
    for r in rows[:3]:
        r["valid"] = [True, True] + [False] * (SPEC.num_steps - 2)
    return write_forged(tmp_path_factory.mktemp("stream") / "ds", rows, SPEC, rows_per_shard=ROWS_PER_SHARD)


def _data(*paths, **kw) -> DataConfig:
    return DataConfig(paths=tuple(str(p) for p in paths), image_size=32, val_fraction=0.0, **kw)


def _dataset(paths, rank=0, world=1, **kw) -> StreamingForgedDataset:
    config = _data(*paths, **kw)
    return StreamingForgedDataset(
        index_stream(config.paths, SPEC, config), SPEC, config, rank=rank, world_size=world
    )


SCRIPT = """
import json, sys
sys.path.insert(0, {tests!r})
import torch, torch.distributed as dist
from standin import SPEC
from torch.utils.data import DataLoader
from tracegen.train.config import DataConfig
from tracegen.train.distributed import init_from_env, shutdown
from tracegen.train.streaming import StreamConfig, StreamingForgedDataset, index_stream

torch.set_num_threads(1)
ctx = init_from_env("cpu")
config = DataConfig(paths=({data!r},), image_size=32, val_fraction=0.0)
dataset = StreamingForgedDataset(index_stream(config.paths, SPEC, config), SPEC, config,
                                 StreamConfig(shuffle_buffer=4), rank=ctx.rank, world_size=ctx.world_size)
epochs = []
for epoch in range(2):
    dataset.set_epoch(epoch)
    loader = DataLoader(dataset, batch_size=None, num_workers=2)
    epochs.append([(item["sample_id"], int(item["draw"])) for item in loader])
gathered = [None] * ctx.world_size
dist.all_gather_object(gathered, {{"rank": ctx.rank, "epochs": epochs, "length": dataset.rank_length(2)}})
if ctx.rank == 0:
    with open({out!r}, "w") as f:
        json.dump(gathered, f)
shutdown()
"""


def test_two_ranks_by_two_workers_read_every_sample_exactly_once_per_epoch(sharded: Path, tmp_path: Path):
    out = tmp_path / "seen.json"
    script = tmp_path / "stream_ddp.py"
    script.write_text(SCRIPT.format(tests=str(Path(__file__).parent), data=str(sharded), out=str(out)))
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--standalone",
        "--nproc_per_node",
        "2",
        str(script),
    ]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]
    ranks = json.loads(out.read_text())
    usable = {r["sample_id"] for r in _rows(EPISODES, "s")[3:]}
    orders = []
    for epoch in range(2):
        seen = [sid for rank in ranks for sid, _ in rank["epochs"][epoch]]
        draws = sorted(d for rank in ranks for _, d in rank["epochs"][epoch])
        assert Counter(seen) == Counter(usable), f"epoch {epoch}: a sample missing or read twice"
        assert draws == list(range(len(usable)))  # every draw position by exactly one worker of one rank
        assert sorted(len(rank["epochs"][epoch]) for rank in ranks) == [
            28,
            29,
        ]  # 57 draws in 4 spans of 14-15
        assert all(len(rank["epochs"][epoch]) == rank["length"] for rank in ranks)
        orders.append(seen)
    assert orders[0] != orders[1]  # a new order each epoch


def test_streamed_items_equal_the_in_memory_readers(sharded: Path):
    in_memory = open_datasets(_data(sharded), SPEC).train
    by_id = {in_memory.refs[i].sample_id: i for i in range(len(in_memory))}
    config = _data(sharded)
    stream = StreamingForgedDataset(
        index_stream(config.paths, SPEC, config), SPEC, config, StreamConfig(shuffle=False), train=False
    )
    items = list(stream)
    assert [it["sample_id"] for it in items] == [r.sample_id for r in in_memory.refs]  # the card's order
    for item in items[:5]:
        want = in_memory[by_id[item["sample_id"]]]
        for key, value in want.items():
            if isinstance(value, torch.Tensor):
                assert torch.equal(item[key], value), key
            else:
                assert item[key] == value, key


def test_filtering_is_counted_as_the_in_memory_reader_counts_it(sharded: Path):
    config = _data(sharded)
    report = index_stream(config.paths, SPEC, config).report
    assert report.to_json() == open_datasets(config, SPEC).report.to_json()
    assert report.rejected == {"too_few_valid_steps": 3}


def test_mixing_weights_give_each_path_its_share_of_the_epoch(sharded: Path, tmp_path: Path):
    other = write_forged(tmp_path / "other", _rows(6, "o", variant=1, seed=1), SPEC, rows_per_shard=5)
    dataset = _dataset([sharded, other], weights=(1.0, 3.0))
    ids = [it["sample_id"] for it in dataset]
    total = 57 + 12
    by_path = Counter("other" if sid.startswith("o") else "sharded" for sid in ids)
    assert len(ids) == total
    assert by_path == {"sharded": round(total / 4), "other": round(3 * total / 4)}  # 12 rows drawn 52 times
    unweighted = Counter(it["sample_id"][0] for it in _dataset([sharded, other]))
    assert unweighted == {"s": 57, "o": 12}


def test_a_file_uri_reads_the_same_rows_and_bad_locations_are_named(sharded: Path, tmp_path: Path):
    by_path = _dataset([sharded]).index
    by_uri = _dataset([f"file://{sharded.resolve()}"]).index
    assert by_uri.num_rows == by_path.num_rows == 57
    with pytest.raises(InputError, match=r"nowhere: not a forged dataset \(no dataset.json\)"):
        _dataset([tmp_path / "nowhere"])
    with pytest.raises(InputError, match=r"^nope://x: cannot open this filesystem URI"):
        _dataset(["nope://x"])


def test_loader_workers_and_batches_agree_on_the_step_count(sharded: Path):
    dataset = _dataset([sharded], rank=1, world=2)
    loader = DataLoader(dataset, batch_size=4, num_workers=2, drop_last=True, collate_fn=_collate)
    batches = list(loader)
    assert len(batches) == dataset.batches_per_rank(4, 2) == 6  # 57 rows, 4 spans of 14-15: 3 batches each
    assert all(len(b) == 4 for b in batches)


def _collate(items):
    return [it["sample_id"] for it in items]
