"""Every input TraceForge reads, turned into :class:`~tracegen.forge.episode.Episode` objects.

``discover(path)`` finds the episodes under a path (a video file, an image folder, an RGB-D or
simulation episode folder, a LeRobot dataset root, the authors' released layout, or a folder of any
of these) and returns picklable :class:`~tracegen.forge.episode.EpisodeRef` pointers;
``open_episode(ref)`` opens one lazily.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from tracegen.errors import InputError
from tracegen.forge.episode import Episode, EpisodeRef, safe_id
from tracegen.forge.sources.common import IMAGE_SUFFIXES, VIDEO_SUFFIXES, list_images
from tracegen.forge.sources.lerobot import is_lerobot_root, list_lerobot
from tracegen.forge.sources.released import is_released_episode
from tracegen.forge.sources.rgbd import is_rgbd_folder

KINDS = ("auto", "video", "images", "rgbd", "sim", "lerobot", "released")
MAX_SCAN_DEPTH = 3


def _opener(kind: str) -> Callable[[EpisodeRef], Episode]:
    if kind == "video":
        from tracegen.forge.sources.video import open_video

        return open_video
    if kind == "images":
        from tracegen.forge.sources.images import open_images

        return open_images
    if kind in ("rgbd", "sim"):
        from tracegen.forge.sources.rgbd import open_rgbd

        return open_rgbd
    if kind == "lerobot":
        from tracegen.forge.sources.lerobot import open_lerobot

        return open_lerobot
    raise InputError(
        f"source kind {kind!r}: cannot be opened as a frame stream (known: {', '.join(KINDS[1:])})"
    )


def open_episode(ref: EpisodeRef) -> Episode:
    """Open one episode (frames are read lazily)."""
    return _opener(ref.kind)(ref)


def detect_kind(path: Path) -> str | None:
    """The source kind of ``path`` itself, or None if it is a folder of episodes (or nothing known)."""
    if path.is_file():
        if path.suffix.lower() in VIDEO_SUFFIXES:
            return "video"
        return None
    if not path.is_dir():
        return None
    if is_lerobot_root(path):
        return "lerobot"
    if is_released_episode(path):
        return "released"
    if is_rgbd_folder(path):
        return "sim" if (path / "sim").is_dir() else "rgbd"
    if list_images(path) and not any(p.is_dir() for p in path.iterdir()):
        return "images"
    return None


def discover(
    path: str | Path,
    kind: str = "auto",
    source: str | None = None,
    options: dict[str, Any] | None = None,
) -> list[EpisodeRef]:
    """Episode pointers under ``path``. ``kind`` forces a source kind; ``source`` names the dataset
    (default: the path's name); ``options`` go to every episode (``depth_unit``, ``fps``,
    ``embodiment``, ``camera`` for LeRobot)."""
    path = Path(path)
    if kind not in KINDS:
        raise InputError(f"source kind {kind!r}: expected one of {', '.join(KINDS)}")
    if not path.exists():
        raise InputError(f"{path}: no such file or folder")
    options = dict(options or {})
    name = safe_id(source or (path.stem if path.is_file() else path.name))
    opts = tuple(sorted((k, v) for k, v in options.items() if v is not None and k != "camera"))

    if kind == "lerobot" or (kind == "auto" and is_lerobot_root(path)):
        camera = options.get("camera")
        return list_lerobot(path, name, camera=camera, **dict(opts))
    found = detect_kind(path) if kind == "auto" else kind
    if found is not None:
        if found == "video" and path.is_dir():
            raise InputError(f"{path}: a folder, not a video file")
        return [EpisodeRef(found, str(path), name, safe_id(path.stem if path.is_file() else path.name), opts)]

    refs: list[EpisodeRef] = []

    def scan(folder: Path, depth: int) -> None:
        for child in sorted(folder.iterdir()):
            if child.name.startswith("."):
                continue
            child_kind = detect_kind(child)
            rel = child.relative_to(path)
            episode = safe_id(str(rel.with_suffix("")) if child.is_file() else str(rel))
            if child_kind == "lerobot":
                refs.extend(
                    list_lerobot(child, safe_id(f"{name}.{rel}"), camera=options.get("camera"), **dict(opts))
                )
            elif child_kind is not None:
                refs.append(EpisodeRef(child_kind, str(child), name, episode, opts))
            elif child.is_dir() and depth < MAX_SCAN_DEPTH:
                scan(child, depth + 1)

    scan(path, 1)
    if not refs:
        raise InputError(
            f"{path}: no episodes found (videos {', '.join(VIDEO_SUFFIXES)}, image folders "
            f"{', '.join(IMAGE_SUFFIXES[:2])}..., RGB-D folders, LeRobot roots, released episodes)"
        )
    return refs


__all__ = ["KINDS", "detect_kind", "discover", "open_episode"]
