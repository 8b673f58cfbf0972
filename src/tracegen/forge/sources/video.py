"""Video files (mp4, webm, mov, mkv, avi, gif) decoded with PyAV, streamed frame by frame."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

from tracegen.errors import InputError
from tracegen.forge.episode import Episode, EpisodeRef, Frame
from tracegen.forge.sources.common import instructions_from_metadata, read_json

DEFAULT_FPS = 30.0
"""Used when a container states no frame rate."""


def _av_error_types() -> tuple[type[BaseException], ...]:
    import av

    return (av.error.FFmpegError, EOFError, ValueError, OSError)


def probe_video(path: Path) -> tuple[float, tuple[int, int], int | None]:
    """(fps, (W, H), frame count or None) of the first video stream; raises a one-line InputError."""
    import av

    if not path.is_file():
        raise InputError(f"{path}: video file not found")
    if path.stat().st_size == 0:
        raise InputError(f"{path}: video file is empty (0 bytes)")
    try:
        with av.open(str(path)) as container:
            streams = container.streams.video
            if not streams:
                raise InputError(f"{path}: no video stream in the file")
            stream = streams[0]
            rate = stream.average_rate or stream.guessed_rate or stream.base_rate
            fps = float(rate) if rate else DEFAULT_FPS
            width, height = stream.codec_context.width, stream.codec_context.height
            frames = int(stream.frames) or None
    except _av_error_types() as err:
        if isinstance(err, InputError):
            raise
        raise InputError(f"{path}: cannot open video ({type(err).__name__}: {err})") from None
    if not width or not height:
        raise InputError(f"{path}: video stream has no frame size (corrupt header)")
    return fps, (int(width), int(height)), frames


def decode_frames(path: Path) -> Iterator[np.ndarray]:
    """RGB frames (H, W, 3) uint8 of the first video stream, decoded one at a time.

    A video that yields no frame at all, or fails mid-stream (truncated or corrupt), raises
    :class:`InputError`.
    """
    import av

    count = 0
    try:
        with av.open(str(path)) as container:
            stream = container.streams.video[0]
            stream.thread_type = "AUTO"
            for frame in container.decode(stream):
                yield frame.to_ndarray(format="rgb24")
                count += 1
    except _av_error_types() as err:
        raise InputError(
            f"{path}: video decoding failed after {count} frame(s) ({type(err).__name__}: {err})"
        ) from None
    if count == 0:
        raise InputError(f"{path}: video has no decodable frames (zero-length or corrupt)")


def sidecar_metadata(path: Path) -> dict:
    """Metadata beside a video: ``<stem>.json`` or the folder's ``information.json``/``meta.json``."""
    for candidate in (path.with_suffix(".json"), path.parent / "information.json", path.parent / "meta.json"):
        if candidate.is_file():
            data = read_json(candidate)
            if isinstance(data, dict):
                return data
    return {}


def open_video(ref: EpisodeRef) -> Episode:
    path = Path(ref.path)
    fps, size, frames = probe_video(path)
    meta = sidecar_metadata(path)
    fps = float(ref.option("fps") or fps)

    def reader() -> Iterator[Frame]:
        for index, rgb in enumerate(decode_frames(path)):
            yield Frame(index=index, rgb=rgb)

    return Episode(
        episode_id=ref.episode_id,
        source=ref.source,
        kind="video",
        fps=fps,
        image_size=size,
        num_frames=frames,
        has_depth=False,
        reader=reader,
        embodiment=str(
            ref.option("embodiment") or meta.get("embodiment") or meta.get("robotEmbodiment") or ""
        ),
        instructions=instructions_from_metadata(meta),
        metadata={
            "path": str(path),
            "sidecar": {k: v for k, v in meta.items() if isinstance(v, (str, int, float))},
        },
    )
