"""Shared validators: every verb checks poses, intrinsics, depth and config values the same way.

Each raises one :class:`InputError` (or :class:`ConfigError` for configs) whose message names the input
and the problem. The tolerances below are the only thresholds; callers pass the plausible depth range
from their config.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from tracegen.errors import ConfigError, InputError

RIGID_TOLERANCE = 1e-3
"""Largest |R^T R - I| entry, |det R - 1| and last-row deviation a rigid transform may have."""

PLAUSIBLE_DEPTH_M = (0.05, 20.0)
"""Default plausible range of a depth map's median valid value (metres); outside it the unit is wrong."""


def as_numbers(value: Any, name: str) -> np.ndarray:
    """A nested list of real numbers (not booleans, not strings) as float64, else one InputError."""

    def check(v: Any) -> None:
        if isinstance(v, (list, tuple)):
            for item in v:
                check(item)
        elif isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
            raise InputError(f"{name}: expected numbers, got {v!r}")

    if not isinstance(value, np.ndarray):
        check(value)
    try:
        out = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name}: expected a rectangular array of numbers") from None
    if value is not None and isinstance(value, np.ndarray) and value.dtype == bool:
        raise InputError(f"{name}: expected numbers, got booleans")
    return out


def rigid_transform(T: Any, name: str = "T") -> None:
    """(..., 4, 4), finite, last row (0, 0, 0, 1), rotation block orthonormal with det +1."""
    T = np.asarray(T.detach().cpu() if hasattr(T, "detach") else T, dtype=np.float64)
    if T.ndim < 2 or T.shape[-2:] != (4, 4):
        raise InputError(f"{name}: expected shape (..., 4, 4), got {T.shape}")
    if not np.isfinite(T).all():
        raise InputError(f"{name}: transform contains NaN or inf")
    R = T[..., :3, :3]
    det = np.linalg.det(R)
    if (np.abs(det) < RIGID_TOLERANCE).any():
        raise InputError(f"{name}: rotation block is singular (det = 0)")
    if (np.abs(det - 1.0) > RIGID_TOLERANCE).any():
        raise InputError(f"{name}: rotation block is not a proper rotation (det = {float(det.min()):.4g})")
    last = np.abs(T[..., 3, :] - np.array([0.0, 0.0, 0.0, 1.0])).max()
    if last > RIGID_TOLERANCE:
        raise InputError(f"{name}: last row must be [0, 0, 0, 1], got {T.reshape(-1, 4, 4)[0, 3].tolist()}")
    ortho = np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)).max()
    if ortho > RIGID_TOLERANCE:
        raise InputError(
            f"{name}: rotation block is not orthonormal (|R^T R - I| = {ortho:.3g}): not a rigid transform"
        )


def intrinsics_for_image(K: np.ndarray, width: int, height: int, name: str = "K") -> None:
    """K (3, 3) with positive focal lengths, no skew row errors, principal point inside the image."""
    from tracegen import geometry

    geometry.check_intrinsics(K, name=name)
    K = np.asarray(K, dtype=np.float64)
    if np.abs(K[..., 2, :] - np.array([0.0, 0.0, 1.0])).max() > RIGID_TOLERANCE or (
        np.abs(K[..., 1, 0]).max() > RIGID_TOLERANCE
    ):
        raise InputError(f"{name}: not a pinhole matrix (last row must be [0, 0, 1], K[1, 0] = 0)")
    cx, cy = K[..., 0, 2], K[..., 1, 2]
    if (cx < 0).any() or (cx > width).any() or (cy < 0).any() or (cy > height).any():
        raise InputError(
            f"{name}: principal point ({float(np.ravel(cx)[0]):.4g}, {float(np.ravel(cy)[0]):.4g}) lies "
            f"outside the {width}x{height} image; K does not belong to this image size"
        )


def depth_plausible(
    depth_m: np.ndarray, name: str = "depth", depth_range_m: tuple[float, float] = PLAUSIBLE_DEPTH_M
) -> None:
    """Some valid pixels, and a median valid depth inside ``depth_range_m`` (else: the unit is wrong)."""
    valid = depth_m[np.isfinite(depth_m) & (depth_m > 0)]
    if valid.size == 0:
        raise InputError(f"{name}: no valid depth pixel (all 0 / NaN)")
    median = float(np.median(valid))
    low, high = depth_range_m
    if not low <= median <= high:
        raise InputError(
            f"{name}: median depth {median:.4g} m is outside the plausible range [{low}, {high}] m; "
            "the depth unit is probably wrong (e.g. mm, 0.1mm)"
        )


# ----------------------------------------------------------------------------------------- configs

POSITIVE = "positive"
NONNEGATIVE = "nonnegative"
FRACTION = "fraction"
FINITE = "finite"
RULES = (POSITIVE, NONNEGATIVE, FRACTION, FINITE)
DEFAULT_KEY = "*"


def config_values(config: Any, where: str | None = None) -> None:
    """Every number of a dataclass config, nested ones included, is finite and within its range.

    Numbers (also inside tuples) must be finite; a class may declare more in ``RANGES``, a class-level
    mapping ``{field: "positive" | "nonnegative" | "fraction" | "finite"}`` whose key ``"*"`` sets the
    rule of the fields it does not name. Raises ConfigError naming the dotted key.
    """
    where = where or type(config).__name__
    ranges: Mapping[str, str] = getattr(type(config), "RANGES", {})
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        key = f"{where}.{f.name}"
        if dataclasses.is_dataclass(value):
            config_values(value, key)
            continue
        rule = ranges.get(f.name, ranges.get(DEFAULT_KEY, FINITE))
        if rule not in RULES:
            raise ConfigError(f"{key}: unknown range rule {rule!r}")
        items = value if isinstance(value, (tuple, list)) else [value]
        for item in items:
            _check_number(item, rule, key)


def _check_number(value: Any, rule: str, key: str) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return
    if not math.isfinite(value):
        raise ConfigError(f"{key}: expected a finite number, got {value}")
    if rule == POSITIVE and value <= 0:
        raise ConfigError(f"{key}: expected a value > 0, got {value}")
    if rule in (NONNEGATIVE, FRACTION) and value < 0:
        raise ConfigError(f"{key}: expected a value >= 0, got {value}")
    if rule == FRACTION and value > 1:
        raise ConfigError(f"{key}: expected a fraction in [0, 1], got {value}")
