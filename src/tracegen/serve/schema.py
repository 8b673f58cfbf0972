"""Request schemas of ``predict`` and ``plan``: a decoded body -> a checked, typed request.

Every problem raises :class:`~tracegen.serve.wire.WireError` with one line naming the field and the HTTP
status: 422 for a missing, unknown or malformed field, 413 for an oversized image. Depth arrives in a
stated unit and leaves in metres (0 / NaN pixels = no measurement, as everywhere in tracegen).
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from tracegen import geometry
from tracegen.control.config import CONTROL_PRESETS
from tracegen.errors import InputError
from tracegen.serve.config import Limits
from tracegen.serve.wire import WireError, decode_array, decode_file
from tracegen.units import depth_unit_m

SAMPLERS = ("euler", "heun")
MAX_SEED = 2**63 - 1

PREDICT_FIELDS = {
    "rgb": "(H, W, 3) uint8 array or {'file': PNG/JPEG bytes}",
    "instruction": "non-empty string",
    "depth": "(H, W) array or {'file': 16-bit PNG bytes}, in depth_unit (optional)",
    "depth_unit": "m, mm, 0.1mm, cm or metres per value (required with depth)",
    "K": "(3, 3) intrinsics in pixels (required with depth)",
    "samples": "traces to sample, default 1",
    "steps": "sampler steps, default: the checkpoint's",
    "sampler": "euler or heun, default: the checkpoint's",
    "guidance": "classifier-free guidance scale, default: the checkpoint's",
    "seed": "integer seed of the sampling noise, default 0",
}
PLAN_FIELDS = {
    **PREDICT_FIELDS,
    "T_base_cam": "(4, 4) camera -> robot base transform",
    "q": "(n,) joint angles in radians at the query frame (optional: else the home pose)",
    "opening": "gripper opening in [0, 1] at the query frame, default 1",
    "control": "control preset (default, tiny), default 'default'",
    "control_overrides": "list of 'section.field=value' control overrides",
}


@dataclass(frozen=True)
class PredictRequest:
    """A checked prediction request: rgb (H, W, 3) uint8, depth (H, W) float32 metres or None,
    K (3, 3) float64 or None; None sampling fields mean the checkpoint's defaults."""

    rgb: np.ndarray
    instruction: str
    depth: np.ndarray | None = None
    K: np.ndarray | None = None
    samples: int = 1
    steps: int | None = None
    sampler: str | None = None
    guidance: float | None = None
    seed: int = 0

    @property
    def batch_key(self) -> tuple[Any, ...]:
        """Requests with equal keys can share one model call."""
        h, w = self.rgb.shape[:2]
        return (h, w, self.depth is not None, self.samples, self.steps, self.sampler, self.guidance)


@dataclass(frozen=True)
class PlanRequest:
    """A prediction plus what planning needs: T_base_cam (4, 4), q (n,) or None, opening in [0, 1]."""

    predict: PredictRequest
    T_base_cam: np.ndarray
    q: np.ndarray | None = None
    opening: float = 1.0
    control: str = "default"
    control_overrides: tuple[str, ...] = ()


def _check_fields(body: dict[str, Any], known: dict[str, str]) -> None:
    unknown = sorted(set(body) - set(known))
    if unknown:
        raise WireError(unknown[0], f"unknown field (known: {', '.join(known)})")


def _int(body: dict[str, Any], name: str, default: int | None, low: int, high: int) -> int | None:
    value = body.get(name)
    if value is None:
        return default
    if isinstance(value, bool) or not isinstance(value, int):
        raise WireError(name, f"expected an integer, got {type(value).__name__}")
    if not low <= value <= high:
        raise WireError(name, f"expected {low} <= {name} <= {high}, got {value}")
    return value


def _float(body: dict[str, Any], name: str, default: float | None, low: float, high: float) -> float | None:
    value = body.get(name)
    if value is None:
        return default
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise WireError(name, f"expected a number, got {type(value).__name__}")
    if not (math.isfinite(value) and low <= value <= high):
        raise WireError(name, f"expected a finite number in [{low}, {high}], got {value}")
    return float(value)


def _image_file(value: Any, field: str, limits: Limits) -> np.ndarray:
    from PIL import Image, UnidentifiedImageError

    data = decode_file(value, field)
    try:
        with Image.open(io.BytesIO(data)) as img:
            w, h = img.size  # read from the header, before any pixel is decoded
            _check_size(w, h, field, limits)
            return np.asarray(img.convert("RGB") if field == "rgb" else img)
    except (UnidentifiedImageError, OSError, Image.DecompressionBombError) as err:
        raise WireError(field, f"not a readable image file ({err.__class__.__name__})") from None


def _check_size(w: int, h: int, field: str, limits: Limits) -> None:
    if w * h > limits.max_image_pixels:
        raise WireError(field, f"{w}x{h} has more than {limits.max_image_pixels} pixels", 413)
    if min(w, h) < limits.min_image_side:
        raise WireError(field, f"{w}x{h}: both sides must be at least {limits.min_image_side} pixels")


def _rgb(body: dict[str, Any], limits: Limits) -> np.ndarray:
    if "rgb" not in body:
        raise WireError("rgb", "missing (an (H, W, 3) uint8 array or {'file': PNG bytes})")
    value = body["rgb"]
    if isinstance(value, dict) and "file" in value:
        rgb = _image_file(value, "rgb", limits)
    else:
        if isinstance(value, dict) and isinstance(value.get("shape"), list) and len(value["shape"]) == 3:
            h, w = value["shape"][:2]
            if isinstance(h, int) and isinstance(w, int):
                _check_size(w, h, "rgb", limits)
        rgb = decode_array(value, "rgb", max_bytes=3 * limits.max_image_pixels)
        if rgb.dtype != np.uint8:
            raise WireError("rgb", f"expected dtype uint8, got {rgb.dtype}")
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise WireError("rgb", f"expected shape (H, W, 3), got {tuple(rgb.shape)}")
    _check_size(rgb.shape[1], rgb.shape[0], "rgb", limits)
    return np.ascontiguousarray(rgb)


def _depth(body: dict[str, Any], rgb: np.ndarray, limits: Limits) -> np.ndarray | None:
    value = body.get("depth")
    unit = body.get("depth_unit")
    if value is None:
        if unit is not None:
            raise WireError("depth_unit", "given without depth")
        return None
    if unit is None or unit == "":
        raise WireError(
            "depth_unit", "missing: state the unit of depth (m, mm, 0.1mm, cm or metres per value)"
        )
    if isinstance(unit, bool) or not isinstance(unit, str | int | float):
        raise WireError("depth_unit", f"expected a name or a number, got {type(unit).__name__}")
    try:
        scale = depth_unit_m(unit, where="depth_unit")
    except InputError as err:
        raise WireError("", str(err)) from None
    if isinstance(value, dict) and "file" in value:
        raw = _image_file(value, "depth", limits)
    else:
        raw = decode_array(value, "depth", max_bytes=8 * limits.max_image_pixels)
    h, w = rgb.shape[:2]
    if raw.shape != (h, w):
        raise WireError("depth", f"expected shape {(h, w)} to match rgb, got {tuple(raw.shape)}")
    if raw.dtype == np.bool_:
        raise WireError("depth", "expected a numeric dtype, got bool")
    depth = raw.astype(np.float64) * scale
    if np.isinf(depth).any() or (np.nan_to_num(depth) < 0).any():
        raise WireError("depth", "inf or negative values (0 or NaN mean no measurement)")
    depth = np.nan_to_num(depth, nan=0.0).astype(np.float32)
    if not (depth > 0).any():
        raise WireError("depth", "no valid pixel (all 0 / NaN); leave depth out for a 2D prediction")
    return depth


def _matrix(body: dict[str, Any], name: str, rows: int, cols: int) -> np.ndarray:
    m = decode_array(body[name], name, max_bytes=8 * rows * cols).astype(np.float64)
    if m.shape != (rows, cols):
        raise WireError(name, f"expected shape ({rows}, {cols}), got {tuple(m.shape)}")
    if not np.isfinite(m).all():
        raise WireError(name, "contains NaN or inf")
    return m


def parse_predict(
    body: dict[str, Any], limits: Limits, known: dict[str, str] = PREDICT_FIELDS
) -> PredictRequest:
    """Check a ``predict`` body (see :data:`PREDICT_FIELDS`)."""
    _check_fields(body, known)
    rgb = _rgb(body, limits)
    instruction = body.get("instruction")
    if not isinstance(instruction, str) or not instruction.strip():
        raise WireError("instruction", "missing or empty (a non-empty string)")
    if len(instruction) > limits.max_instruction_chars:
        raise WireError("instruction", f"longer than {limits.max_instruction_chars} characters")
    depth = _depth(body, rgb, limits)
    K = None
    if body.get("K") is not None:
        K = _matrix(body, "K", 3, 3)
        try:
            geometry.check_intrinsics(K, name="K")
        except InputError as err:
            raise WireError("", str(err)) from None
    elif depth is not None:
        raise WireError("K", "missing: a depth map needs the camera intrinsics")
    sampler = body.get("sampler")
    if sampler is not None and sampler not in SAMPLERS:
        raise WireError("sampler", f"expected one of {', '.join(SAMPLERS)}, got {sampler!r}")
    return PredictRequest(
        rgb=rgb,
        instruction=instruction.strip(),
        depth=depth,
        K=K,
        samples=_int(body, "samples", 1, 1, limits.max_samples),
        steps=_int(body, "steps", None, 1, limits.max_steps),
        sampler=sampler,
        guidance=_float(body, "guidance", None, 0.0, limits.max_guidance),
        seed=_int(body, "seed", 0, 0, MAX_SEED),
    )


def parse_plan(body: dict[str, Any], limits: Limits) -> PlanRequest:
    """Check a ``plan`` body (see :data:`PLAN_FIELDS`): a 3D prediction (depth + K) plus the robot."""
    _check_fields(body, PLAN_FIELDS)
    if "T_base_cam" not in body:
        raise WireError("T_base_cam", "missing (the (4, 4) camera -> robot base transform)")
    predict = parse_predict({k: v for k, v in body.items() if k in PREDICT_FIELDS}, limits)
    if predict.depth is None:
        raise WireError("depth", "missing: planning needs a 3D trace (depth, depth_unit and K)")
    T = _matrix(body, "T_base_cam", 4, 4)
    try:
        geometry.check_transform(T, name="T_base_cam")
    except InputError as err:
        raise WireError("", str(err)) from None
    q = None
    if body.get("q") is not None:
        q = decode_array(body["q"], "q", max_bytes=8 * 64).astype(np.float64).reshape(-1)
        if not np.isfinite(q).all():
            raise WireError("q", "contains NaN or inf")
    opening = _float(body, "opening", 1.0, 0.0, 1.0)
    control = body.get("control", "default")
    if not isinstance(control, str) or control not in CONTROL_PRESETS:
        raise WireError(
            "control", f"expected a preset name ({', '.join(CONTROL_PRESETS)}); no files are read"
        )
    overrides = body.get("control_overrides") or []
    if not isinstance(overrides, list) or not all(isinstance(o, str) for o in overrides):
        raise WireError("control_overrides", "expected a list of 'key=value' strings")
    if len(overrides) > limits.max_overrides:
        raise WireError("control_overrides", f"more than {limits.max_overrides} overrides")
    return PlanRequest(predict, T, q, float(opening), control, tuple(overrides))
