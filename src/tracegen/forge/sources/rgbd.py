"""RGB-D episode folders: the ``tracegen.rgbd`` layout (docs/data-format.md §2, what the simulator
writes), generic ``rgb/`` + ``depth/`` folders with a stated depth unit, and single RGB-D frames
(``rgb.png`` + ``depth.png`` + ``intrinsics.json``).

Depth is converted to float32 metres here, once; depth of the wrong size, an unknown unit or an
implausible median depth (the usual sign of a wrong unit) raise a one-line :class:`InputError`.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from tracegen import geometry
from tracegen.errors import InputError
from tracegen.forge.config import DepthPoseConfig
from tracegen.forge.episode import Episode, EpisodeRef, Event, Frame
from tracegen.forge.sources.common import (
    check_depth_plausible,
    instructions_from_metadata,
    list_images,
    parse_depth_unit,
    read_depth_png,
    read_json,
    read_rgb,
)
from tracegen.io import open_npz

RGBD_FORMAT = "tracegen.rgbd"
RGBD_VERSION = 1
DEFAULT_FPS = 10.0


def is_rgbd_folder(folder: Path) -> bool:
    return (folder / "rgb").is_dir() or ((folder / "rgb.png").is_file() and (folder / "depth.png").is_file())


def find_intrinsics(data: Any) -> np.ndarray | None:
    """A 3x3 K from common JSON layouts: ``K``, ``{fx, fy, cx|ppx, cy|ppy}``, nested (colour preferred)."""
    if isinstance(data, dict):
        if "K" in data:
            K = np.asarray(data["K"], dtype=np.float64)
            if K.shape == (3, 3):
                return K
        if "fx" in data and "fy" in data:
            cx = data.get("cx", data.get("ppx"))
            cy = data.get("cy", data.get("ppy"))
            if cx is not None and cy is not None:
                return geometry.intrinsics_matrix(float(data["fx"]), float(data["fy"]), float(cx), float(cy))
        keys = sorted(data, key=lambda k: 0 if "color" in str(k).lower() or "colour" in str(k).lower() else 1)
        for key in keys:
            found = find_intrinsics(data[key])
            if found is not None:
                return found
    return None


def find_depth_scale(data: Any) -> float | None:
    """A ``depth_scale`` / ``depth_unit_m`` value anywhere in a JSON tree (metres per value)."""
    if isinstance(data, dict):
        for key in ("depth_unit_m", "depth_scale"):
            if isinstance(data.get(key), (int, float)):
                return float(data[key])
        for value in data.values():
            found = find_depth_scale(value)
            if found is not None:
                return found
    return None


def _load_cameras(path: Path, num_frames: int) -> tuple[np.ndarray | None, np.ndarray | None]:
    if not path.is_file():
        return None, None
    with open_npz(path, "cameras") as data:
        K = np.asarray(data["K"], dtype=np.float64) if "K" in data.files else None
        T = np.asarray(data["T_world_cam"], dtype=np.float64) if "T_world_cam" in data.files else None
    if K is not None:
        if K.shape == (3, 3):
            K = np.repeat(K[None], num_frames, axis=0)
        if K.shape != (num_frames, 3, 3):
            raise InputError(f"{path}: K must be (T, 3, 3) with T = {num_frames} frames, got {K.shape}")
        geometry.check_intrinsics(K, name=f"{path}: K")
    if T is not None:
        if T.shape != (num_frames, 4, 4):
            raise InputError(f"{path}: T_world_cam must be (T, 4, 4) with T = {num_frames}, got {T.shape}")
        geometry.check_transform(T, name=f"{path}: T_world_cam")
    return K, T


def _load_robot(path: Path, num_frames: int) -> np.ndarray | None:
    """``robot.npz``'s ``tcp_world`` (T, 3) metres (the end-effector in the cameras' world), or None."""
    if not path.is_file():
        return None
    with open_npz(path, "robot state") as data:
        if "tcp_world" not in data.files:
            return None
        tcp = np.asarray(data["tcp_world"], dtype=np.float64)
    if tcp.shape != (num_frames, 3) or not np.isfinite(tcp).all():
        raise InputError(f"{path}: tcp_world must be finite (T, 3) with T = {num_frames}, got {tcp.shape}")
    return tcp


def open_rgbd(ref: EpisodeRef) -> Episode:
    folder = Path(ref.path)
    if not folder.is_dir():
        raise InputError(f"{folder}: RGB-D episode folder not found")
    meta: dict[str, Any] = {}
    if (folder / "meta.json").is_file():
        meta = read_json(folder / "meta.json")
        if not isinstance(meta, dict):
            raise InputError(f"{folder / 'meta.json'}: expected a JSON object")
        if meta.get("format", RGBD_FORMAT) != RGBD_FORMAT:
            raise InputError(f"{folder / 'meta.json'}: format {meta.get('format')!r} is not {RGBD_FORMAT!r}")
        if int(meta.get("version", RGBD_VERSION)) > RGBD_VERSION:
            raise InputError(
                f"{folder / 'meta.json'}: version {meta['version']} is newer than supported ({RGBD_VERSION})"
            )
    single = not (folder / "rgb").is_dir()
    if single:
        rgb_files = [folder / "rgb.png"]
        depth_files = [folder / "depth.png"]
    else:
        rgb_files = list_images(folder / "rgb")
        depth_files = list_images(folder / "depth") if (folder / "depth").is_dir() else []
    if not rgb_files or not rgb_files[0].is_file():
        raise InputError(f"{folder}: no RGB frames found (expected rgb/*.png or rgb.png)")
    if depth_files and len(depth_files) != len(rgb_files):
        raise InputError(f"{folder}: {len(rgb_files)} RGB frames but {len(depth_files)} depth frames")
    side = {}
    for name in ("intrinsics.json", "camera.json"):
        if (folder / name).is_file():
            side = read_json(folder / name)
            break
    unit_source = ref.option("depth_unit") or meta.get("depth_unit_m") or find_depth_scale(side)
    unit_m = parse_depth_unit(unit_source, str(folder)) if depth_files else None

    first = read_rgb(rgb_files[0])
    size = (first.shape[1], first.shape[0])
    w = int(meta.get("width", size[0]))
    h = int(meta.get("height", size[1]))
    if (w, h) != size:
        raise InputError(f"{folder}: meta.json says {w}x{h} but rgb frames are {size[0]}x{size[1]}")
    num = len(rgb_files)
    if "num_frames" in meta and int(meta["num_frames"]) != num:
        raise InputError(f"{folder}: meta.json says {meta['num_frames']} frames but rgb/ holds {num}")
    K_all, T_all = _load_cameras(folder / "cameras.npz", num)
    tcp_all = _load_robot(folder / "robot.npz", num) if T_all is not None else None
    if K_all is None:
        K_side = find_intrinsics(side)
        if K_side is not None:
            K_all = np.repeat(K_side[None], num, axis=0)
    if depth_files:
        check_depth_plausible(
            read_depth_png(depth_files[0], unit_m, size),
            tuple(ref.option("depth_range_m") or DepthPoseConfig.depth_range_m),
            str(depth_files[0]),
        )

    def reader() -> Iterator[Frame]:
        for index, rgb_path in enumerate(rgb_files):
            rgb = read_rgb(rgb_path)
            if (rgb.shape[1], rgb.shape[0]) != size:
                raise InputError(
                    f"{rgb_path}: frame is {rgb.shape[1]}x{rgb.shape[0]}, expected {size[0]}x{size[1]}"
                )
            depth = read_depth_png(depth_files[index], unit_m, size) if depth_files else None
            yield Frame(
                index=index,
                rgb=rgb,
                depth=depth,
                K=None if K_all is None else K_all[index],
                T_world_cam=None if T_all is None else T_all[index],
                ee_world=None if tcp_all is None else tcp_all[index],
            )

    events = [_event(e, folder) for e in meta.get("events", [])]
    is_sim = meta.get("source") == "sim" or (folder / "sim").is_dir()
    return Episode(
        episode_id=ref.episode_id,
        source=ref.source,
        kind="sim" if is_sim else "rgbd",
        fps=float(ref.option("fps") or meta.get("fps") or DEFAULT_FPS),
        image_size=size,
        num_frames=num,
        has_depth=bool(depth_files),
        reader=reader,
        embodiment=str(ref.option("embodiment") or meta.get("embodiment", "")),
        instructions=instructions_from_metadata(meta),
        events=events,
        metadata={
            "path": str(folder),
            "task": meta.get("task", ""),
            "camera": meta.get("camera", ""),
            "depth_unit_m": unit_m,
            **{k: v for k, v in meta.items() if k in ("seed", "success", "source")},
        },
        has_intrinsics=K_all is not None,
        has_poses=T_all is not None,
    )


def _event(entry: Any, folder: Path) -> Event:
    """One ``meta.json`` event: ``{"label", "start", "end"}`` and optionally ``"instructions"`` (strings)."""
    if not isinstance(entry, dict) or "start" not in entry or "end" not in entry:
        raise InputError(f"{folder / 'meta.json'}: events: expected {{'label', 'start', 'end'}} objects")
    said = entry.get("instructions", [])
    if isinstance(said, str):
        said = [said]
    if not isinstance(said, list) or not all(isinstance(t, str) for t in said):
        raise InputError(
            f"{folder / 'meta.json'}: event {entry.get('label', '')!r}: instructions must be strings"
        )
    texts = tuple(t.strip() for t in said if t.strip())
    try:
        start, end = int(entry["start"]), int(entry["end"])
    except (TypeError, ValueError):
        raise InputError(
            f"{folder / 'meta.json'}: event {entry.get('label', '')!r}: start and end must be frame numbers"
        ) from None
    return Event(str(entry.get("label", "")), start, end, texts)
