"""A forged dataset as a LeRobot v3.0 dataset (docs/data-format.md §5), written with pyarrow and PyAV.

Each forged episode becomes one LeRobot episode and each of its samples one frame, in query-frame
order. The query images are the video ``observation.images.query`` (all episodes concatenated in one
MP4, each episode a ``[from_timestamp, to_timestamp)`` span, as v3.0 stores them); the traces, masks,
intrinsics and depth are per-frame features in the data Parquet; the first instruction of a sample is
its task, and an episode's tasks are all its samples' instructions. The layout and the metadata follow
LeRobot's published v3.0 format (``meta/info.json``, ``meta/tasks.parquet``, ``meta/episodes/``,
``meta/stats.json``, ``data/``, ``videos/``); ``meta/tracegen.json`` keeps the forged card's trace spec
and conventions. The output folder is written beside OUT and renamed when complete.
"""

from __future__ import annotations

import itertools
import json
import shutil
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import tracegen
from tracegen.errors import InputError
from tracegen.io import make_temp_dir
from tracegen.rundir import refuse_inside_inputs

CODEBASE_VERSION = "v3.0"
CHUNK_FILE = "chunk-{chunk_index:03d}/file-{file_index:03d}"
DATA_PATH = "data/" + CHUNK_FILE + ".parquet"
VIDEO_PATH = "videos/{video_key}/" + CHUNK_FILE + ".mp4"
EPISODES_PATH = "meta/episodes/" + CHUNK_FILE + ".parquet"
TASKS_PATH = "meta/tasks.parquet"
IMAGE_KEY = "observation.images.query"
DEPTH_KEY = "observation.depth"
UVZ_KEY = "observation.trace.uvz"
VISIBLE_KEY = "observation.trace.visible"
VALID_KEY = "observation.trace.valid"
HAS_DEPTH_KEY = "observation.trace.has_depth"
K_KEY = "observation.camera.K"
QUERY_FRAME_KEY = "observation.query_frame"
META_KEY = "trace.meta_json"
CODEC_NAMES = {"libx264": "h264", "h264": "h264", "libsvtav1": "av1", "libaom-av1": "av1", "libx265": "hevc"}
"""Encoder -> the codec name info.json records (what LeRobot writes for its encoders)."""


@dataclass(frozen=True)
class LeRobotExportConfig:
    """Export settings.

    fps: frames per second of the exported episodes (one frame per forged sample); None derives it
        from the samples' spacing: the source's sampled fps divided by the median query-frame step.
    codec / pix_fmt / crf: the MP4 encoding (H.264 decodes everywhere; LeRobot also reads AV1,
        ``libsvtav1``).  gop: keyframe interval in frames (short, so seeking to an episode is cheap).
    chunks_size, data_files_size_in_mb, video_files_size_in_mb: recorded in info.json (LeRobot's
        defaults); this exporter writes one data file and one video file.
    robot_type: info.json ``robot_type``; None takes the embodiment when all samples share one.
    """

    fps: float | None = None
    codec: str = "libx264"
    pix_fmt: str = "yuv420p"
    crf: int = 18
    gop: int = 8
    chunks_size: int = 1000
    data_files_size_in_mb: int = 100
    video_files_size_in_mb: int = 200
    robot_type: str | None = None


@dataclass(frozen=True)
class ExportSummary:
    """What an export wrote: episodes, frames, tasks, the output folder and the fps used."""

    out: Path
    episodes: int
    frames: int
    tasks: int
    fps: int

    def line(self) -> str:
        return (
            f"exported {self.episodes} episode(s), {self.frames} frame(s), {self.tasks} task(s) "
            f"at {self.fps} fps to {self.out} (LeRobot {CODEBASE_VERSION})"
        )


# --------------------------------------------------------------------------- reading the forged side


def _episodes(root: Path) -> list[tuple[str, list[dict[str, Any]]]]:
    """(episode_id, rows sorted by query frame) in the card's order."""
    from tracegen.forge.writer import iter_rows

    episodes: dict[str, list[dict[str, Any]]] = {}
    for row in iter_rows(root):
        episodes.setdefault(row["episode_id"], []).append(row)
    if not episodes:
        raise InputError(f"{root}: the forged dataset has no samples to export")
    return [(k, sorted(v, key=lambda r: int(r["query_frame"]))) for k, v in episodes.items()]


def derive_fps(episodes: list[tuple[str, list[dict[str, Any]]]]) -> int:
    """Sampled fps / median query-frame step over all episodes, rounded, at least 1."""
    steps, rates = [], []
    for _, rows in episodes:
        frames = [int(r["query_frame"]) for r in rows]
        steps += [b - a for a, b in itertools.pairwise(frames) if b > a]
        extra = json.loads(rows[0]["meta_json"]).get("extra", {})
        if extra.get("fps"):
            rates.append(float(extra["fps"]))
    rate = float(np.median(rates)) if rates else 10.0
    step = float(np.median(steps)) if steps else 1.0
    return max(1, round(rate / step))


# --------------------------------------------------------------------------- features


def features(num_points: int, num_steps: int, width: int, height: int, fps: int, config, depth: bool):
    """The ``features`` dict of info.json (LeRobot's dtype / shape / names per key)."""
    feats: dict[str, Any] = {
        IMAGE_KEY: {
            "dtype": "video",
            "shape": [height, width, 3],
            "names": ["height", "width", "channels"],
            "info": {
                "video.height": height,
                "video.width": width,
                "video.codec": CODEC_NAMES.get(config.codec, config.codec),
                "video.pix_fmt": config.pix_fmt,
                "video.is_depth_map": False,
                "video.fps": fps,
                "video.channels": 3,
                "has_audio": False,
            },
        },
        UVZ_KEY: {
            "dtype": "float32",
            "shape": [num_points, num_steps, 3],
            "names": ["points", "steps", "uvz"],
        },
        VISIBLE_KEY: {"dtype": "bool", "shape": [num_points, num_steps], "names": ["points", "steps"]},
        VALID_KEY: {"dtype": "bool", "shape": [num_steps], "names": ["steps"]},
        HAS_DEPTH_KEY: {"dtype": "bool", "shape": [1], "names": None},
        K_KEY: {"dtype": "float64", "shape": [3, 3], "names": ["rows", "cols"]},
        QUERY_FRAME_KEY: {"dtype": "int64", "shape": [1], "names": None},
        META_KEY: {"dtype": "string", "shape": [1], "names": None},
    }
    if depth:
        feats[DEPTH_KEY] = {
            "dtype": "image",
            "shape": [height, width, 1],
            "names": ["height", "width", "channels"],
            "info": {"unit": "uint16 millimetres (16-bit PNG), 0 = no measurement"},
        }
    feats.update(
        {
            "timestamp": {"dtype": "float32", "shape": [1], "names": None},
            "frame_index": {"dtype": "int64", "shape": [1], "names": None},
            "episode_index": {"dtype": "int64", "shape": [1], "names": None},
            "index": {"dtype": "int64", "shape": [1], "names": None},
            "task_index": {"dtype": "int64", "shape": [1], "names": None},
        }
    )
    return feats


def _arrow_type(feature: dict[str, Any]):
    import pyarrow as pa

    dtype = feature["dtype"]
    if dtype == "image":
        return pa.struct([("bytes", pa.binary()), ("path", pa.string())])
    base = {"float32": pa.float32(), "float64": pa.float64(), "int64": pa.int64(), "bool": pa.bool_()}.get(
        dtype
    )
    if dtype == "string":
        return pa.string()
    shape = list(feature["shape"])
    if shape == [1]:
        return base
    typ = base
    for _ in shape:
        typ = pa.list_(typ)
    return typ


# --------------------------------------------------------------------------- video


def _encode_video(path: Path, frames: Iterator[np.ndarray], width: int, height: int, fps: int, config) -> int:
    """Encode RGB frames (H, W, 3) uint8 to an MP4 (limited-range YUV, tagged so); returns the count."""
    import av
    from av.video.reformatter import ColorRange

    if config.codec not in av.codecs_available:
        raise InputError(
            f"codec {config.codec!r}: not available in this PyAV build (e.g. libx264, libsvtav1)"
        )
    count = 0
    try:
        with av.open(str(path), "w") as container:
            stream = container.add_stream(config.codec, rate=fps)
            stream.width, stream.height, stream.pix_fmt = width, height, config.pix_fmt
            stream.codec_context.color_range = ColorRange.MPEG
            stream.codec_context.gop_size = config.gop
            stream.options = {"crf": str(config.crf)} if config.codec in ("libx264", "libsvtav1") else {}
            for rgb in frames:
                frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24")
                frame = frame.reformat(
                    format=config.pix_fmt, src_color_range=ColorRange.JPEG, dst_color_range=ColorRange.MPEG
                )
                frame.pts = count
                for packet in stream.encode(frame):
                    container.mux(packet)
                count += 1
            for packet in stream.encode():
                container.mux(packet)
    except (av.FFmpegError, ValueError, TypeError) as err:
        raise InputError(f"{path.name}: {config.codec} encoding failed ({err})") from None
    return count


# --------------------------------------------------------------------------- stats


class _Stats:
    """Running min / max / mean / std / count per feature (LeRobot's meta/stats.json)."""

    def __init__(self) -> None:
        self.acc: dict[str, list[np.ndarray]] = {}
        self.pixels: dict[str, list[Any]] = {}

    def add(self, key: str, value: np.ndarray) -> None:
        """One frame's value of a numeric feature (stats per element over frames)."""
        self.acc.setdefault(key, []).append(np.nan_to_num(np.asarray(value, np.float64)))

    def add_pixels(self, key: str, image: np.ndarray) -> None:
        """One frame of an image feature (H, W, C) in its stats unit (stats per channel over all pixels)."""
        x = np.asarray(image, np.float64).reshape(-1, image.shape[-1] if image.ndim == 3 else 1)
        if key not in self.pixels:
            self.pixels[key] = [0, 0, np.zeros(x.shape[1]), np.zeros(x.shape[1]), x.min(0), x.max(0)]
        acc = self.pixels[key]
        acc[0] += 1
        acc[1] += len(x)
        acc[2] += x.sum(0)
        acc[3] += (x * x).sum(0)
        acc[4] = np.minimum(acc[4], x.min(0))
        acc[5] = np.maximum(acc[5], x.max(0))

    def result(self) -> dict[str, dict[str, Any]]:
        out = {}
        for key, values in self.acc.items():
            data = np.stack(values)
            out[key] = {
                "min": data.min(axis=0).tolist(),
                "max": data.max(axis=0).tolist(),
                "mean": data.mean(axis=0).tolist(),
                "std": data.std(axis=0).tolist(),
                "count": [len(values)],
            }
        for key, (frames, n, total, squares, low, high) in self.pixels.items():
            mean = total / n
            std = np.sqrt(np.maximum(squares / n - mean * mean, 0.0))
            out[key] = {
                name: value[:, None, None].tolist()
                for name, value in (("min", low), ("max", high), ("mean", mean), ("std", std))
            }
            out[key]["count"] = [frames]
        return out


# --------------------------------------------------------------------------- the export


def export_lerobot(
    dataset: str | Path, out: str | Path, config: LeRobotExportConfig | None = None
) -> ExportSummary:
    """Write the forged dataset at ``dataset`` as a LeRobot v3.0 dataset at ``out`` (must not exist)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from tracegen.dataset_format import DEPTH_PNG_UNIT_M, read_card
    from tracegen.forge.writer import decode_png

    config = config or LeRobotExportConfig()
    src, out = Path(dataset), Path(out)
    refuse_inside_inputs(out, [src], "OUT")
    card = read_card(src)
    if out.exists():
        raise InputError(f"{out}: already exists; choose a new output folder")
    episodes = _episodes(src)
    first = episodes[0][1][0]
    width, height = int(first["width"]), int(first["height"])
    num_points, num_steps = int(first["num_points"]), int(first["num_steps"])
    for _, rows in episodes:
        for r in rows:
            if (int(r["width"]), int(r["height"])) != (width, height):
                raise InputError(
                    f"{src}: sample {r['sample_id']} is {r['width']}x{r['height']}, others {width}x{height}; "
                    "one LeRobot video stream needs one image size (export one source at a time)"
                )
            if (int(r["num_points"]), int(r["num_steps"])) != (num_points, num_steps):
                raise InputError(f"{src}: sample {r['sample_id']} has another trace shape")
    if config.pix_fmt == "yuv420p" and (width % 2 or height % 2):
        raise InputError(f"{src}: images are {width}x{height}; yuv420p video needs even sizes")
    fps = round(config.fps) if config.fps else derive_fps(episodes)
    if fps < 1:
        raise InputError(f"fps: expected >= 1, got {config.fps}")
    has_depth = any(r["depth_png"] is not None for _, rows in episodes for r in rows)
    feats = features(num_points, num_steps, width, height, fps, config, has_depth)
    embodiments = {r["embodiment"] for _, rows in episodes for r in rows}
    robot_type = config.robot_type or (embodiments.pop() if len(embodiments) == 1 else "mixed")

    tmp = make_temp_dir(out)
    try:
        tasks: dict[str, int] = {}
        columns: dict[str, list[Any]] = {k: [] for k, f in feats.items() if f["dtype"] != "video"}
        episode_rows: list[dict[str, Any]] = []
        stats = _Stats()
        blank_depth = None
        index = 0

        def frames() -> Iterator[np.ndarray]:
            for _, rows in episodes:
                for r in rows:
                    yield decode_png(r["image_png"])

        video_rel = VIDEO_PATH.format(video_key=IMAGE_KEY, chunk_index=0, file_index=0)
        (tmp / video_rel).parent.mkdir(parents=True)
        encoded = _encode_video(tmp / video_rel, frames(), width, height, fps, config)
        for episode_index, (episode_id, rows) in enumerate(episodes):
            ep_tasks: list[str] = []
            start = index
            for frame_index, r in enumerate(rows):
                instructions = [str(s) for s in r["instructions"]] or [episode_id]
                for text in instructions:
                    tasks.setdefault(text, len(tasks))
                    if text not in ep_tasks:
                        ep_tasks.append(text)
                uvz = np.asarray(r["uvz"], np.float32).reshape(num_points, num_steps, 3)
                visible = np.asarray(r["visible"], bool).reshape(num_points, num_steps)
                K = (
                    np.full((3, 3), np.nan)
                    if r["K"] is None
                    else np.asarray(r["K"], np.float64).reshape(3, 3)
                )
                values = {
                    UVZ_KEY: uvz.tolist(),
                    VISIBLE_KEY: visible.tolist(),
                    VALID_KEY: list(r["valid"]),
                    HAS_DEPTH_KEY: bool(r["has_depth"]),
                    K_KEY: K.tolist(),
                    QUERY_FRAME_KEY: int(r["query_frame"]),
                    META_KEY: r["meta_json"],
                    "timestamp": frame_index / fps,
                    "frame_index": frame_index,
                    "episode_index": episode_index,
                    "index": index,
                    "task_index": tasks[instructions[0]],
                }
                if has_depth:
                    if r["depth_png"] is None and blank_depth is None:
                        from tracegen.forge.writer import encode_depth_png

                        blank_depth = encode_depth_png(np.zeros((height, width), np.float32))
                    values[DEPTH_KEY] = {"bytes": r["depth_png"] or blank_depth, "path": None}
                for key, value in values.items():
                    columns[key].append(value)
                stats.add_pixels(IMAGE_KEY, decode_png(r["image_png"]) / 255.0)  # LeRobot: RGB in [0, 1]
                if has_depth:
                    depth_mm = decode_png(values[DEPTH_KEY]["bytes"])
                    stats.add_pixels(DEPTH_KEY, depth_mm[..., None] * DEPTH_PNG_UNIT_M)  # metres
                for key in (UVZ_KEY, VALID_KEY, VISIBLE_KEY, HAS_DEPTH_KEY, K_KEY, QUERY_FRAME_KEY):
                    stats.add(key, np.atleast_1d(np.asarray(values[key], np.float64)))
                for key in ("timestamp", "frame_index", "episode_index", "index", "task_index"):
                    stats.add(key, np.atleast_1d(values[key]))
                index += 1
            length = index - start
            episode_rows.append(
                {
                    "episode_index": episode_index,
                    "tasks": ep_tasks,
                    "length": length,
                    "data/chunk_index": 0,
                    "data/file_index": 0,
                    "dataset_from_index": start,
                    "dataset_to_index": index,
                    f"videos/{IMAGE_KEY}/chunk_index": 0,
                    f"videos/{IMAGE_KEY}/file_index": 0,
                    f"videos/{IMAGE_KEY}/from_timestamp": start / fps,
                    f"videos/{IMAGE_KEY}/to_timestamp": index / fps,
                    "meta/episodes/chunk_index": 0,
                    "meta/episodes/file_index": 0,
                    "tracegen/episode_id": episode_id,
                }
            )
        if encoded != index:
            raise InputError(f"{src}: encoded {encoded} video frames for {index} samples")

        schema = pa.schema([pa.field(k, _arrow_type(feats[k])) for k in columns])
        data_rel = DATA_PATH.format(chunk_index=0, file_index=0)
        (tmp / data_rel).parent.mkdir(parents=True)
        pq.write_table(pa.Table.from_pydict(columns, schema=schema), tmp / data_rel)
        episodes_rel = EPISODES_PATH.format(chunk_index=0, file_index=0)
        (tmp / episodes_rel).parent.mkdir(parents=True)
        pq.write_table(pa.Table.from_pylist(episode_rows), tmp / episodes_rel)
        _write_tasks(tmp / TASKS_PATH, tasks)
        info = {
            "codebase_version": CODEBASE_VERSION,
            "robot_type": robot_type,
            "total_episodes": len(episodes),
            "total_frames": index,
            "total_tasks": len(tasks),
            "chunks_size": config.chunks_size,
            "data_files_size_in_mb": config.data_files_size_in_mb,
            "video_files_size_in_mb": config.video_files_size_in_mb,
            "fps": fps,
            "splits": {"train": f"0:{len(episodes)}"},
            "data_path": DATA_PATH,
            "video_path": VIDEO_PATH,
            "features": feats,
        }
        (tmp / "meta" / "info.json").write_text(json.dumps(info, indent=4) + "\n")
        (tmp / "meta" / "stats.json").write_text(json.dumps(stats.result(), allow_nan=False) + "\n")
        provenance = {
            "created_by": f"tracegen {tracegen.__version__}",
            "source_format": card.get("format"),
            "source_schema_version": card.get("schema_version"),
            "trace_spec": card.get("trace_spec"),
            "conventions": card.get("conventions"),
            "sources": card.get("sources"),
            "features": "docs/data-format.md §5 of tracegen",
        }
        (tmp / "meta" / "tracegen.json").write_text(json.dumps(provenance, indent=1) + "\n")
        tmp.rename(out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return ExportSummary(out, len(episodes), index, len(tasks), fps)


def _write_tasks(path: Path, tasks: dict[str, int]) -> None:
    """``meta/tasks.parquet``: column ``task_index``, index ``task`` (pandas metadata, as LeRobot reads)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.table(
        {"task_index": pa.array(list(tasks.values()), pa.int64()), "task": pa.array(list(tasks), pa.string())}
    )
    pandas_meta = {
        "index_columns": ["task"],
        "column_indexes": [
            {
                "name": None,
                "field_name": None,
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": None,
            }
        ],
        "columns": [
            {
                "name": "task_index",
                "field_name": "task_index",
                "pandas_type": "int64",
                "numpy_type": "int64",
                "metadata": None,
            },
            {
                "name": "task",
                "field_name": "task",
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": None,
            },
        ],
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.0",
    }
    table = table.replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()})
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, path)


# --------------------------------------------------------------------------- reading the traces back


def read_lerobot_traces(root: str | Path) -> Iterator[tuple[int, int, Any]]:
    """(episode_index, frame_index, Trace) of every frame of an exported dataset (tracegen features)."""
    import pyarrow.parquet as pq

    from tracegen.trace import Trace, TraceMeta

    root = Path(root)
    info = json.loads((root / "meta" / "info.json").read_text())
    if UVZ_KEY not in info.get("features", {}):
        raise InputError(f"{root}: LeRobot dataset without {UVZ_KEY} (not exported by tracegen)")
    for path in sorted((root / "data").glob("chunk-*/file-*.parquet")):
        for row in pq.read_table(path).to_pylist():
            meta_data = json.loads(row[META_KEY])
            poses = meta_data.get("extra", {}).pop("T_world_cam", None)
            K = np.asarray(row[K_KEY], np.float64)
            meta = TraceMeta.from_json(
                meta_data,
                K=None if np.isnan(K).all() else K,
                T_world_cam=None if poses is None else np.asarray(poses),
            )
            trace = Trace(
                uvz=np.asarray(row[UVZ_KEY], np.float32),
                valid=np.asarray(row[VALID_KEY], bool),
                visible=np.asarray(row[VISIBLE_KEY], bool),
                has_depth=bool(row[HAS_DEPTH_KEY]),
                meta=meta,
            )
            yield int(row["episode_index"]), int(row["frame_index"]), trace
