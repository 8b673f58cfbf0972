"""Readers of training data on disk: forged Parquet datasets and the authors' released layout.

A *source* indexes its samples once (cheap columns only, with the paper's filtering counted by reason) and
then loads one sample at a time as a :class:`RawSample` (numpy, original resolution).

- :class:`ForgedSource`: ``docs/data-format.md`` §3 — ``dataset.json`` + ``shards/*.parquet``.
- :class:`AuthorsSource`: the authors' released TraceForge output, read by :mod:`tracegen.released`
  (the same reader ``tracegen forge`` uses; the layout is described there and in ``docs/design.md``).
"""

from __future__ import annotations

import collections
import io
import json
import math
from collections import Counter, OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tracegen import released
from tracegen.dataset_format import COLUMNS as FORGED_COLUMNS
from tracegen.dataset_format import DEPTH_PNG_UNIT_M, read_card
from tracegen.errors import InputError
from tracegen.trace import TraceSpec
from tracegen.train.config import FilterConfig

_INDEX_COLUMNS = ["sample_id", "episode_id", "source", "num_points", "num_steps", "uvz", "valid"]


@dataclass
class RawSample:
    """One triplet as read from disk, before resizing and augmentation.

    image: (H, W, 3) uint8. depth: (H, W) float32 metres (0 = missing) or None.
    K: (3, 3) float64 pixels of this image, or None. uvz: (N, S, 3) float32 truncated to the spec's L+1 steps.
    valid: (S,) bool. visible: (N, S) bool. ee_uvz: (S, 3) float32 the end-effector's track in the same
    units (forged from recordings that log it, ``meta.extra.ee_uvz``; padded like uvz), or None.
    """

    sample_id: str
    episode_id: str
    source: str
    image: np.ndarray
    depth: np.ndarray | None
    K: np.ndarray | None
    uvz: np.ndarray
    valid: np.ndarray
    visible: np.ndarray
    has_depth: bool
    instructions: list[str]
    ee_uvz: np.ndarray | None = None


@dataclass(frozen=True)
class SampleRef:
    """Where one usable sample lives: ``locator`` is source-specific ((shard, row) or a file path)."""

    source_index: int
    locator: Any
    sample_id: str
    episode_id: str
    source: str


@dataclass
class FilterReport:
    """How many rows each source had, how many were kept, and why the others were rejected."""

    rows: int = 0
    kept: int = 0
    rejected: Counter = field(default_factory=Counter)
    kept_by_source: Counter = field(default_factory=Counter)
    corrupt: list[str] = field(default_factory=list)

    def reject(self, reason: str, count: int = 1) -> None:
        self.rejected[reason] += count

    def merge(self, other: FilterReport) -> None:
        self.rows += other.rows
        self.kept += other.kept
        self.rejected.update(other.rejected)
        self.kept_by_source.update(other.kept_by_source)
        self.corrupt.extend(other.corrupt)

    def to_json(self) -> dict[str, Any]:
        return {
            "rows": self.rows,
            "kept": self.kept,
            "rejected": dict(sorted(self.rejected.items())),
            "kept_by_source": dict(sorted(self.kept_by_source.items())),
            "corrupt": list(self.corrupt),
        }

    def summary(self) -> str:
        """One line: ``340 rows, 310 kept; rejected: no_moving_point=20, too_few_valid_steps=10``."""
        text = f"{self.rows} rows, {self.kept} kept"
        if self.rejected:
            text += "; rejected: " + ", ".join(f"{k}={v}" for k, v in sorted(self.rejected.items()))
        if self.corrupt:
            text += f"; corrupt: {', '.join(self.corrupt)}"
        return text


def prefix_valid_count(valid: np.ndarray, num_steps: int) -> int:
    """Number of leading True entries of ``valid`` within the first ``num_steps``."""
    v = np.asarray(valid[:num_steps], bool)
    return int(np.cumprod(v).sum())


def filter_reason(uvz: np.ndarray, num_valid: int, filt: FilterConfig) -> str | None:
    """Why a sample is rejected (``too_few_valid_steps``, ``no_moving_point``) or None if it is kept.

    uvz: (N, S, 3) image fractions and metres (already truncated). A point's motion is summed over the
    valid steps of |du| + |dv| + |dz| / z: a depth change counts as the image motion the same distance
    would make sideways (for a focal length of about the image width), so a gripper moving towards the
    camera is motion too. z <= 0 (no depth) adds nothing.
    """
    if num_valid < filt.min_valid_steps:
        return "too_few_valid_steps"
    window = uvz[:, :num_valid].astype(np.float64)
    steps = np.abs(np.diff(window, axis=1))  # (N, S-1, 3)
    z = window[:, :-1, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        dz = np.where(z > 0, steps[..., 2] / np.where(z > 0, z, 1.0), 0.0)
    motion = (steps[..., 0] + steps[..., 1] + dz).sum(axis=1)
    motion = np.where(np.isfinite(motion), motion, 0.0)
    if motion.size == 0 or motion.max() < filt.min_point_motion:
        return "no_moving_point"
    return None


def decode_png(data: bytes, what: str) -> np.ndarray:
    """PNG bytes -> numpy array (uint8 RGB (H, W, 3) or uint16 (H, W)); InputError naming ``what``."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(io.BytesIO(data)) as img:
            if img.mode in ("I;16", "I;16B", "I;16L", "I"):
                return (
                    np.asarray(img, dtype=np.uint16) if img.mode != "I" else np.asarray(img).astype(np.uint16)
                )
            return np.asarray(img.convert("RGB"), dtype=np.uint8)
    except (UnidentifiedImageError, OSError, ValueError) as err:
        raise InputError(f"{what}: cannot decode PNG ({err})") from None


# --------------------------------------------------------------------------- forged Parquet datasets


class ForgedSource:
    """A forged dataset directory (``dataset.json`` + Parquet shards)."""

    kind = "forged"

    def __init__(
        self, root: str | Path, spec: TraceSpec, filt: FilterConfig, on_corrupt: str = "error"
    ) -> None:
        self.root = Path(root)
        self.spec = spec
        self.filt = filt
        self.on_corrupt = on_corrupt
        self.card = read_card(self.root)
        self.name = self.root.name
        card_spec = self.card.get("trace_spec") or {}
        if "grid_size" in card_spec and int(card_spec["grid_size"]) != spec.grid_size:
            raise InputError(
                f"{self.root}: dataset grid_size {card_spec['grid_size']} does not match "
                f"the model's {spec.grid_size}"
            )
        if "horizon" in card_spec and int(card_spec["horizon"]) < spec.horizon:
            raise InputError(
                f"{self.root}: dataset horizon {card_spec['horizon']} is shorter than "
                f"the model's {spec.horizon}"
            )
        # The card is the source of truth: files it does not list (orphans, temp files of a killed
        # run) are never read.
        self.shards = [self.root / str(s["file"]) for s in self.card.get("shards") or []]
        if not self.shards:
            raise InputError(f"{self.root}: dataset has no shards")
        self._tables: OrderedDict[int, Any] = OrderedDict()
        self.max_cached_shards = 8

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_tables"] = OrderedDict()  # decoded shards stay per process
        return state

    def _corrupt(self, path: Path, err: Exception, report: FilterReport) -> None:
        message = f"{path}: corrupt or unreadable shard ({type(err).__name__}: {str(err).splitlines()[0]})"
        if self.on_corrupt == "error":
            raise InputError(message)
        report.corrupt.append(str(path))

    def index(self, source_index: int, report: FilterReport) -> list[SampleRef]:
        """Read the cheap columns of every shard, filter, and return refs of the usable rows."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        refs: list[SampleRef] = []
        s = self.spec.num_steps
        for shard_index, path in enumerate(self.shards):
            if not path.is_file():
                self._corrupt(path, FileNotFoundError("listed in dataset.json but missing"), report)
                continue
            shard_refs: list[SampleRef] = []
            shard_report = FilterReport()  # merged only if the whole shard indexes cleanly
            try:
                pf = pq.ParquetFile(path)
                missing = sorted(set(FORGED_COLUMNS) - set(pf.schema_arrow.names))
                if missing:
                    raise InputError(f"missing column(s) {missing}")
                row = 0
                for batch in pf.iter_batches(batch_size=256, columns=_INDEX_COLUMNS):
                    cols = {name: batch.column(name) for name in _INDEX_COLUMNS}
                    uvz_values = cols["uvz"].flatten().to_numpy(zero_copy_only=False)
                    valid_values = cols["valid"].flatten().to_numpy(zero_copy_only=False)
                    uvz_offsets = cols["uvz"].offsets.to_numpy() - cols["uvz"].offsets[0].as_py()
                    valid_offsets = cols["valid"].offsets.to_numpy() - cols["valid"].offsets[0].as_py()
                    n_points = cols["num_points"].to_numpy()
                    n_steps = cols["num_steps"].to_numpy()
                    ids = cols["sample_id"].to_pylist()
                    episodes = cols["episode_id"].to_pylist()
                    names = cols["source"].to_pylist()
                    for i in range(batch.num_rows):
                        shard_report.rows += 1
                        n, t = int(n_points[i]), int(n_steps[i])
                        if n != self.spec.num_points or t < s:
                            shard_report.reject("wrong_trace_shape")
                            continue
                        if uvz_offsets[i + 1] - uvz_offsets[i] != n * t * 3:
                            raise InputError(
                                f"row {row + i} ({ids[i]}): uvz has the wrong length for N={n}, L+1={t}"
                            )
                        uvz = uvz_values[uvz_offsets[i] : uvz_offsets[i + 1]].reshape(n, t, 3)[:, :s]
                        num_valid = prefix_valid_count(
                            valid_values[valid_offsets[i] : valid_offsets[i + 1]], s
                        )
                        reason = filter_reason(uvz, num_valid, self.filt)
                        if reason is not None:
                            shard_report.reject(reason)
                            continue
                        shard_report.kept += 1
                        shard_report.kept_by_source[names[i]] += 1
                        shard_refs.append(
                            SampleRef(source_index, (shard_index, row + i), ids[i], episodes[i], names[i])
                        )
                    row += batch.num_rows
            except (pa.ArrowException, OSError, InputError) as err:
                self._corrupt(path, err, report)
                continue
            report.merge(shard_report)
            refs.extend(shard_refs)
        return refs

    def _table(self, shard_index: int) -> Any:
        import pyarrow as pa
        import pyarrow.parquet as pq

        table = self._tables.get(shard_index)
        if table is None:
            path = self.shards[shard_index]
            try:
                table = pq.read_table(path, memory_map=True)
            except (pa.ArrowException, OSError) as err:
                raise InputError(f"{path}: corrupt or unreadable shard ({err})") from None
            self._tables[shard_index] = table
            while len(self._tables) > self.max_cached_shards:
                self._tables.popitem(last=False)
        else:
            self._tables.move_to_end(shard_index)
        return table

    def load(self, ref: SampleRef) -> RawSample:
        shard_index, row = ref.locator
        path = self.shards[shard_index]
        where = f"{path} row {row} ({ref.sample_id})"
        tab = self._table(shard_index).slice(row, 1)
        return decode_forged_row(tab, self.spec, where, ref.sample_id, ref.episode_id, ref.source)


def decode_forged_row(
    tab: Any, spec: TraceSpec, where: str, sample_id: str, episode_id: str, source: str
) -> RawSample:
    """The :class:`RawSample` of a one-row Arrow table of a forged shard; errors name ``where``."""

    def scalar(name: str) -> Any:
        return tab.column(name)[0].as_py()

    def values(name: str) -> np.ndarray:
        return tab.column(name).combine_chunks().flatten().to_numpy(zero_copy_only=False)

    n, t = scalar("num_points"), scalar("num_steps")
    s = spec.num_steps
    image = decode_png(scalar("image_png"), f"{where} image_png")
    width, height = scalar("width"), scalar("height")
    if image.ndim != 3 or image.shape[:2] != (height, width):
        raise InputError(f"{where}: image is {image.shape[:2]}, the row says {(height, width)}")
    depth_bytes = scalar("depth_png")
    depth = None
    if depth_bytes is not None:
        raw = decode_png(depth_bytes, f"{where} depth_png")
        if raw.shape != (height, width):
            raise InputError(f"{where}: depth is {raw.shape}, image is {(height, width)}")
        depth = raw.astype(np.float32) * DEPTH_PNG_UNIT_M
    k_list = scalar("K")
    K = np.asarray(k_list, dtype=np.float64).reshape(3, 3) if k_list is not None else None
    uvz = values("uvz").astype(np.float32).reshape(n, t, 3)[:, :s]
    valid_raw = values("valid").astype(bool)
    num_valid = prefix_valid_count(valid_raw, s)
    valid = np.arange(s) < num_valid
    visible_raw = values("visible").astype(bool)
    if visible_raw.size != n * t or valid_raw.size != t:
        raise InputError(f"{where}: visible/valid lengths do not match N={n}, L+1={t}")
    visible = visible_raw.reshape(n, t)[:, :s]
    instructions = [str(x) for x in (scalar("instructions") or []) if str(x).strip()]
    ee_uvz = _end_effector(tab, where, t, s, num_valid)
    return RawSample(
        sample_id=sample_id,
        episode_id=episode_id,
        source=source,
        image=image,
        depth=depth,
        K=K,
        uvz=pad_after_valid(uvz, num_valid),
        valid=valid,
        visible=visible,
        has_depth=bool(scalar("has_depth")),
        instructions=instructions,
        ee_uvz=ee_uvz,
    )


def _end_effector(tab: Any, where: str, t: int, s: int, num_valid: int) -> np.ndarray | None:
    """The row's ``meta_json`` ``extra.ee_uvz`` as (S, 3) float32 padded after the valid steps, or None."""
    if "meta_json" not in tab.column_names:
        return None
    text = tab.column("meta_json")[0].as_py()
    if not text or "ee_uvz" not in text:
        return None
    try:
        raw = json.loads(text).get("extra", {}).get("ee_uvz")
    except (json.JSONDecodeError, AttributeError):
        raise InputError(f"{where}: meta_json is not a JSON object") from None
    if raw is None:
        return None
    ee = np.asarray(raw, dtype=np.float32)
    if ee.shape != (t, 3) or not np.isfinite(ee).all():
        raise InputError(f"{where}: meta_json extra.ee_uvz must be finite ({t}, 3), got {ee.shape}")
    return pad_after_valid(ee[None, :s], num_valid)[0]


def pad_after_valid(uvz: np.ndarray, num_valid: int) -> np.ndarray:
    """Repeat the last valid step over the padding (so padded increments are exactly zero)."""
    out = np.array(uvz, dtype=np.float32, copy=True)
    if 0 < num_valid < out.shape[1]:
        out[:, num_valid:] = out[:, num_valid - 1 : num_valid]
    return out


# --------------------------------------------------------------------------- the authors' released layout


class AuthorsSource:
    """A root of the authors' TraceForge output, read by :mod:`tracegen.released` (the rules forging uses)."""

    kind = "authors"

    def __init__(
        self, root: str | Path, spec: TraceSpec, filt: FilterConfig, on_corrupt: str = "error"
    ) -> None:
        self.root = Path(root)
        self.spec = spec
        self.filt = filt
        self.on_corrupt = on_corrupt
        self.name = self.root.name
        self.episodes = released.episodes(self.root)
        self._instructions: dict[str, list[str]] = {}

    def index(self, source_index: int, report: FilterReport) -> list[SampleRef]:
        refs: list[SampleRef] = []
        s = self.spec.num_steps
        for episode in self.episodes:
            for npz in released.sample_files(episode):
                report.rows += 1
                try:
                    file = released.read_sample_file(npz)
                    if not file.image.is_file():
                        report.reject("missing_image")
                        continue
                    width, height = released.image_size(file.image)
                except InputError as err:
                    if self.on_corrupt == "error":
                        raise InputError(f"{npz}: corrupt sample ({err})") from None
                    report.corrupt.append(str(npz))
                    continue
                if file.traj.shape[0] != self.spec.num_points:
                    report.reject("wrong_trace_shape")
                    continue
                uvz, num_valid, _ = released.to_uvz(file.traj, file.valid_steps, width, height, s)
                reason = filter_reason(uvz, num_valid, self.filt)
                if reason is not None:
                    report.reject(reason)
                    continue
                report.kept += 1
                report.kept_by_source[self.name] += 1
                refs.append(
                    SampleRef(source_index, npz, f"{episode.name}/{npz.stem}", episode.name, self.name)
                )
        return refs

    def load(self, ref: SampleRef) -> RawSample:
        npz: Path = ref.locator
        sample = released.read_sample(npz, self.spec.num_steps)
        key = str(sample.file.episode)
        if key not in self._instructions:
            self._instructions[key] = released.read_instructions(sample.file.episode)
        s = self.spec.num_steps
        return RawSample(
            sample_id=ref.sample_id,
            episode_id=ref.episode_id,
            source=ref.source,
            image=sample.image,
            depth=sample.depth,
            K=sample.K,
            uvz=sample.uvz,
            valid=np.arange(s) < sample.num_valid,
            visible=np.ones((sample.uvz.shape[0], s), bool),  # the layout stores no per-point visibility
            has_depth=sample.has_depth,
            instructions=list(self._instructions[key]),
        )


def open_source(path: str | Path, spec: TraceSpec, filt: FilterConfig, on_corrupt: str = "error"):
    """A :class:`ForgedSource` if ``path`` holds ``dataset.json``, else an :class:`AuthorsSource`."""
    path = Path(path)
    if not path.is_dir():
        raise InputError(f"{path}: dataset directory not found")
    if (path / "dataset.json").is_file():
        return ForgedSource(path, spec, filt, on_corrupt)
    return AuthorsSource(path, spec, filt, on_corrupt)


def episode_hash_fraction(key: str, salt: str) -> float:
    """A stable number in [0, 1) per episode key (adding episodes never moves the others)."""
    import hashlib

    digest = hashlib.blake2b(f"{salt}\0{key}".encode(), digest_size=8).digest()
    return int.from_bytes(digest, "big") / 2.0**64


def split_episodes(keys: list[str], fraction: float, salt: str) -> set[str]:
    """Validation episode keys: hash fraction < ``fraction``; at least one when there are >= 2 episodes."""
    unique = sorted(set(keys))
    if fraction <= 0 or len(unique) < 2:
        return set()
    scores = {k: episode_hash_fraction(k, salt) for k in unique}
    val = {k for k, v in scores.items() if v < fraction}
    if not val:
        val = {min(unique, key=scores.__getitem__)}
    if len(val) == len(unique):
        val.discard(max(unique, key=scores.__getitem__))
    return val


def mixture_probabilities(
    refs: list[SampleRef], path_weights: tuple[float, ...], source_weights: dict[str, float]
) -> np.ndarray | None:
    """Per-sample draw probabilities for per-path and per-source mixing weights (None: uniform).

    A path's total probability is proportional to its weight; inside a path, each ``source`` group gets a
    share proportional to its source weight (default 1), spread evenly over the group's samples.
    """
    if not path_weights and not source_weights:
        return None
    groups: dict[tuple[int, str], int] = collections.Counter((r.source_index, r.source) for r in refs)
    n_paths = max((r.source_index for r in refs), default=-1) + 1
    pw = list(path_weights) if path_weights else [1.0] * n_paths
    per_path_total: dict[int, float] = collections.defaultdict(float)
    for (p, name), _ in groups.items():
        per_path_total[p] += source_weights.get(name, 1.0)
    probs = np.zeros(len(refs), np.float64)
    for i, r in enumerate(refs):
        total = per_path_total[r.source_index]
        share = source_weights.get(r.source, 1.0) / total if total > 0 else 0.0
        probs[i] = pw[r.source_index] * share / groups[(r.source_index, r.source)]
    if not math.isfinite(probs.sum()) or probs.sum() <= 0:
        raise InputError("data weights: every usable sample has weight 0")
    return probs / probs.sum()
