"""Local LeRobot datasets (v3.0: Parquet metadata + concatenated MP4s; v2.x: one MP4 per episode).

Read directly with pyarrow and PyAV (the ``lerobot`` package is not needed). In v3.0 many episodes
share one MP4; an episode's frames are the span ``[from_timestamp, to_timestamp)`` of its file,
given in ``meta/episodes/*/*.parquet``.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from tracegen.errors import InputError
from tracegen.forge.episode import Episode, EpisodeRef, Frame
from tracegen.forge.sources.common import read_json


def is_lerobot_root(folder: Path) -> bool:
    return (folder / "meta" / "info.json").is_file()


def _info(root: Path) -> dict[str, Any]:
    info = read_json(root / "meta" / "info.json")
    if not isinstance(info, dict) or "fps" not in info:
        raise InputError(f"{root / 'meta' / 'info.json'}: not a LeRobot info.json (no fps)")
    return info


def video_keys(info: dict[str, Any]) -> list[str]:
    return [
        k for k, v in info.get("features", {}).items() if isinstance(v, dict) and v.get("dtype") == "video"
    ]


def _major_version(info: dict[str, Any]) -> int:
    text = str(info.get("codebase_version", "v3.0")).lstrip("v")
    try:
        return int(text.split(".")[0])
    except ValueError:
        return 3


def _episode_rows(root: Path, info: dict[str, Any]) -> list[dict[str, Any]]:
    """One dict per episode from ``meta/episodes`` (v3 Parquet) or ``meta/episodes.jsonl`` (v2)."""
    if _major_version(info) >= 3:
        import pyarrow.parquet as pq

        files = sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
        if not files:
            raise InputError(f"{root}: LeRobot v3 dataset without meta/episodes/*/*.parquet")
        rows: list[dict[str, Any]] = []
        for file in files:
            try:
                rows.extend(pq.read_table(file).to_pylist())
            except OSError as err:
                raise InputError(f"{file}: cannot read Parquet ({err})") from None
        return rows
    path = root / "meta" / "episodes.jsonl"
    if not path.is_file():
        raise InputError(f"{root}: LeRobot v2 dataset without meta/episodes.jsonl")
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def list_lerobot(root: Path, source: str, camera: str | None = None, **options: Any) -> list[EpisodeRef]:
    """An :class:`EpisodeRef` per episode for one camera (``camera`` or the first video key)."""
    info = _info(root)
    keys = video_keys(info)
    if not keys:
        raise InputError(
            f"{root}: LeRobot dataset has no video features (image-only datasets are not supported)"
        )
    key = camera or keys[0]
    if key not in keys:
        raise InputError(f"{root}: camera {key!r} not in the dataset's video keys {keys}")
    refs = []
    for row in _episode_rows(root, info):
        index = int(row["episode_index"])
        opts = {"episode_index": index, "camera": key, **options}
        refs.append(
            EpisodeRef("lerobot", str(root), source, f"episode_{index:06d}", tuple(sorted(opts.items())))
        )
    return refs


def _video_path(
    root: Path, info: dict[str, Any], row: dict[str, Any], key: str
) -> tuple[Path, float, float | None]:
    """(mp4 path, start time s, end time s or None) of one episode's camera stream."""
    template = info.get("video_path")
    if not template:
        raise InputError(f"{root}: info.json has no video_path template")
    if _major_version(info) >= 3:
        chunk = row.get(f"videos/{key}/chunk_index")
        file = row.get(f"videos/{key}/file_index")
        if chunk is None or file is None:
            raise InputError(f"{root}: episode {row['episode_index']} lists no video file for {key!r}")
        rel = template.format(video_key=key, chunk_index=int(chunk), file_index=int(file))
        start = float(row.get(f"videos/{key}/from_timestamp", 0.0))
        end = row.get(f"videos/{key}/to_timestamp")
        return root / rel, start, None if end is None else float(end)
    chunk = int(row["episode_index"]) // int(info.get("chunks_size", 1000))
    rel = template.format(video_key=key, episode_chunk=chunk, episode_index=int(row["episode_index"]))
    return root / rel, 0.0, None


def _decode_span(path: Path, start: float, end: float | None, fps: float) -> Iterator[Any]:
    import av

    from tracegen.forge.sources.video import _av_error_types

    half = 0.5 / fps
    count = 0
    try:
        with av.open(str(path)) as container:
            stream = container.streams.video[0]
            if start > 0 and stream.time_base:
                container.seek(int(max(0.0, start - 1.0) / stream.time_base), stream=stream, backward=True)
            for frame in container.decode(stream):
                t = float(frame.time) if frame.time is not None else count / fps
                if t < start - half:
                    continue
                if end is not None and t >= end - half:
                    break
                yield frame.to_ndarray(format="rgb24")
                count += 1
    except _av_error_types() as err:
        raise InputError(f"{path}: video decoding failed ({type(err).__name__}: {err})") from None
    if count == 0:
        raise InputError(f"{path}: no frames in [{start:.3f}, {end}) s")


def open_lerobot(ref: EpisodeRef) -> Episode:
    root = Path(ref.path)
    info = _info(root)
    index = int(ref.option("episode_index"))
    key = str(ref.option("camera"))
    rows = [r for r in _episode_rows(root, info) if int(r["episode_index"]) == index]
    if not rows:
        raise InputError(f"{root}: episode {index} not found")
    row = rows[0]
    path, start, end = _video_path(root, info, row, key)
    if not path.is_file():
        raise InputError(f"{path}: video file of episode {index} not found")
    fps = float(info.get("features", {}).get(key, {}).get("info", {}).get("video.fps") or info["fps"])
    feature = info["features"][key]
    shape = feature.get("shape", [0, 0, 0])
    names = [str(n) for n in (feature.get("names") or [])]
    if names[:1] in (["c"], ["channel"], ["channels"]):
        height, width = int(shape[1]), int(shape[2])
    else:
        height, width = int(shape[0]), int(shape[1])
    vinfo = feature.get("info", {})
    width = int(vinfo.get("video.width", width))
    height = int(vinfo.get("video.height", height))
    tasks = row.get("tasks") or []
    if isinstance(tasks, str):
        tasks = [tasks]
    length = row.get("length")

    def reader() -> Iterator[Frame]:
        for i, rgb in enumerate(_decode_span(path, start, end, fps)):
            yield Frame(index=i, rgb=rgb)

    return Episode(
        episode_id=ref.episode_id,
        source=ref.source,
        kind="lerobot",
        fps=fps,
        image_size=(width, height),
        num_frames=int(length) if length is not None else None,
        has_depth=False,
        reader=reader,
        embodiment=str(ref.option("embodiment") or info.get("robot_type") or ""),
        instructions=[str(t) for t in tasks if str(t).strip()],
        metadata={"path": str(root), "episode_index": index, "camera": key, "video": str(path)},
    )
