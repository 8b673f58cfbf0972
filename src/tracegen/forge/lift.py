"""Lift tracked pixels to 3D, align them to the query camera and build :class:`~tracegen.trace.Trace`.

With depth: each tracked pixel is lifted with its own frame's depth and camera (K, ``T_world_cam``)
to world coordinates, then every step is expressed in the query camera with
:func:`tracegen.geometry.world_to_reference_uvz` (camera-motion compensation: a static point keeps a
constant (u, v, z) however the camera moved). Steps where a point is lost or falls behind the query
camera keep the point's last good 3D position; tracked steps without trustworthy depth (a hole, or a
jump that means the pixel slipped across an object's edge) keep the tracked pixel with the point's
last good depth. All of these are marked invisible. Steps that the static hold
(:mod:`tracegen.forge.static_hold`) set static take the point's query-frame 3D position exactly.
Without depth the trace is 2D-only (``has_depth`` False), optionally with the camera motion removed
by per-frame homographies.
"""

from __future__ import annotations

import numpy as np

from tracegen import geometry
from tracegen.forge.tracking.base import TrackResult
from tracegen.trace import Trace, TraceMeta, sample_depth_at

MIN_REFERENCE_DEPTH_M = 1e-3
"""Points closer to (or behind) the query camera than this are treated as not visible."""


def forward_fill(values: np.ndarray, good: np.ndarray) -> np.ndarray:
    """Replace entries (N, T, ...) where ``good`` (N, T) is False by the last good one along T.

    Entries before a point's first good step take its first good value (or stay as they are if
    the point is never good).
    """
    n, t = good.shape
    steps = np.where(good, np.arange(t)[None, :], -1)
    last = np.maximum.accumulate(steps, axis=1)
    first = np.where(good.any(axis=1), good.argmax(axis=1), 0)
    last = np.where(last < 0, first[:, None], last)
    return values[np.arange(n)[:, None], last]


def fill_depth_nearest(depth: np.ndarray) -> np.ndarray:
    """Depth (H, W) with holes (0 or NaN) filled by the nearest valid pixel (unchanged if none is valid)."""
    from scipy import ndimage

    bad = ~(np.isfinite(depth) & (depth > 0))
    if not bad.any() or bad.all():
        return depth
    _, (rows, cols) = ndimage.distance_transform_edt(bad, return_indices=True)
    return depth[rows, cols]


def sample_depth_continuous(depths: np.ndarray, uv: np.ndarray, radius: int) -> np.ndarray:
    """Depth (N, T) metres that follows each point's own surface across object edges.

    depths: (T, H, W) metres (0 or NaN = hole); uv: (N, T, 2) pixels. Step 0 is the rounded pixel's
    depth (as :func:`tracegen.trace.sample_depth_at`); at step t every valid depth within ``radius``
    pixels of the rounded pixel is a candidate and the one nearest to the point's depth at step t-1 is
    kept. A pixel on the rim of an object then keeps the object's depth instead of jumping to the
    background behind it (sim: 97 % of the z signal of moving points came from such jumps); a point that
    really moves in depth moves by far less than an edge per frame. radius 0: the rounded pixel only.
    """
    t_len, h, w = depths.shape
    n = uv.shape[0]
    out = np.zeros((n, t_len), np.float64)
    if radius <= 0:
        for t in range(t_len):
            out[:, t] = sample_depth_at(depths[t], uv[:, t])
        return out
    r = np.arange(-radius, radius + 1)
    dy, dx = (a.ravel() for a in np.meshgrid(r, r, indexing="ij"))
    prev = sample_depth_at(depths[0], uv[:, 0]).astype(np.float64)
    out[:, 0] = prev
    for t in range(1, t_len):
        cols = np.rint(uv[:, t, 0]).astype(int)
        rows = np.rint(uv[:, t, 1]).astype(int)
        cand = depths[t][
            np.clip(rows[:, None] + dy[None], 0, h - 1), np.clip(cols[:, None] + dx[None], 0, w - 1)
        ].astype(np.float64)  # (N, K)
        ok = np.isfinite(cand) & (cand > 0)
        centre = sample_depth_at(depths[t], uv[:, t]).astype(np.float64)
        ref = np.where(np.isfinite(prev) & (prev > 0), prev, centre)
        dist = np.where(ok, np.abs(cand - ref[:, None]), np.inf)
        best = cand[np.arange(n), dist.argmin(axis=1)]
        value = np.where(ok.any(axis=1), best, 0.0)
        out[:, t] = value
        prev = np.where(value > 0, value, prev)
    return out


def depth_consistent(depth: np.ndarray, good: np.ndarray, jump_m: float, jump_rel: float) -> np.ndarray:
    """``good`` (N, T) minus steps whose depth (N, T) jumps from the point's last good depth by more
    than max(jump_m, jump_rel * last); step 0 is the reference."""
    ok = good.copy()
    last = depth[:, 0].copy()
    for t in range(1, depth.shape[1]):
        jump = np.abs(depth[:, t] - last) > np.maximum(jump_m, jump_rel * last)
        ok[:, t] &= ~jump
        last = np.where(ok[:, t], depth[:, t], last)
    return ok


def lift_with_depth(
    track: TrackResult,
    depths: np.ndarray,
    K: np.ndarray,
    T_world_cam: np.ndarray,
    meta: TraceMeta,
    compensate: bool = True,
    max_depth_jump: tuple[float, float] | None = None,
    depth_radius: int = 0,
    static: np.ndarray | None = None,
) -> Trace:
    """A 3D trace (N, T, 3) from tracks (N, T, 2), depths (T, H, W) m, K (T, 3, 3), poses (T, 4, 4).

    ``compensate`` False keeps every step in its own frame's camera (no camera-motion compensation).
    ``max_depth_jump`` (metres, relative) rejects depth jumps (see :func:`depth_consistent`); None: off.
    ``depth_radius`` > 0 samples depth along each point's surface (:func:`sample_depth_continuous`).
    ``static`` (N, T) bool marks steps where the point is known to be static
    (:func:`tracegen.forge.static_hold.hold_static_points`): they are visible at the point's query-frame
    3D position (with compensation; without it, at the tracked pixel and its own depth).
    """
    uv = track.uv
    n, t_len, _ = uv.shape
    first = (np.arange(t_len) == 0)[None]
    d = sample_depth_continuous(depths, uv, depth_radius)
    has_d = np.isfinite(d) & (d > 0)
    # Step 0 always needs a depth: holes in the query depth take the nearest valid value (invisible).
    d[:, 0] = np.where(has_d[:, 0], d[:, 0], sample_depth_at(fill_depth_nearest(depths[0]), uv[:, 0]))
    tracked = track.visible.copy()
    depth_ok = tracked & has_d
    if max_depth_jump is not None:
        depth_ok = depth_consistent(d, depth_ok, *max_depth_jump)
    # A tracked step without a trustworthy depth keeps its pixel and the point's last good depth.
    d[:, 0] = np.where(np.isfinite(d[:, 0]) & (d[:, 0] > 0), d[:, 0], 1.0)  # (a query frame without depth)
    d = forward_fill(d[..., None], depth_ok | first)[..., 0]
    good = tracked & depth_ok
    if static is not None:
        good |= static & tracked
    if not compensate:
        uv_filled = forward_fill(uv, tracked | first)
        z = forward_fill(d[..., None], tracked | first)[..., 0]
        return Trace.from_pixels(uv_filled, z, meta, visible=good)
    cam = geometry.unproject(uv, d, np.broadcast_to(K[None], (n, t_len, 3, 3)))
    world = geometry.transform_points(T_world_cam[None], cam)
    if static is not None:  # a static step is the query-frame point itself
        world = np.where(static[..., None], world[:, :1], world)
    ref = geometry.transform_points(geometry.invert_transform(T_world_cam[0]), world)
    in_front = ref[..., 2] > MIN_REFERENCE_DEPTH_M
    good &= in_front
    # A lost point (or one behind the query camera) keeps its last good 3D position.
    world = forward_fill(world, (tracked & in_front) | first)
    uvz = geometry.world_to_reference_uvz(world, T_world_cam[0], K[0])
    return Trace.from_pixels(uvz[..., :2], uvz[..., 2], meta, visible=good)


def lift_2d(track: TrackResult, meta: TraceMeta, homographies: np.ndarray | None = None) -> Trace:
    """A 2D-only trace (``has_depth`` False) from tracks (N, T, 2).

    homographies: (T, 3, 3) maps from each frame's pixels to the query frame's (camera-motion
    removal for 2D traces), or None.
    """
    uv = track.uv.copy()
    if homographies is not None:
        ones = np.ones((*uv.shape[:2], 1))
        mapped = np.einsum("tij,ntj->nti", homographies, np.concatenate([uv, ones], axis=-1))
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = mapped[..., :2] / mapped[..., 2:3]
    good = track.visible & np.isfinite(uv).all(axis=-1)
    uv = forward_fill(uv, good | (np.arange(uv.shape[1]) == 0)[None])
    return Trace.from_pixels(uv, None, meta, visible=good)
