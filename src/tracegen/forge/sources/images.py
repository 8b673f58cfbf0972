"""Folders of image frames (png/jpg/...), read one at a time in natural file order."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

from tracegen.errors import InputError
from tracegen.forge.episode import Episode, EpisodeRef, Frame
from tracegen.forge.sources.common import instructions_from_metadata, list_images, read_json, read_rgb

DEFAULT_FPS = 10.0


def open_images(ref: EpisodeRef) -> Episode:
    folder = Path(ref.path)
    files = list_images(folder)
    if not files:
        raise InputError(f"{folder}: no image frames found")
    first = read_rgb(files[0])
    size = (first.shape[1], first.shape[0])
    meta = {}
    for name in ("meta.json", "information.json"):
        if (folder / name).is_file() and isinstance(data := read_json(folder / name), dict):
            meta = data
            break
    fps = float(ref.option("fps") or meta.get("fps") or DEFAULT_FPS)

    def reader() -> Iterator[Frame]:
        for index, path in enumerate(files):
            rgb = read_rgb(path)
            if (rgb.shape[1], rgb.shape[0]) != size:
                raise InputError(
                    f"{path}: frame is {rgb.shape[1]}x{rgb.shape[0]}, expected {size[0]}x{size[1]}"
                )
            yield Frame(index=index, rgb=rgb)

    return Episode(
        episode_id=ref.episode_id,
        source=ref.source,
        kind="images",
        fps=fps,
        image_size=size,
        num_frames=len(files),
        has_depth=False,
        reader=reader,
        embodiment=str(ref.option("embodiment") or meta.get("embodiment", "")),
        instructions=instructions_from_metadata(meta),
        metadata={"path": str(folder), "task": meta.get("task", "")},
    )
