"""Helpers every source shares: image and depth file reading, depth units, sidecar metadata."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np

from tracegen import io, validate
from tracegen.errors import InputError
from tracegen.units import depth_unit_m

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".webp", ".tif", ".tiff")
VIDEO_SUFFIXES = (".mp4", ".webm", ".mov", ".mkv", ".avi", ".gif", ".m4v")


def parse_depth_unit(unit: str | float | None, where: str) -> float:
    """Metres per stored depth value (see :func:`tracegen.units.depth_unit_m`); a missing unit is an error."""
    if unit is None:
        raise InputError(
            f"{where}: depth unit not stated; pass depth_unit (mm, 0.1mm, m or metres per value)"
        )
    return depth_unit_m(unit, where)


def natural_key(path: Path) -> list[Any]:
    """Sort key that orders ``frame2`` before ``frame10``."""
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", path.name)]


def list_images(folder: Path) -> list[Path]:
    """Image files of ``folder`` in natural order."""
    if not folder.is_dir():
        return []
    return sorted((p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES), key=natural_key)


def read_rgb(path: Path) -> np.ndarray:
    """An image file as uint8 RGB (H, W, 3); grey and RGBA images are converted."""
    import cv2

    if not path.is_file():
        raise InputError(f"{path}: image file not found")
    data = np.fromfile(path, dtype=np.uint8)
    image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if image is None:
        raise InputError(f"{path}: cannot decode image (corrupt or not an image)")
    if image.dtype != np.uint8:
        image = (image / max(1, np.iinfo(image.dtype).max) * 255).astype(np.uint8)
    if image.ndim == 2:
        return cv2.cvtColor(image, cv2.COLOR_GRAY2RGB)
    if image.shape[2] == 4:
        return cv2.cvtColor(image, cv2.COLOR_BGRA2RGB)
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def read_depth_png(path: Path, unit_m: float, size: tuple[int, int] | None = None) -> np.ndarray:
    """A 16-bit depth PNG as float32 metres (0 = no measurement); checks the size (W, H) if given."""
    import cv2

    if not path.is_file():
        raise InputError(f"{path}: depth file not found")
    data = np.fromfile(path, dtype=np.uint8)
    raw = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if raw is None:
        raise InputError(f"{path}: cannot decode depth image")
    if raw.ndim != 2:
        raise InputError(f"{path}: depth must be a single-channel image, got shape {raw.shape}")
    if raw.dtype != np.uint16:
        raise InputError(f"{path}: depth must be a 16-bit PNG, got {raw.dtype}")
    if size is not None and (raw.shape[1], raw.shape[0]) != tuple(size):
        raise InputError(
            f"{path}: depth is {raw.shape[1]}x{raw.shape[0]} but the RGB frames are {size[0]}x{size[1]}"
        )
    return raw.astype(np.float32) * np.float32(unit_m)


def check_depth_plausible(depth_m: np.ndarray, depth_range_m: tuple[float, float], where: str) -> None:
    """Refuse depth whose median valid value lies outside ``depth_range_m`` (a wrong unit, usually);
    a frame without any valid pixel passes here (the per-window checks reject it)."""
    if np.any(np.isfinite(depth_m) & (depth_m > 0)):
        validate.depth_plausible(depth_m, where, depth_range_m)


def read_json(path: Path) -> Any:
    return io.read_json(path, "JSON")


def instructions_from_metadata(meta: dict[str, Any]) -> list[str]:
    """Human-written instructions in common metadata keys (tracegen, DROID, LeRobot, free-form)."""
    out: list[str] = []
    for key in (
        "instructions",
        "instruction",
        "language_instruction",
        "taskDescription",
        "task_description",
        "subtaskDescription",
        "tasks",
    ):
        value = meta.get(key)
        if isinstance(value, str) and value.strip():
            out.append(value.strip())
        elif isinstance(value, (list, tuple)):
            out.extend(str(v).strip() for v in value if isinstance(v, str) and v.strip())
    seen: set[str] = set()
    unique = []
    for text in out:
        norm = text.rstrip(".").lower()
        if norm not in seen:
            seen.add(norm)
            unique.append(text)
    return unique
