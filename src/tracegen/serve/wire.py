"""The message format of ``tracegen serve`` and :mod:`tracegen.client` (no server dependency).

A body is a map, sent as ``application/msgpack`` (preferred) or ``application/json``. An array is either
``{"dtype": "float32", "shape": [H, W], "data": <bytes>}`` (C order, little-endian; in JSON ``data`` is
base64 text) or, for small ones in JSON, a nested list of numbers. An image may also come as a file:
``{"file": <PNG/JPEG bytes>}`` (base64 in JSON). Responses carry arrays as bytes in msgpack and as
nested lists in JSON (readable with ``jq``).
"""

from __future__ import annotations

import base64
import binascii
import json
import math
from typing import Any

import numpy as np

from tracegen.errors import InputError
from tracegen.trace import Trace, TraceMeta

MSGPACK = "application/msgpack"
JSON = "application/json"
CONTENT_TYPES = (MSGPACK, JSON)
ARRAY_DTYPES = ("bool", "uint8", "uint16", "int16", "int32", "int64", "float16", "float32", "float64")
"""dtypes an array may declare (object and string dtypes never travel)."""


class WireError(InputError):
    """A body or field that cannot be decoded; ``field`` names it, ``status`` is the HTTP status."""

    def __init__(self, field: str, message: str, status: int = 422) -> None:
        super().__init__(f"{field}: {message}" if field else message)
        self.field = field
        self.status = status


def have_msgpack() -> bool:
    """Whether the optional ``msgpack`` package is installed (the client falls back to JSON)."""
    try:
        import msgpack  # noqa: F401
    except ImportError:
        return False
    return True


# --------------------------------------------------------------------------- arrays


def encode_array(array: np.ndarray, binary: bool) -> Any:
    """An array as it travels: a dtype/shape/bytes map (``binary``) or a nested list (JSON)."""
    a = np.asarray(array)
    if not binary:
        return a.tolist()
    a = np.ascontiguousarray(a, dtype=a.dtype.newbyteorder("<"))
    return {"dtype": a.dtype.name, "shape": list(a.shape), "data": a.tobytes()}


def decode_array(value: Any, field: str, max_bytes: int | None = None) -> np.ndarray:
    """The inverse of :func:`encode_array` (also accepts base64 ``data`` and nested lists).

    Raises :class:`WireError` naming ``field`` for an unknown dtype, a shape that does not match the
    bytes, or more than ``max_bytes`` bytes (status 413).
    """
    if isinstance(value, list):
        try:
            out = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            raise WireError(field, "expected a (nested) list of numbers of a regular shape") from None
        if max_bytes is not None and out.nbytes > max_bytes:
            raise WireError(field, f"larger than {max_bytes} bytes", 413)
        return out
    if not isinstance(value, dict):
        raise WireError(
            field, f"expected an array (dtype/shape/data map or list), got {type(value).__name__}"
        )
    if "file" in value:
        raise WireError(field, "an image file is not accepted here; send an array")
    missing = [k for k in ("dtype", "shape", "data") if k not in value]
    if missing:
        raise WireError(field, f"array map lacks {missing}")
    dtype, shape, data = value["dtype"], value["shape"], value["data"]
    if dtype not in ARRAY_DTYPES:
        raise WireError(field, f"dtype {dtype!r} not one of {', '.join(ARRAY_DTYPES)}")
    if not isinstance(shape, list) or not all(isinstance(s, int) and s >= 0 for s in shape):
        raise WireError(field, "shape must be a list of non-negative integers")
    data = _as_bytes(data, f"{field}.data")
    dt = np.dtype(dtype).newbyteorder("<")
    expected = math.prod(shape) * dt.itemsize
    if max_bytes is not None and expected > max_bytes:
        raise WireError(field, f"larger than {max_bytes} bytes", 413)
    if len(data) != expected:
        raise WireError(field, f"{len(data)} bytes do not hold shape {shape} of {dtype} ({expected} bytes)")
    return np.frombuffer(data, dtype=dt).reshape(shape).astype(dt.newbyteorder("="))


def _as_bytes(data: Any, field: str) -> bytes:
    if isinstance(data, bytes | bytearray | memoryview):
        return bytes(data)
    if isinstance(data, str):
        try:
            return base64.b64decode(data, validate=True)
        except (binascii.Error, ValueError):
            raise WireError(field, "not valid base64") from None
    raise WireError(field, f"expected bytes (or base64 text in JSON), got {type(data).__name__}")


def decode_file(value: Any, field: str) -> bytes:
    """The bytes of an ``{"file": ...}`` image."""
    return _as_bytes(value["file"], f"{field}.file")


# --------------------------------------------------------------------------- bodies


def _prepare(obj: Any, binary: bool) -> Any:
    if isinstance(obj, np.ndarray):
        return encode_array(obj, binary)
    if isinstance(obj, dict):
        return {str(k): _prepare(v, binary) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_prepare(v, binary) for v in obj]
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating):
        return float(obj)
    if isinstance(obj, bytes | bytearray) and not binary:
        return base64.b64encode(obj).decode("ascii")
    return obj


def dumps(obj: Any, content_type: str = MSGPACK) -> bytes:
    """Encode a map (numpy arrays and scalars included) as ``content_type``."""
    if content_type == MSGPACK:
        import msgpack

        return msgpack.packb(_prepare(obj, True), use_bin_type=True)
    if content_type == JSON:
        return json.dumps(_prepare(obj, False), allow_nan=False, separators=(",", ":")).encode()
    raise WireError("content-type", f"expected one of {', '.join(CONTENT_TYPES)}, got {content_type!r}", 415)


def loads(raw: bytes, content_type: str) -> dict[str, Any]:
    """Decode a body; it must be a map. Raises :class:`WireError` (400 malformed, 415 unknown type)."""
    media = (content_type or "").split(";")[0].strip().lower()
    if media == MSGPACK:
        import msgpack

        try:
            obj = msgpack.unpackb(raw, raw=False, strict_map_key=True)
        except (ValueError, msgpack.ExtraData, msgpack.FormatError, msgpack.StackError, TypeError):
            raise WireError("body", "not valid msgpack", 400) from None
    elif media == JSON:
        try:
            obj = json.loads(raw)
        except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as err:
            raise WireError("body", f"not valid JSON ({err.__class__.__name__})", 400) from None
    else:
        raise WireError(
            "content-type", f"expected one of {', '.join(CONTENT_TYPES)}, got {media or 'none'!r}", 415
        )
    if not isinstance(obj, dict):
        raise WireError("body", f"expected a map at the top level, got {type(obj).__name__}", 400)
    return obj


# --------------------------------------------------------------------------- traces


def trace_to_wire(trace: Trace) -> dict[str, Any]:
    """A :class:`Trace` as a map of arrays + its JSON metadata (what ``Trace.save`` stores)."""
    out: dict[str, Any] = {
        "uvz": trace.uvz,
        "valid": trace.valid,
        "visible": trace.visible,
        "has_depth": bool(trace.has_depth),
        "meta": trace.meta.to_json(),
        "K": trace.meta.K,
    }
    if trace.meta.T_world_cam is not None:
        out["T_world_cam"] = np.asarray(trace.meta.T_world_cam, dtype=np.float64)
    return out


def trace_from_wire(data: Any, field: str = "trace") -> Trace:
    """The inverse of :func:`trace_to_wire` (checks the trace like ``Trace.load`` does)."""
    if not isinstance(data, dict):
        raise WireError(field, "expected a trace map")
    try:
        K = None if data.get("K") is None else decode_array(data["K"], f"{field}.K")
        T = None if data.get("T_world_cam") is None else decode_array(data["T_world_cam"], f"{field}.T")
        meta = TraceMeta.from_json(data["meta"], K=K, T_world_cam=T)
        return Trace(
            decode_array(data["uvz"], f"{field}.uvz").astype(np.float32),
            decode_array(data["valid"], f"{field}.valid").astype(bool),
            decode_array(data["visible"], f"{field}.visible").astype(bool),
            bool(data["has_depth"]),
            meta,
        )
    except KeyError as err:
        raise WireError(field, f"missing {err.args[0]!r}") from None
    except (TypeError, ValueError) as err:
        if isinstance(err, WireError):
            raise
        raise WireError(field, f"not a valid trace ({err})") from None
