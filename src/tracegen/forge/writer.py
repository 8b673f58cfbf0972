"""Forged datasets on disk (docs/data-format.md §3): Parquet shards plus a ``dataset.json`` card.

Shards hold whole episodes and are written to a temporary name, then renamed; the card (also
written atomically) lists the episodes of every shard. A resumed run therefore skips every episode
the card lists, deletes shards the card does not know (a run killed between the shard rename and
the card update), and never duplicates or loses an episode. The card records each shard's size and
SHA-256; a resumed run checks them and redoes the episodes of a damaged or missing shard. Also a small reader
(:func:`read_card`, :func:`iter_rows`, :func:`read_dataset_rows`, :func:`iter_samples`) for tests,
previews and anyone who wants plain Python objects.
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import tracegen
from tracegen import config as config_lib
from tracegen.dataset_format import CARD_NAME, DEPTH_PNG_UNIT_M, SCHEMA_VERSION, SHARD_DIR, read_card
from tracegen.dataset_format import FORMAT_NAME as DATASET_FORMAT
from tracegen.errors import InputError
from tracegen.io import atomic_path, atomic_write_text
from tracegen.trace import Trace, TraceMeta, TraceSpec

DIGEST_BLOCK = 1 << 20
"""Bytes read at a time when checksumming a shard."""


def arrow_schema():
    import pyarrow as pa

    return pa.schema(
        [
            pa.field("sample_id", pa.string(), nullable=False),
            pa.field("episode_id", pa.string(), nullable=False),
            pa.field("source", pa.string(), nullable=False),
            pa.field("embodiment", pa.string(), nullable=False),
            pa.field("query_frame", pa.int32(), nullable=False),
            pa.field("image_png", pa.binary(), nullable=False),
            pa.field("depth_png", pa.binary(), nullable=True),
            pa.field("width", pa.int32(), nullable=False),
            pa.field("height", pa.int32(), nullable=False),
            pa.field("K", pa.list_(pa.float64()), nullable=True),
            pa.field("num_points", pa.int32(), nullable=False),
            pa.field("num_steps", pa.int32(), nullable=False),
            pa.field("uvz", pa.list_(pa.float32()), nullable=False),
            pa.field("valid", pa.list_(pa.bool_()), nullable=False),
            pa.field("visible", pa.list_(pa.bool_()), nullable=False),
            pa.field("has_depth", pa.bool_(), nullable=False),
            pa.field("instructions", pa.list_(pa.string()), nullable=False),
            pa.field("meta_json", pa.string(), nullable=False),
        ]
    )


def encode_png(rgb: np.ndarray) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".png", cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR))
    if not ok:
        raise InputError("cannot encode image as PNG")
    return buf.tobytes()


def encode_depth_png(depth_m: np.ndarray) -> bytes:
    """Depth (H, W) metres -> 16-bit PNG in millimetres (0 = no measurement; saturates at 65.535 m)."""
    import cv2

    d = np.where(np.isfinite(depth_m) & (depth_m > 0), depth_m, 0.0)
    raw = np.clip(np.rint(d / DEPTH_PNG_UNIT_M), 0, np.iinfo(np.uint16).max).astype(np.uint16)
    ok, buf = cv2.imencode(".png", raw)
    if not ok:
        raise InputError("cannot encode depth as PNG")
    return buf.tobytes()


def decode_png(data: bytes) -> np.ndarray:
    import cv2

    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise InputError("cannot decode PNG bytes")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB) if image.ndim == 3 else image


def make_row(
    trace: Trace,
    rgb: np.ndarray,
    depth_m: np.ndarray | None,
    instructions: Sequence[str],
    episode_id: str,
    source: str,
    embodiment: str,
) -> dict[str, Any]:
    """One dataset row (§3 columns) for a trace and its query image/depth."""
    h, w = rgb.shape[:2]
    if trace.meta.image_size != (w, h):
        raise InputError(f"trace image_size {trace.meta.image_size} does not match the query image {w}x{h}")
    if depth_m is not None and depth_m.shape != (h, w):
        raise InputError(f"depth shape {depth_m.shape} does not match the query image {w}x{h}")
    meta = trace.meta.to_json()
    if trace.meta.T_world_cam is not None:
        meta.setdefault("extra", {})["T_world_cam"] = np.round(np.asarray(trace.meta.T_world_cam), 7).tolist()
    return {
        "sample_id": f"{episode_id}/{trace.meta.query_frame:06d}",
        "episode_id": episode_id,
        "source": source,
        "embodiment": embodiment,
        "query_frame": int(trace.meta.query_frame),
        "image_png": encode_png(rgb),
        "depth_png": None if depth_m is None else encode_depth_png(depth_m),
        "width": int(w),
        "height": int(h),
        "K": None if trace.meta.K is None else [float(x) for x in np.asarray(trace.meta.K).ravel()],
        "num_points": int(trace.num_points),
        "num_steps": int(trace.num_steps),
        "uvz": trace.uvz.astype(np.float32).ravel().tolist(),
        "valid": trace.valid.tolist(),
        "visible": trace.visible.ravel().tolist(),
        "has_depth": bool(trace.has_depth),
        "instructions": [str(s) for s in instructions],
        "meta_json": json.dumps(meta),
    }


@dataclass
class PendingEpisode:
    episode_id: str
    rows: list[dict[str, Any]]
    rejected: dict[str, int]


@dataclass
class DatasetWriter:
    """Writes shards and the card; see the module docstring for the resume rules.

    root: output folder.  spec: the trace spec every row follows.  forge_config: recorded in the card.
    sources: ``{"name", "path", "kind"}`` dicts.  rows_per_shard / compression: shard settings.
    resume: continue an existing dataset (False refuses a folder that already holds one).
    """

    root: Path
    spec: TraceSpec
    forge_config: Any = None
    sources: list[dict[str, str]] = field(default_factory=list)
    rows_per_shard: int = 512
    compression: str = "zstd"
    resume: bool = True

    def __post_init__(self) -> None:
        self.root = Path(self.root)
        self.card = self._load_or_new()
        self._pending: list[PendingEpisode] = []
        self._empty: list[str] = []
        self.damaged: list[str] = self._drop_damaged_shards() if self.card["shards"] else []
        self._remove_orphans()

    # ----- card

    def _load_or_new(self) -> dict[str, Any]:
        path = self.root / CARD_NAME
        spec_dict = config_lib.to_dict(self.spec)
        if path.is_file():
            if not self.resume:
                raise InputError(
                    f"{self.root}: already holds a forged dataset; resume it or choose a new folder"
                )
            card = read_card(self.root)
            if card.get("trace_spec") != spec_dict:
                raise InputError(
                    f"{self.root}: dataset was forged with trace_spec {card.get('trace_spec')}, "
                    f"not {spec_dict}; "
                    "use a new output folder"
                )
            if self.forge_config is not None and card.get("forge_config"):
                changed = _changed_keys(card["forge_config"], config_lib.to_dict(self.forge_config))
                if changed:
                    shown = ", ".join(changed[:4]) + (" ..." if len(changed) > 4 else "")
                    raise InputError(
                        f"{self.root}: dataset was forged with other settings ({shown}); resume with the "
                        "same config, or use a new output folder"
                    )
            known = {(s.get("name"), s.get("path")) for s in card.get("sources", [])}
            card["sources"] = card.get("sources", []) + [
                s for s in self.sources if (s["name"], s["path"]) not in known
            ]
            return card
        return {
            "format": DATASET_FORMAT,
            "schema_version": SCHEMA_VERSION,
            "trace_spec": spec_dict,
            "conventions": {
                "uvz": "u/W, v/H (unclipped image fractions), z metres in the query camera",
                "grid": "G x G, u = linspace(0, W-1, G), v = linspace(0, H-1, G), row-major (v outer)",
                "depth_png": "uint16 millimetres, 0 = no measurement",
                "cameras": "OpenCV (x right, y down, z forward)",
            },
            "sources": list(self.sources),
            "counts": {"episodes": 0, "samples": 0, "samples_with_depth": 0, "skipped": {}},
            "shards": [],
            "episodes_without_samples": [],
            "failed": [],
            "created_by": f"tracegen {tracegen.__version__}",
            "forge_config": config_lib.to_dict(self.forge_config) if self.forge_config is not None else {},
        }

    def _drop_damaged_shards(self) -> list[str]:
        """Forget shards that are missing or whose size / checksum / row count differ from the card;
        their episodes are forged again. Returns one line per dropped shard."""
        kept, dropped = [], []
        counts = self.card["counts"]
        for shard in self.card["shards"]:
            problem = shard_problem(self.root, shard)
            if problem is None:
                kept.append(shard)
                continue
            dropped.append(f"{shard['file']}: {problem}; its {len(shard['episodes'])} episode(s) are redone")
            counts["episodes"] -= len(shard["episodes"])
            counts["samples"] -= int(shard.get("rows", 0))
            counts["samples_with_depth"] = counts.get("samples_with_depth", 0) - int(
                shard.get("samples_with_depth", 0)
            )
            skipped = Counter(counts.get("skipped", {}))
            skipped.subtract(shard.get("skipped", {}))
            counts["skipped"] = {k: v for k, v in sorted(skipped.items()) if v > 0}
            (self.root / shard["file"]).unlink(missing_ok=True)
        self.card["shards"] = kept
        if dropped:
            self._write_card()
        return dropped

    def _remove_orphans(self) -> None:
        shard_dir = self.root / SHARD_DIR
        if not shard_dir.is_dir():
            return
        listed = {Path(s["file"]).name for s in self.card["shards"]}
        for path in shard_dir.iterdir():
            if path.name not in listed and (path.suffix == ".parquet" or path.name.endswith(".tmp.parquet")):
                path.unlink()

    @property
    def done_episodes(self) -> set[str]:
        done = {e for s in self.card["shards"] for e in s["episodes"]}
        done.update(self.card.get("episodes_without_samples", []))
        done.update(p.episode_id for p in self._pending)
        done.update(self._empty)
        return done

    def _write_card(self) -> None:
        self.root.mkdir(parents=True, exist_ok=True)
        atomic_write_text(self.root / CARD_NAME, json.dumps(self.card, indent=1) + "\n")

    # ----- adding

    def add(
        self, episode_id: str, rows: list[dict[str, Any]], rejected: dict[str, int] | None = None
    ) -> None:
        """Queue a finished episode (all its rows); flushes a shard when enough rows are queued."""
        if episode_id in self.done_episodes:
            raise InputError(f"episode {episode_id}: already in the dataset (duplicate episode id)")
        self.card["failed"] = [f for f in self.card.get("failed", []) if f.get("episode") != episode_id]
        if rows:
            self._pending.append(PendingEpisode(episode_id, rows, dict(rejected or {})))
            if sum(len(p.rows) for p in self._pending) >= self.rows_per_shard:
                self.flush()
        else:
            self._empty.append(episode_id)
            self._add_skipped(rejected or {})

    def add_failure(self, episode_id: str, error: str) -> None:
        """Record an episode that could not be read (retried by the next resumed run)."""
        failed = [f for f in self.card.get("failed", []) if f.get("episode") != episode_id]
        self.card["failed"] = [*failed, {"episode": episode_id, "error": error}]

    def _add_skipped(self, rejected: dict[str, int]) -> None:
        skipped = Counter(self.card["counts"].get("skipped", {}))
        skipped.update(rejected)
        self.card["counts"]["skipped"] = dict(sorted(skipped.items()))

    def flush(self) -> None:
        """Write queued episodes as one shard, then the card (both atomically)."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        if self._pending:
            used = {s["file"] for s in self.card["shards"]}
            index = len(self.card["shards"])
            while f"{SHARD_DIR}/part-{index:05d}.parquet" in used:
                index += 1
            rel = f"{SHARD_DIR}/part-{index:05d}.parquet"
            rows = [r for p in self._pending for r in p.rows]
            table = pa.Table.from_pylist(rows, schema=arrow_schema())
            with atomic_path(self.root / rel) as tmp:
                pq.write_table(table, tmp, compression=self.compression)
                size, digest = file_digest(tmp)
            episodes = [p.episode_id for p in self._pending]
            skipped_here: Counter = Counter()
            for p in self._pending:
                skipped_here.update(p.rejected)
            self.card["shards"].append(
                {
                    "file": rel,
                    "rows": len(rows),
                    "episodes": episodes,
                    "bytes": size,
                    "sha256": digest,
                    "samples_with_depth": sum(bool(r["has_depth"]) for r in rows),
                    "skipped": dict(sorted(skipped_here.items())),
                }
            )
            counts = self.card["counts"]
            counts["episodes"] += len(episodes)
            counts["samples"] += len(rows)
            counts["samples_with_depth"] = counts.get("samples_with_depth", 0) + sum(
                bool(r["has_depth"]) for r in rows
            )
            for p in self._pending:
                self._add_skipped(p.rejected)
            self._pending = []
        if self._empty:
            self.card["episodes_without_samples"] = sorted(
                set(self.card.get("episodes_without_samples", [])) | set(self._empty)
            )
            self._empty = []
        self._write_card()

    def close(self) -> dict[str, Any]:
        """Flush everything; returns the final card."""
        self.flush()
        return self.card


def file_digest(path: str | Path) -> tuple[int, str]:
    """(size in bytes, SHA-256 hex digest) of a file."""
    import hashlib

    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(DIGEST_BLOCK), b""):
            digest.update(block)
    return Path(path).stat().st_size, digest.hexdigest()


def shard_problem(root: Path, shard: dict[str, Any]) -> str | None:
    """Why a shard listed in the card cannot be trusted (missing, truncated, changed), or None.

    Cards written before checksums were recorded are checked by reading the Parquet footer's row count.
    """
    path = root / shard["file"]
    if not path.is_file():
        return "missing"
    if "sha256" in shard:
        size, digest = file_digest(path)
        if size != shard.get("bytes"):
            return f"size {size} bytes, the card says {shard.get('bytes')}"
        return None if digest == shard["sha256"] else "checksum differs from the card"
    import pyarrow.parquet as pq

    try:
        rows = pq.read_metadata(path).num_rows
    except Exception as err:  # pyarrow raises ArrowInvalid, OSError, ...
        return f"unreadable ({type(err).__name__})"
    return None if rows == shard.get("rows") else f"{rows} rows, the card says {shard.get('rows')}"


def _changed_keys(old: Any, new: Any, prefix: str = "") -> list[str]:
    """Dotted keys whose values differ between two nested config dicts (``a.b: 1 -> 2``)."""
    if isinstance(old, dict) and isinstance(new, dict):
        out: list[str] = []
        for key in sorted(set(old) | set(new)):
            out += _changed_keys(old.get(key), new.get(key), f"{prefix}{key}.")
        return out
    return [] if old == new else [f"{prefix[:-1]}: {old!r} -> {new!r}"]


# --------------------------------------------------------------------------- reading


def iter_rows(root: str | Path, columns: Sequence[str] | None = None) -> Iterator[dict[str, Any]]:
    """Rows (dicts) of every shard the card lists, in order."""
    import pyarrow.parquet as pq

    root = Path(root)
    for shard in read_card(root)["shards"]:
        path = root / shard["file"]
        if not path.is_file():
            raise InputError(f"{path}: shard listed in {CARD_NAME} is missing")
        yield from pq.read_table(path, columns=list(columns) if columns else None).to_pylist()


def read_dataset_rows(root: str | Path, columns: Sequence[str] | None = None) -> list[dict[str, Any]]:
    """All rows of a forged dataset as a list of dicts."""
    return list(iter_rows(root, columns))


@dataclass
class ForgedSample:
    """A decoded row: the trace, query image (H, W, 3), depth (H, W) metres or None, instructions."""

    sample_id: str
    episode_id: str
    trace: Trace
    rgb: np.ndarray
    depth: np.ndarray | None
    instructions: list[str]


def row_to_sample(row: dict[str, Any]) -> ForgedSample:
    """Decode one row into a :class:`ForgedSample` (the trace is validated)."""
    n, s = int(row["num_points"]), int(row["num_steps"])
    meta_data = json.loads(row["meta_json"])
    poses = meta_data.get("extra", {}).pop("T_world_cam", None)
    K = None if row["K"] is None else np.asarray(row["K"], np.float64).reshape(3, 3)
    meta = TraceMeta.from_json(meta_data, K=K, T_world_cam=None if poses is None else np.asarray(poses))
    trace = Trace(
        uvz=np.asarray(row["uvz"], np.float32).reshape(n, s, 3),
        valid=np.asarray(row["valid"], bool),
        visible=np.asarray(row["visible"], bool).reshape(n, s),
        has_depth=bool(row["has_depth"]),
        meta=meta,
    )
    depth = None
    if row["depth_png"] is not None:
        depth = decode_png(row["depth_png"]).astype(np.float32) * np.float32(DEPTH_PNG_UNIT_M)
    return ForgedSample(
        row["sample_id"],
        row["episode_id"],
        trace,
        decode_png(row["image_png"]),
        depth,
        list(row["instructions"]),
    )


def iter_samples(root: str | Path) -> Iterator[ForgedSample]:
    """Decoded samples of a forged dataset."""
    for row in iter_rows(root):
        yield row_to_sample(row)
