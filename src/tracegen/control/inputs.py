"""Readers for the files users hand to ``tracegen predict`` / ``tracegen execute``: RGB images, depth maps
with a stated unit, intrinsics and poses as JSON, joint vectors. Each reader checks its input and raises
one :class:`InputError` naming the file and the problem; conversions to metres happen here, once.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from tracegen import geometry
from tracegen.errors import InputError
from tracegen.io import read_json
from tracegen.units import depth_unit_m
from tracegen.validate import as_numbers


def read_rgb(path: str | Path) -> np.ndarray:
    """An image file -> (H, W, 3) uint8 RGB (alpha dropped, greyscale expanded)."""
    from PIL import Image, UnidentifiedImageError

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: RGB image not found")
    try:
        with Image.open(path) as img:
            rgb = np.array(img.convert("RGB"))
    except (UnidentifiedImageError, OSError, ValueError) as err:
        raise InputError(f"{path}: not a readable image ({err})") from None
    return np.ascontiguousarray(rgb, dtype=np.uint8)


def read_depth(path: str | Path, unit: str | float | None) -> np.ndarray:
    """A depth map (16-bit PNG, or .npy of any numeric type) in ``unit`` -> (H, W) float32 metres.

    0 / NaN stay "no measurement". The unit is required: a depth map without one is ambiguous.
    """
    path = Path(path)
    if unit is None or unit == "":
        raise InputError(f"{path}: state the depth unit (--depth-unit m|mm|0.1mm|cm|<metres per unit>)")
    scale = depth_unit_m(unit)
    if not path.is_file():
        raise InputError(f"{path}: depth file not found")
    if path.suffix.lower() == ".npy":
        try:
            raw = np.load(path, allow_pickle=False)
        except (ValueError, OSError) as err:
            raise InputError(f"{path}: not a readable .npy array ({err})") from None
    elif path.suffix.lower() == ".png":
        from PIL import Image, UnidentifiedImageError

        try:
            with Image.open(path) as img:
                raw = np.asarray(img)
        except (UnidentifiedImageError, OSError, ValueError) as err:
            raise InputError(f"{path}: not a readable PNG ({err})") from None
        if raw.dtype == np.uint8:
            raise InputError(
                f"{path}: 8-bit depth PNG (256 levels is not a depth map; save depth as 16-bit PNG or .npy)"
            )
    else:
        raise InputError(f"{path}: depth must be a .png (16-bit) or .npy file")
    raw = np.squeeze(raw)
    if raw.ndim != 2 or not np.issubdtype(raw.dtype, np.number):
        raise InputError(
            f"{path}: expected a single-channel (H, W) depth map, got shape {raw.shape} {raw.dtype}"
        )
    depth = raw.astype(np.float64) * scale
    if np.isinf(depth).any() or (np.nan_to_num(depth) < 0).any():
        raise InputError(f"{path}: depth has inf or negative values")
    return np.nan_to_num(depth, nan=0.0).astype(np.float32)


def _read_json(path: str | Path, what: str) -> Any:
    return read_json(path, what)


def read_intrinsics(path: str | Path) -> np.ndarray:
    """K (3, 3) from JSON: ``{"K": [[...], ...]}``, ``{"fx", "fy", "cx", "cy"}``, a 3x3 list or 9 numbers."""
    data = _read_json(path, "intrinsics")
    try:
        if isinstance(data, dict) and "K" in data:
            K = as_numbers(data["K"], f"{path}: K").reshape(3, 3)
        elif isinstance(data, dict) and {"fx", "fy", "cx", "cy"} <= set(data):
            fx, fy, cx, cy = as_numbers([data[k] for k in ("fx", "fy", "cx", "cy")], f"{path}: fx/fy/cx/cy")
            K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        else:
            K = as_numbers(data, f"{path}: K").reshape(3, 3)
    except InputError:
        raise
    except (TypeError, ValueError):
        raise InputError(
            f"{path}: intrinsics must be {{'K': 3x3}}, {{'fx', 'fy', 'cx', 'cy'}}, a 3x3 list or 9 numbers"
        ) from None
    geometry.check_intrinsics(K, name=f"{path}")
    return K


def read_transform(path: str | Path, name: str = "T_base_cam") -> np.ndarray:
    """A (4, 4) rigid transform from JSON: ``{"T_base_cam": 4x4}`` (the given ``name``), ``{"matrix": ...}``,
    or a bare 4x4 list."""
    data = _read_json(path, name)
    if isinstance(data, dict):
        key = name if name in data else "matrix" if "matrix" in data else None
        if key is None:
            raise InputError(f"{path}: expected a key {name!r} (or 'matrix') holding a 4x4 matrix")
        data = data[key]
    try:
        T = as_numbers(data, f"{path}: {name}").reshape(4, 4)
    except InputError:
        raise
    except (TypeError, ValueError):
        raise InputError(f"{path}: {name} must be a 4x4 matrix") from None
    geometry.check_transform(T, name=f"{path}")
    return T


def parse_vector(text: str, size: int, name: str) -> np.ndarray:
    """``"0.1,0.2,..."`` or a JSON file holding a list -> (size,) float64."""
    path = Path(text)
    if path.suffix == ".json" or path.is_file():
        values = _read_json(path, name)
        if isinstance(values, dict):
            values = values.get(name, values.get("q"))
    else:
        values = [v for v in text.replace(" ", "").split(",") if v]
    try:
        vec = np.asarray(values, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise InputError(f"{name}: expected {size} numbers, got {text!r}") from None
    if vec.shape != (size,) or not np.isfinite(vec).all():
        raise InputError(f"{name}: expected {size} finite numbers, got {vec.size}")
    return vec


def check_depth_matches(depth: np.ndarray, width: int, height: int, name: str = "depth") -> None:
    """Raise unless ``depth`` is (height, width)."""
    if depth.shape != (height, width):
        raise InputError(
            f"{name}: size {depth.shape[1]}x{depth.shape[0]} differs from the image's {width}x{height}"
        )
