"""Training data that streams: forged Parquet row groups read one at a time, split over ranks x workers.

For corpora that do not fit in memory (``docs/scale.md``). :func:`index_stream` reads, once, the
card and the cheap columns of every row group (``sample_id``, ``source``, the trace shape, ``uvz``,
``valid``) to apply the paper's filtering (counted in a :class:`FilterReport` like the in-memory
reader), keeping per row group only the offsets of its usable rows. Shards may live on any pyarrow
filesystem: a local path, ``file:///...``, ``s3://bucket/prefix`` (S3-compatible stores through
``AWS_ENDPOINT_URL``), ``gs://...``, ``hdfs://...``.

Each epoch (:func:`plan_epoch`) is one sequence of *segments* (a row group's usable rows of one
``source``): without weights every segment exactly once, in an order shuffled by (seed, epoch); with
mixing weights (per path, per ``source`` column, as :func:`~tracegen.train.sources.mixture_probabilities`)
each (path, source) group gets its share of the epoch's draws, its segments cycled or cut to reach it.
The sequence is cut into ``world_size x num_workers`` contiguous spans of equal length (+-1): data-loader
worker w of rank r reads span ``r * num_workers + w``, so every draw of the epoch is read by exactly one
worker of one rank. A worker holds one decoded row group and a shuffle buffer of ``shuffle_buffer``
rows (copied out of their row group), so memory is flat in the dataset's size.
"""

from __future__ import annotations

import math
from collections import Counter, defaultdict
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch.utils.data import IterableDataset, get_worker_info

from tracegen.dataset_format import CARD_NAME, COLUMNS, parse_card
from tracegen.errors import InputError
from tracegen.trace import TraceSpec
from tracegen.train.config import DataConfig
from tracegen.train.datasets import TraceDataset, draw_seed, open_val_paths, prepare_sample
from tracegen.train.sources import FilterReport, decode_forged_row, filter_reason, prefix_valid_count

_INDEX_COLUMNS = ["source", "num_points", "num_steps", "uvz", "valid"]


@dataclass(frozen=True)
class StreamConfig:
    """How the streaming reader reads.

    shuffle_buffer: rows each loader worker holds to shuffle within its span (1: the span's order).
    shuffle: shuffle segment order per epoch (False: the card's order, as validation wants).
    seed: with the epoch, fixes the segment order, the shuffle buffer and each draw's augmentation seed.
    """

    shuffle_buffer: int = 256
    shuffle: bool = True
    seed: int = 0


@dataclass(frozen=True)
class Segment:
    """The usable rows of one ``source`` in one row group: ``rows`` (M,) int32 offsets in the row group."""

    path_index: int
    shard: int
    row_group: int
    source: str
    rows: np.ndarray


@dataclass
class StreamIndex:
    """What :func:`index_stream` found: shard locations per path, the segments and the filter report."""

    uris: tuple[str, ...]
    shards: list[list[tuple[Any, str]]]  # per path: (pyarrow filesystem, path) of each shard
    segments: list[Segment]
    report: FilterReport = field(default_factory=FilterReport)

    @property
    def num_rows(self) -> int:
        return int(sum(len(s.rows) for s in self.segments))


def resolve_uri(uri: str) -> tuple[Any, str]:
    """(pyarrow filesystem, path inside it) of a local path or a filesystem URI."""
    import os

    import pyarrow.fs as pafs

    if "://" not in uri:
        return pafs.LocalFileSystem(), os.path.abspath(uri)
    try:
        fs, path = pafs.FileSystem.from_uri(uri)
    except (ValueError, OSError) as err:
        raise InputError(f"{uri}: cannot open this filesystem URI ({str(err).splitlines()[0]})") from None
    return fs, path.rstrip("/")


def _read_card(fs: Any, root: str, uri: str) -> dict[str, Any]:
    where = f"{uri.rstrip('/')}/{CARD_NAME}"
    try:
        with fs.open_input_stream(f"{root}/{CARD_NAME}") as stream:
            text = stream.read().decode("utf-8")
    except FileNotFoundError:
        raise InputError(f"{uri}: not a forged dataset (no {CARD_NAME})") from None
    except (OSError, UnicodeDecodeError) as err:
        raise InputError(f"{where}: cannot read dataset card ({str(err).splitlines()[0]})") from None
    return parse_card(text, where)


def _open_parquet(fs: Any, path: str, where: str) -> Any:
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        return pq.ParquetFile(fs.open_input_file(path))
    except (pa.ArrowException, OSError) as err:
        raise InputError(f"{where}: corrupt or unreadable shard ({str(err).splitlines()[0]})") from None


def _usable_rows(table: Any, spec: TraceSpec, config: DataConfig, report: FilterReport) -> dict[str, list]:
    """Offsets of the usable rows of one row group's index columns, by ``source``."""
    s = spec.num_steps
    uvz_col, valid_col = table.column("uvz").combine_chunks(), table.column("valid").combine_chunks()
    uvz_values = uvz_col.flatten().to_numpy(zero_copy_only=False)
    valid_values = valid_col.flatten().to_numpy(zero_copy_only=False)
    uvz_off = uvz_col.offsets.to_numpy() - uvz_col.offsets[0].as_py()
    valid_off = valid_col.offsets.to_numpy() - valid_col.offsets[0].as_py()
    n_points = table.column("num_points").to_numpy()
    n_steps = table.column("num_steps").to_numpy()
    names = table.column("source").to_pylist()
    kept: dict[str, list] = defaultdict(list)
    for i in range(table.num_rows):
        report.rows += 1
        n, t = int(n_points[i]), int(n_steps[i])
        if n != spec.num_points or t < s or uvz_off[i + 1] - uvz_off[i] != n * t * 3:
            report.reject("wrong_trace_shape")
            continue
        uvz = uvz_values[uvz_off[i] : uvz_off[i + 1]].reshape(n, t, 3)[:, :s]
        num_valid = prefix_valid_count(valid_values[valid_off[i] : valid_off[i + 1]], s)
        reason = filter_reason(uvz, num_valid, config.filter)
        if reason is not None:
            report.reject(reason)
            continue
        report.kept += 1
        report.kept_by_source[names[i]] += 1
        kept[names[i]].append(i)
    return kept


def index_stream(uris: tuple[str, ...], spec: TraceSpec, config: DataConfig) -> StreamIndex:
    """Index forged datasets at ``uris`` (paths or URIs) for streaming; one row group in memory at a time."""
    import pyarrow as pa

    if not uris:
        raise InputError("data.paths: no dataset given (pass --data DIR)")
    index = StreamIndex(tuple(uris), [], [])
    for p, uri in enumerate(uris):
        fs, root = resolve_uri(uri)
        card = _read_card(fs, root, uri)
        card_spec = card.get("trace_spec") or {}
        if "grid_size" in card_spec and int(card_spec["grid_size"]) != spec.grid_size:
            raise InputError(
                f"{uri}: dataset grid_size {card_spec['grid_size']} != the model's {spec.grid_size}"
            )
        files = [str(s["file"]) for s in card.get("shards") or []]
        if not files:
            raise InputError(f"{uri}: dataset has no shards")
        index.shards.append([(fs, f"{root}/{f}") for f in files])
        for k, name in enumerate(files):
            where = f"{uri.rstrip('/')}/{name}"
            pf = _open_parquet(fs, f"{root}/{name}", where)
            missing = sorted(set(COLUMNS) - set(pf.schema_arrow.names))
            if missing:
                raise InputError(f"{where}: missing column(s) {missing}")
            for g in range(pf.num_row_groups):
                try:
                    table = pf.read_row_group(g, columns=_INDEX_COLUMNS)
                except (pa.ArrowException, OSError) as err:
                    raise InputError(
                        f"{where}: row group {g} unreadable ({str(err).splitlines()[0]})"
                    ) from None
                for source, rows in sorted(_usable_rows(table, spec, config, index.report).items()):
                    index.segments.append(Segment(p, k, g, source, np.asarray(rows, np.int32)))
    if not index.segments:
        raise InputError(f"no usable training samples in {', '.join(uris)}: {index.report.summary()}")
    return index


def group_shares(index: StreamIndex, config: DataConfig) -> dict[tuple[int, str], float] | None:
    """Each (path, source) group's share of an epoch's draws under the mixing weights (None: no weights)."""
    if not config.weights and not config.source_weights:
        return None
    sizes: Counter = Counter()
    for seg in index.segments:
        sizes[(seg.path_index, seg.source)] += len(seg.rows)
    path_weights = list(config.weights) or [1.0] * len(index.uris)
    per_path: defaultdict = defaultdict(float)
    for p, source in sizes:
        per_path[p] += config.source_weights.get(source, 1.0)
    shares = {
        (p, source): path_weights[p] * config.source_weights.get(source, 1.0) / per_path[p]
        for p, source in sizes
        if per_path[p] > 0
    }
    total = sum(shares.values())
    if not math.isfinite(total) or total <= 0:
        raise InputError("data weights: every usable sample has weight 0")
    return {k: v / total for k, v in shares.items()}


def plan_epoch(
    index: StreamIndex, shares: dict[tuple[int, str], float] | None, epoch: int, stream: StreamConfig
) -> list[tuple[int, np.ndarray]]:
    """The epoch's draws as (segment number, row offsets) pieces, in order; the same on every process."""
    rng = np.random.default_rng(draw_seed("stream-epoch", stream.seed, epoch) % 2**63)
    n_segments = len(index.segments)
    order = rng.permutation(n_segments) if stream.shuffle else np.arange(n_segments)
    if shares is None:
        return [(int(i), index.segments[i].rows) for i in order]
    total = index.num_rows
    by_group: defaultdict = defaultdict(list)
    for i in order:
        seg = index.segments[i]
        by_group[(seg.path_index, seg.source)].append(int(i))
    pieces: list[tuple[int, np.ndarray]] = []
    for group, members in sorted(by_group.items()):
        want = round(shares.get(group, 0.0) * total)
        while want > 0:
            for i in members:
                rows = index.segments[i].rows[:want]
                pieces.append((i, rows))
                want -= len(rows)
                if want <= 0:
                    break
    if stream.shuffle:
        pieces = [pieces[j] for j in rng.permutation(len(pieces))]
    return pieces


def span(total: int, slot: int, slots: int) -> tuple[int, int]:
    """[start, end) of slot ``slot`` of ``slots`` contiguous, equal (+-1) spans of ``total`` draws."""
    return total * slot // slots, total * (slot + 1) // slots


class StreamingForgedDataset(IterableDataset):
    """Forged datasets streamed by row group; items as :class:`~tracegen.train.datasets.TraceDataset`'s.

    Give ``rank`` / ``world_size`` of the process group; the data-loader workers split each rank's share
    further (module docstring). ``set_epoch(e)`` before iterating each epoch. Draw ``j`` of an epoch carries
    the seed ``draw_seed("stream", seed, epoch, j)`` for its instruction and augmentation, so an item is the
    same whatever the number of ranks and workers.
    """

    def __init__(
        self,
        index: StreamIndex,
        spec: TraceSpec,
        config: DataConfig,
        stream: StreamConfig | None = None,
        train: bool = True,
        rank: int = 0,
        world_size: int = 1,
    ) -> None:
        if not 0 <= rank < world_size:
            raise InputError(f"streaming reader: rank {rank} outside world size {world_size}")
        self.index = index
        self.spec = spec
        self.config = config
        self.stream = stream or StreamConfig()
        self.train = train
        self.rank = rank
        self.world_size = world_size
        self.shares = group_shares(index, config)
        self.epoch = 0
        self.disable_image_augment = False

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def epoch_length(self) -> int:
        """Draws in one epoch over all ranks (the usable rows, or their weighted re-draw)."""
        return sum(len(rows) for _, rows in plan_epoch(self.index, self.shares, self.epoch, self.stream))

    def rank_length(self, num_workers: int = 0) -> int:
        """Draws this rank reads in one epoch with ``num_workers`` loader workers (0 counts as 1)."""
        workers = max(1, num_workers)
        total = self.epoch_length()
        return sum(
            end - start
            for start, end in (
                span(total, self.rank * workers + w, self.world_size * workers) for w in range(workers)
            )
        )

    def batches_per_rank(self, batch_size: int, num_workers: int = 0) -> int:
        """Full batches every rank can make in one epoch (loader workers batch on their own, dropping
        their partial last batch): the step count all ranks of a DDP run agree on."""
        workers = max(1, num_workers)
        total = self.epoch_length()
        slots = self.world_size * workers
        per_rank = []
        for r in range(self.world_size):
            per_rank.append(
                sum(
                    int(np.diff(span(total, r * workers + w, slots))[0]) // batch_size for w in range(workers)
                )
            )
        return min(per_rank)

    def _slot(self) -> tuple[int, int]:
        info = get_worker_info()
        workers, worker = (1, 0) if info is None else (info.num_workers, info.id)
        return self.rank * workers + worker, self.world_size * workers

    def _draws(self, pieces: list[tuple[int, np.ndarray]], start: int, end: int) -> Iterator[tuple[int, Any]]:
        """(epoch position, one-row Arrow table) of draws [start, end), one row group read at a time."""
        position = 0
        for seg_number, rows in pieces:
            lo, hi = position, position + len(rows)
            position = hi
            if hi <= start or lo >= end:
                continue
            seg = self.index.segments[seg_number]
            fs, path = self.index.shards[seg.path_index][seg.shard]
            where = f"{self.index.uris[seg.path_index].rstrip('/')} shard {seg.shard}"
            table = _open_parquet(fs, path, where).read_row_group(seg.row_group)
            first, last = max(start, lo) - lo, min(end, hi) - lo
            for j in range(first, last):
                yield lo + j, table.take([int(rows[j])])  # a copy: the row group is freed after this loop
            del table

    def __iter__(self) -> Iterator[dict[str, Any]]:
        slot, slots = self._slot()
        pieces = plan_epoch(self.index, self.shares, self.epoch, self.stream)
        start, end = span(sum(len(r) for _, r in pieces), slot, slots)
        rng = np.random.default_rng(draw_seed("stream-buffer", self.stream.seed, self.epoch, slot) % 2**63)
        buffer: list[tuple[int, Any]] = []
        size = max(1, self.stream.shuffle_buffer if self.stream.shuffle else 1)
        for draw in self._draws(pieces, start, end):
            buffer.append(draw)
            if len(buffer) >= size:
                yield self._item(*buffer.pop(int(rng.integers(len(buffer)))))
        while buffer:
            yield self._item(*buffer.pop(int(rng.integers(len(buffer)))))

    def _item(self, position: int, row: Any) -> dict[str, Any]:
        sample_id = row.column("sample_id")[0].as_py()
        raw = decode_forged_row(
            row,
            self.spec,
            f"{sample_id} (streamed)",
            sample_id,
            row.column("episode_id")[0].as_py(),
            row.column("source")[0].as_py(),
        )
        seed = draw_seed("stream", self.stream.seed, self.epoch, position) if self.train else None
        item = prepare_sample(raw, self.config, self.train, seed, self.disable_image_augment)
        item["draw"] = torch.tensor(position)
        return item


class FirstDraws:
    """The first ``size`` items of one unaugmented epoch of ``dataset``, as a sequence read forward.

    What the normalisation fit, the baselines and the feature-cache probe read (they index in increasing
    order); one item is held at a time, and indexing backwards starts a new pass.
    """

    def __init__(self, dataset: StreamingForgedDataset, size: int) -> None:
        self.dataset = dataset
        self.size = min(size, dataset.index.num_rows)
        self._items: Iterator[dict[str, Any]] | None = None
        self._next = 0

    def __len__(self) -> int:
        return self.size

    def __getitem__(self, i: int) -> dict[str, Any]:
        if not 0 <= i < self.size:
            raise IndexError(i)
        if self._items is None or i < self._next:
            self._items, self._next = iter(self.dataset), 0
        while True:
            item = next(self._items)
            self._next += 1
            if self._next > i:
                return item


@dataclass
class StreamBundle:
    """What :func:`open_streaming` returns: the streamed training set and the in-memory validation set."""

    train: StreamingForgedDataset
    val: TraceDataset | None
    report: FilterReport
    val_report: FilterReport | None

    def first_draws(self, size: int) -> FirstDraws:
        """Up to ``size`` training samples (one fixed unaugmented epoch, the same on every rank)."""
        reader = StreamingForgedDataset(
            self.train.index,
            self.train.spec,
            self.train.config,
            self.train.stream,
            train=False,
        )
        return FirstDraws(reader, size)

    def summary(self) -> str:
        text = f"train (streamed): {self.train.index.num_rows} samples in {len(self.train.index.segments)} "
        text += f"row-group segments ({self.report.summary()})"
        if self.val is not None:
            text += f"; val: {len(self.val)} samples from {len(self.val.episodes)} episodes"
        return text


def open_streaming(
    config: DataConfig, spec: TraceSpec, seed: int = 0, rank: int = 0, world_size: int = 1
) -> StreamBundle:
    """Index ``config.paths`` for streaming (this rank's share) and read ``config.val_paths`` in memory."""
    index = index_stream(config.paths, spec, config)
    stream = StreamConfig(shuffle_buffer=config.shuffle_buffer, shuffle=True, seed=seed)
    train = StreamingForgedDataset(index, spec, config, stream, train=True, rank=rank, world_size=world_size)
    val, val_report = open_val_paths(config, spec)
    return StreamBundle(train, val, index.report, val_report)
