"""The one data type everything shares: a screen-aligned 3D trace (docs/design.md §1).

A :class:`Trace` holds a G x G grid of query points (N = G², row-major: v outer, u inner) tracked
for L future steps, as ``uvz`` of shape (N, L+1, 3): u/W and v/H (image fractions, not clipped) and
z = depth in metres along the optical axis of the query camera. Step 0 is the query grid itself.

Masks: ``valid`` (L+1,) per step (the retargeted length), ``visible`` (N, L+1) per point (tracker
visibility), ``has_depth`` (False for 2D-only traces, whose z is ignored).

The network predicts the L per-step increments divided by a fixed per-axis scale; the functions
:func:`increments`, :func:`from_increments`, :func:`normalize_increments` and
:func:`denormalize_increments` work on numpy arrays and torch tensors with any leading batch dims.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tracegen import geometry
from tracegen.errors import InputError
from tracegen.io import READ_ERRORS, atomic_path, open_npz, to_jsonable

TRACE_FORMAT_VERSION = 1


@dataclass(frozen=True)
class TraceSpec:
    """The trace conventions every component shares; stored in every checkpoint and dataset card.

    grid_size: G, points per side of the query grid (N = G²).
    horizon: L, future steps after the query step.
    increment_scale: per-axis divisor of per-step increments (u/W, v/H, z metres).
    increment_clip: normalised increments are clamped to [-clip, clip].
    retarget_interval: robust arc length between two output steps of speed retargeting.
    retarget_top_fraction: share of fastest points whose mean segment length is the robust speed.
    """

    grid_size: int = 20
    horizon: int = 32
    increment_scale: tuple[float, float, float] = (0.05, 0.05, 0.04)
    increment_clip: float = 1.0
    retarget_interval: float = 0.05
    retarget_top_fraction: float = 0.02

    def __post_init__(self) -> None:
        if self.grid_size < 1 or self.horizon < 1:
            raise InputError(
                f"TraceSpec: grid_size and horizon must be >= 1, got {self.grid_size}, {self.horizon}"
            )
        if len(self.increment_scale) != 3 or min(self.increment_scale) <= 0:
            raise InputError(
                f"TraceSpec.increment_scale: expected 3 positive values, got {self.increment_scale}"
            )
        if self.retarget_interval <= 0 or not 0 < self.retarget_top_fraction <= 1:
            raise InputError("TraceSpec: retarget_interval must be > 0 and retarget_top_fraction in (0, 1]")

    @property
    def num_points(self) -> int:
        return self.grid_size * self.grid_size

    @property
    def num_steps(self) -> int:
        """L + 1: the query step plus the horizon."""
        return self.horizon + 1


# --------------------------------------------------------------------------- query grid


def query_grid(width: int, height: int, grid_size: int = TraceSpec.grid_size) -> np.ndarray:
    """The query grid in pixels, (G², 2): u = linspace(0, W-1, G), v = linspace(0, H-1, G), v outer
    (G defaults to :class:`TraceSpec`'s)."""
    geometry.check_image_size(width, height)
    if grid_size < 1:
        raise InputError(f"grid_size: expected >= 1, got {grid_size}")
    u = np.linspace(0.0, width - 1.0, grid_size)
    v = np.linspace(0.0, height - 1.0, grid_size)
    vv, uu = np.meshgrid(v, u, indexing="ij")
    return np.stack([uu.ravel(), vv.ravel()], axis=-1)


def query_grid_fractions(width: int, height: int, grid_size: int = TraceSpec.grid_size) -> np.ndarray:
    """The query grid as image fractions (u/W, v/H), (G², 2) float64."""
    return query_grid(width, height, grid_size) / np.array([width, height], dtype=np.float64)


def sample_depth_at(depth: np.ndarray, uv_pixels: np.ndarray) -> np.ndarray:
    """Depth (H, W) metres sampled at pixel coordinates (N, 2) by rounding to the nearest pixel -> (N,)."""
    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise InputError(f"depth: expected shape (H, W), got {depth.shape}")
    h, w = depth.shape
    cols = np.clip(np.rint(uv_pixels[:, 0]).astype(int), 0, w - 1)
    rows = np.clip(np.rint(uv_pixels[:, 1]).astype(int), 0, h - 1)
    return depth[rows, cols]


# --------------------------------------------------------------------------- increments


def _is_torch(x: Any) -> bool:
    return geometry._is_torch(x)


def increments(uvz: Any) -> Any:
    """Per-step increments (..., N, L, 3) of absolute traces (..., N, L+1, 3)."""
    if len(uvz.shape) < 2 or uvz.shape[-1] != 3:
        raise InputError(f"uvz: expected shape (..., N, L+1, 3), got {tuple(uvz.shape)}")
    return uvz[..., 1:, :] - uvz[..., :-1, :]


def from_increments(start: Any, steps: Any) -> Any:
    """Absolute traces (..., N, L+1, 3) from start points (..., N, 3) and increments (..., N, L, 3)."""
    if tuple(start.shape) != (*tuple(steps.shape[:-2]), steps.shape[-1]):
        raise InputError(f"start: expected shape {(*tuple(steps.shape[:-2]), 3)}, got {tuple(start.shape)}")
    if _is_torch(steps):
        import torch

        return torch.cat([start[..., None, :], start[..., None, :] + torch.cumsum(steps, dim=-2)], dim=-2)
    return np.concatenate([start[..., None, :], start[..., None, :] + np.cumsum(steps, axis=-2)], axis=-2)


def _scale_like(scale: Any, like: Any) -> Any:
    if _is_torch(like):
        import torch

        return torch.as_tensor(scale, dtype=like.dtype, device=like.device)
    return np.asarray(scale, dtype=like.dtype if np.issubdtype(like.dtype, np.floating) else np.float64)


def normalize_increments(steps: Any, scale: Any = TraceSpec.increment_scale, clip: float | None = 1.0) -> Any:
    """Increments (..., 3) divided by the per-axis ``scale`` and clamped to [-clip, clip] (None: no clamp)."""
    out = steps / _scale_like(scale, steps)
    if clip is None:
        return out
    return out.clamp(-clip, clip) if _is_torch(out) else np.clip(out, -clip, clip)


def denormalize_increments(normalized: Any, scale: Any = TraceSpec.increment_scale) -> Any:
    """Inverse of :func:`normalize_increments` (exact inside the clip range)."""
    return normalized * _scale_like(scale, normalized)


# --------------------------------------------------------------------------- speed retargeting


@dataclass(frozen=True)
class RetargetResult:
    """Output of :func:`speed_retarget`.

    uvz: (N, S, 3) resampled traces, padded after ``num_valid`` with the last valid step.
    valid: (S,) bool, True for the first ``num_valid`` steps.
    visible: (N, S) bool, a point is visible at an output step if both source steps around it were.
    source_time: (S,) float, fractional source step index of each output step (padded with the last).
    total_arc: total robust arc length of the source trace.
    """

    uvz: np.ndarray
    valid: np.ndarray
    visible: np.ndarray
    source_time: np.ndarray
    total_arc: float

    @property
    def num_valid(self) -> int:
        return int(self.valid.sum())


def robust_speeds(
    uvz: np.ndarray,
    top_fraction: float = 0.02,
    use_depth: bool = True,
    visible: np.ndarray | None = None,
) -> np.ndarray:
    """Robust per-segment speed (T-1,): mean of the top ``ceil(top_fraction N)`` segment lengths.

    A segment's length is |(du, dv, dz / z)|: u, v in image fractions and the depth change relative to
    the depth, so one unit means the same image-plane motion on every axis (a metre of depth is not
    compared with a fraction of the image; z is ignored when ``use_depth`` is False or z <= 0).
    Segments touching an invisible step (``visible`` (N, T) False: occluded, or a depth jump) and
    non-finite ones count as 0, so lost points and points slipping across an edge cannot dominate.
    """
    uvz = np.asarray(uvz, dtype=np.float64)
    seg = np.diff(uvz, axis=1)  # (N, T-1, 3)
    if use_depth:
        z = uvz[:, :-1, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            rel = np.where(z > 0, seg[..., 2] / np.where(z > 0, z, 1.0), 0.0)
        seg = np.concatenate([seg[..., :2], rel[..., None]], axis=-1)
    else:
        seg = seg[..., :2]
    lengths = np.linalg.norm(seg, axis=-1)
    lengths = np.where(np.isfinite(lengths), lengths, 0.0)
    if visible is not None:
        vis = np.asarray(visible, bool)
        lengths = np.where(vis[:, 1:] & vis[:, :-1], lengths, 0.0)
    n = lengths.shape[0]
    k = max(1, math.ceil(top_fraction * n))
    top = -np.partition(-lengths, k - 1, axis=0)[:k]  # the k largest per segment
    return top.mean(axis=0)


def speed_retarget(
    uvz: np.ndarray,
    num_steps: int = TraceSpec.horizon + 1,
    interval: float = TraceSpec.retarget_interval,
    top_fraction: float = TraceSpec.retarget_top_fraction,
    visible: np.ndarray | None = None,
    use_depth: bool = True,
) -> RetargetResult:
    """Speed retargeting (paper §3.4; docs/design.md §1): resample all N tracks synchronously by arc length.

    uvz: (N, T, 3) source traces in (u/W, v/H, z) of the query camera, T >= 1 time steps.
    num_steps: S, output slots (L + 1); the number of valid steps is
        ``min(floor(total_arc / interval) + 1, S)``.
    The robust speed of a step is the mean of the top ``top_fraction`` segment lengths; targets lie
    every ``interval`` of cumulative robust arc length, and every point is interpolated at the same
    (source interval, fraction), which keeps relative timing between points and removes pauses.
    """
    uvz = np.asarray(uvz, dtype=np.float64)
    if uvz.ndim != 3 or uvz.shape[-1] != 3 or uvz.shape[1] < 1 or uvz.shape[0] < 1:
        raise InputError(f"uvz: expected shape (N, T, 3) with N, T >= 1, got {uvz.shape}")
    if num_steps < 1:
        raise InputError(f"num_steps: expected >= 1, got {num_steps}")
    n, t_src, _ = uvz.shape
    vis = np.ones((n, t_src), bool) if visible is None else np.asarray(visible, bool)
    if vis.shape != (n, t_src):
        raise InputError(f"visible: expected shape {(n, t_src)}, got {vis.shape}")

    if t_src == 1:
        arc = np.zeros(1)
    else:
        arc = np.concatenate([[0.0], np.cumsum(robust_speeds(uvz, top_fraction, use_depth, vis))])
    total = float(arc[-1])
    num_valid = min(math.floor(total / interval + 1e-5) + 1, num_steps)
    targets = np.arange(num_valid) * interval

    # Source interval i and fraction alpha of every target on the robust arc.
    j = np.searchsorted(arc, targets, side="left")
    i = np.clip(j - 1, 0, max(t_src - 2, 0))
    if t_src == 1:
        alpha = np.zeros(num_valid)
        source_time = np.zeros(num_valid)
    else:
        seg = arc[i + 1] - arc[i]
        alpha = np.where(seg > 0, (targets - arc[i]) / np.where(seg > 0, seg, 1.0), 0.0)
        alpha = np.clip(alpha, 0.0, 1.0)
        source_time = i + alpha
    upper = np.minimum(i + 1, t_src - 1)
    out = uvz[:, i] + alpha[None, :, None] * (uvz[:, upper] - uvz[:, i])
    out_vis = vis[:, i] & vis[:, upper]

    pad = num_steps - num_valid
    out = np.concatenate([out, np.repeat(out[:, -1:], pad, axis=1)], axis=1)
    out_vis = np.concatenate([out_vis, np.repeat(out_vis[:, -1:], pad, axis=1)], axis=1)
    source_time = np.concatenate([source_time, np.repeat(source_time[-1:], pad)])
    valid = np.arange(num_steps) < num_valid
    return RetargetResult(out, valid, out_vis, source_time, total)


# --------------------------------------------------------------------------- the Trace type


@dataclass
class TraceMeta:
    """Metadata that travels with every trace.

    image_size: (W, H) of the query image in pixels.
    K: (3, 3) intrinsics in pixels of that image, or None if unknown (2D-only sources).
    query_frame: index of the query frame in its source video.
    source / episode / embodiment: where the trace came from (dataset name, episode id, "fr3", "human", ...).
    retarget: speed-retargeting parameters and results (interval, top_fraction, total_arc, source_time)
        or None.
    T_world_cam: (T, 4, 4) camera poses used for the source frames (camera -> world), or None.
    extra: anything else, JSON-serialisable.
    """

    image_size: tuple[int, int]
    K: np.ndarray | None = None
    query_frame: int = 0
    source: str = ""
    episode: str = ""
    embodiment: str = ""
    retarget: dict[str, Any] | None = None
    T_world_cam: np.ndarray | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        data = dataclasses.asdict(self)
        data.pop("K")
        data.pop("T_world_cam")
        data["image_size"] = list(self.image_size)
        return to_jsonable(data)

    @classmethod
    def from_json(
        cls, data: dict[str, Any], K: np.ndarray | None, T_world_cam: np.ndarray | None
    ) -> TraceMeta:
        data = dict(data)
        data["image_size"] = tuple(int(x) for x in data["image_size"])
        known = {f.name for f in dataclasses.fields(cls)}
        extra = {k: data.pop(k) for k in list(data) if k not in known}
        meta = cls(**data, K=K, T_world_cam=T_world_cam)
        meta.extra.update(extra)
        return meta


@dataclass
class Trace:
    """A screen-aligned 3D trace with its masks and metadata (see the module docstring).

    uvz: (N, L+1, 3) float32, (u/W, v/H, z metres).
    valid: (L+1,) bool per step.  visible: (N, L+1) bool per point.  has_depth: bool.
    """

    uvz: np.ndarray
    valid: np.ndarray
    visible: np.ndarray
    has_depth: bool
    meta: TraceMeta

    def __post_init__(self) -> None:
        self.uvz = np.asarray(self.uvz, dtype=np.float32)
        self.valid = np.asarray(self.valid, dtype=bool)
        self.visible = np.asarray(self.visible, dtype=bool)
        self.has_depth = bool(self.has_depth)
        if self.meta.K is not None:
            self.meta.K = np.asarray(self.meta.K, dtype=np.float64)
        self.validate()

    # ----- construction

    @classmethod
    def from_pixels(
        cls,
        uv_pixels: np.ndarray,
        depth: np.ndarray | None,
        meta: TraceMeta,
        valid: np.ndarray | None = None,
        visible: np.ndarray | None = None,
    ) -> Trace:
        """Build from pixel tracks (N, T, 2) and depth (N, T) metres (None: a 2D-only trace)."""
        uv_pixels = np.asarray(uv_pixels, dtype=np.float64)
        if uv_pixels.ndim != 3 or uv_pixels.shape[-1] != 2:
            raise InputError(f"uv_pixels: expected shape (N, T, 2), got {uv_pixels.shape}")
        n, t, _ = uv_pixels.shape
        w, h = meta.image_size
        geometry.check_image_size(w, h)
        if depth is None:
            z = np.zeros((n, t))
        else:
            z = np.asarray(depth, dtype=np.float64)
            if z.shape != (n, t):
                raise InputError(f"depth: expected shape {(n, t)} to match uv_pixels, got {z.shape}")
        uvz = np.concatenate([uv_pixels / np.array([w, h]), z[..., None]], axis=-1)
        return cls(
            uvz=uvz,
            valid=np.ones(t, bool) if valid is None else valid,
            visible=np.ones((n, t), bool) if visible is None else visible,
            has_depth=depth is not None,
            meta=meta,
        )

    @classmethod
    def from_camera_xyz(
        cls,
        xyz: np.ndarray,
        meta: TraceMeta,
        valid: np.ndarray | None = None,
        visible: np.ndarray | None = None,
    ) -> Trace:
        """Build from points (N, T, 3) in the query camera frame (metres); needs ``meta.K``."""
        if meta.K is None:
            raise InputError("meta.K: intrinsics are required to project camera-frame points")
        uvz = geometry.project_uvz(np.asarray(xyz, dtype=np.float64), meta.K)
        return cls.from_pixels(uvz[..., :2], uvz[..., 2], meta, valid=valid, visible=visible)

    # ----- shape

    @property
    def num_points(self) -> int:
        return self.uvz.shape[0]

    @property
    def num_steps(self) -> int:
        """L + 1."""
        return self.uvz.shape[1]

    @property
    def grid_size(self) -> int:
        return math.isqrt(self.num_points)

    @property
    def num_valid(self) -> int:
        return int(self.valid.sum())

    # ----- conversions

    def to_pixels(self) -> np.ndarray:
        """(N, L+1, 2) pixel coordinates in the query image."""
        w, h = self.meta.image_size
        return self.uvz[..., :2].astype(np.float64) * np.array([w, h])

    def to_camera_xyz(self) -> np.ndarray:
        """(N, L+1, 3) points in the query camera frame (metres); needs depth and ``meta.K``."""
        if not self.has_depth:
            raise InputError("trace: has no depth (2D-only); cannot lift to camera XYZ")
        if self.meta.K is None:
            raise InputError("trace.meta.K: intrinsics are required to lift to camera XYZ")
        return geometry.unproject(self.to_pixels(), self.uvz[..., 2].astype(np.float64), self.meta.K)

    def increments(self) -> np.ndarray:
        """(N, L, 3) per-step increments; zero after the last valid step by construction of padding."""
        return increments(self.uvz.astype(np.float64))

    def normalized_increments(self, spec: TraceSpec | None = None) -> np.ndarray:
        """(N, L, 3) increments divided by ``spec.increment_scale`` and clipped: what the network predicts."""
        spec = spec or TraceSpec()
        return normalize_increments(self.increments(), spec.increment_scale, spec.increment_clip)

    def loss_mask(self) -> np.ndarray:
        """(N, L, 3) bool: increments that count in the loss (valid steps; z only with depth)."""
        step = self.valid[1:] & self.valid[:-1]
        mask = np.broadcast_to(step[None, :, None], (self.num_points, self.num_steps - 1, 3)).copy()
        if not self.has_depth:
            mask[..., 2] = False
        return mask

    def retargeted(self, spec: TraceSpec | None = None) -> Trace:
        """A new trace speed-retargeted to ``spec.num_steps`` slots (see :func:`speed_retarget`)."""
        spec = spec or TraceSpec()
        used = self.valid.copy()
        last = int(np.nonzero(used)[0].max()) + 1 if used.any() else 1
        res = speed_retarget(
            self.uvz[:, :last],
            num_steps=spec.num_steps,
            interval=spec.retarget_interval,
            top_fraction=spec.retarget_top_fraction,
            visible=self.visible[:, :last],
            use_depth=self.has_depth,
        )
        meta = dataclasses.replace(
            self.meta,
            retarget={
                "interval": spec.retarget_interval,
                "top_fraction": spec.retarget_top_fraction,
                "total_arc": res.total_arc,
                "source_steps": last,
                "source_time": res.source_time.tolist(),
            },
            extra=dict(self.meta.extra),
        )
        return Trace(res.uvz, res.valid, res.visible, self.has_depth, meta)

    # ----- checks

    def validate(self) -> None:
        """Raise :class:`InputError` naming the first problem: shapes, non-finite values where valid."""
        if self.uvz.ndim != 3 or self.uvz.shape[-1] != 3:
            raise InputError(f"trace.uvz: expected shape (N, L+1, 3), got {self.uvz.shape}")
        n, s, _ = self.uvz.shape
        if n == 0 or s == 0:
            raise InputError(f"trace.uvz: empty trace of shape {self.uvz.shape}")
        if self.valid.shape != (s,):
            raise InputError(f"trace.valid: expected shape ({s},) to match uvz, got {self.valid.shape}")
        if self.visible.shape != (n, s):
            raise InputError(f"trace.visible: expected shape {(n, s)} to match uvz, got {self.visible.shape}")
        if not self.valid[0]:
            raise InputError("trace.valid: step 0 (the query grid) must be valid")
        if self.valid.sum() and not self.valid[: int(self.valid.sum())].all():
            raise InputError("trace.valid: valid steps must form a prefix (padding only at the end)")
        w, h = self.meta.image_size
        geometry.check_image_size(w, h, name="trace.meta.image_size")
        axes = 3 if self.has_depth else 2
        window = self.uvz[:, self.valid, :axes]
        if not np.isfinite(window).all():
            bad = int((~np.isfinite(window)).any(axis=-1).sum())
            raise InputError(f"trace.uvz: {bad} (point, step) entries are NaN or inf inside valid steps")
        if self.has_depth and (window[..., 2] <= 0).any():
            bad = int((window[..., 2] <= 0).sum())
            raise InputError(f"trace.uvz: {bad} depth value(s) <= 0 m inside valid steps")
        if self.meta.K is not None:
            geometry.check_intrinsics(self.meta.K, name="trace.meta.K")
        if self.meta.T_world_cam is not None:
            poses = np.asarray(self.meta.T_world_cam)
            if poses.ndim != 3 or poses.shape[1:] != (4, 4):
                raise InputError(f"trace.meta.T_world_cam: expected shape (T, 4, 4), got {poses.shape}")

    # ----- files

    def save(self, path: str | Path) -> Path:
        """Write to ``path`` (.npz, no pickle), atomically. Returns the path."""
        path = Path(path)
        if path.suffix != ".npz":
            raise InputError(f"{path}: trace files must end in .npz")
        arrays: dict[str, np.ndarray] = {
            "uvz": self.uvz,
            "valid": self.valid,
            "visible": self.visible,
            "has_depth": np.array(self.has_depth),
            "format_version": np.array(TRACE_FORMAT_VERSION),
            "meta_json": np.array(json.dumps(self.meta.to_json())),
        }
        if self.meta.K is not None:
            arrays["K"] = self.meta.K
        if self.meta.T_world_cam is not None:
            arrays["T_world_cam"] = np.asarray(self.meta.T_world_cam, dtype=np.float64)
        with atomic_path(path) as tmp:
            np.savez_compressed(tmp, **arrays)
        return path

    @classmethod
    def load(cls, path: str | Path) -> Trace:
        """Read a trace written by :meth:`save` (never unpickles)."""
        path = Path(path)
        if not path.is_file():
            raise InputError(f"{path}: trace file not found")
        try:
            with open_npz(path, "trace file") as data:
                files = set(data.files)
                missing = {"uvz", "valid", "visible", "has_depth", "meta_json"} - files
                if missing:
                    raise InputError(f"{path}: not a tracegen trace file (missing {sorted(missing)})")
                version = int(data["format_version"]) if "format_version" in files else 0
                if version > TRACE_FORMAT_VERSION:
                    raise InputError(
                        f"{path}: trace format {version} is newer than this tracegen ({TRACE_FORMAT_VERSION})"
                    )
                meta = TraceMeta.from_json(
                    json.loads(str(data["meta_json"])),
                    K=data["K"] if "K" in files else None,
                    T_world_cam=data["T_world_cam"] if "T_world_cam" in files else None,
                )
                return cls(data["uvz"], data["valid"], data["visible"], bool(data["has_depth"]), meta)
        except InputError:
            raise
        except (*READ_ERRORS, TypeError, AttributeError) as err:
            raise InputError(f"{path}: cannot read trace file ({type(err).__name__}: {err})") from None
