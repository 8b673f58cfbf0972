"""Static points held in 3D where depth and camera poses are known (``depth_pose.static_hold``).

A trace is expressed in the query frame's camera, so a static scene point's trace is constant: its
query position (u0, v0, z0) at every step; only its visibility changes. A 2D tracker does not know
that: under a moving camera it drops points on flat-shaded surfaces (their patch shows no motion)
and lets points on weak or aliased texture lag behind the image motion ("stayed put" looks as good
as the truth). With depth and poses the position a static point must have is known, so it can be
tested directly. For each grid point and frame t (:func:`hold_static_points`):

1. the query pixel is back-projected with the query depth and projected into frame t with its pose
   and K: pixel p_t, expected depth d_t;
2. the *static hypothesis* holds where p_t is inside the image, the observed depth at p_t agrees
   with d_t (the occlusion test: something in front occludes the point; the background seen behind
   means the point's surface has gone, e.g. a moved arm) and frame t's patch at p_t still looks like
   the query patch (NCC for textured points, mean grey difference for flat ones);
3. where it holds, the point becomes static at t (visible at p_t; the lift,
   :func:`tracegen.forge.lift.lift_with_depth` with ``static``, gives it exactly its query position):
   - a point the tracker lost: if the larger *context* patch around p_t also still looks like the
     query's (a moving arm's edges show there even where the point's own patch is flat);
   - a point tracked within ``near_px`` of p_t: unless its tracked patch matches clearly better;
   - a point tracked farther (it may be moving): only where p_t is clearly better (``far_margin``,
     ``far_ratio``), or not worse with the context patch matching at p_t.

Moving points are protected three ways: the depth and context tests, the latch (``latch_moved``: a
point whose surface has gone, or which the tracker clearly follows away from p_t, is never held
again in the window) and the release guard (``guard_release``: after a static step, a tracked
position far from p_t that is not clearly better is the tracker's lag, so the point is invisible
there rather than jumping back to it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tracegen import geometry
from tracegen.forge.config import StaticHoldConfig
from tracegen.forge.tracking.base import TrackResult
from tracegen.forge.tracking.lk import BORDER_TOLERANCE_PX, inside_image, patch_ncc, sample_patches
from tracegen.trace import sample_depth_at

MIN_DEPTH_M = 1e-3
"""Projections closer to (or behind) frame t's camera than this are not static candidates."""


@dataclass
class StaticHoldResult:
    """The tracks with static points held, and which (point, step) pairs the stage set.

    track: the updated :class:`TrackResult` (static steps visible, at the static pixel p_t).
    static: (N, T) bool, the steps set static (step 0 excluded).
    revealed: (N, T) bool, the static steps the tracker had marked invisible.
    """

    track: TrackResult
    static: np.ndarray
    revealed: np.ndarray

    @property
    def counts(self) -> dict[str, int]:
        """Per-sample metadata: pairs set static, and those of them the tracker had lost."""
        return {"pairs": int(self.static.sum()), "revealed": int(self.revealed.sum())}


def observed_depth(depth: np.ndarray, uv: np.ndarray, expected: np.ndarray, radius: int) -> np.ndarray:
    """(M,) depth of depth (H, W) near pixels uv (M, 2): the valid value within ``radius`` pixels of
    the nearest pixel that is closest to ``expected`` (M,); 0 where none is valid."""
    if radius <= 0:
        value = sample_depth_at(depth, uv).astype(np.float64)
        return np.where(np.isfinite(value) & (value > 0), value, 0.0)
    h, w = depth.shape
    r = np.arange(-radius, radius + 1)
    dy, dx = (a.ravel() for a in np.meshgrid(r, r, indexing="ij"))
    safe = np.nan_to_num(uv, nan=0.0, posinf=0.0, neginf=0.0)
    cols = np.rint(safe[:, 0]).astype(int)
    rows = np.rint(safe[:, 1]).astype(int)
    cand = depth[np.clip(rows[:, None] + dy[None], 0, h - 1), np.clip(cols[:, None] + dx[None], 0, w - 1)]
    cand = cand.astype(np.float64)
    ok = np.isfinite(cand) & (cand > 0)
    dist = np.where(ok, np.abs(cand - expected[:, None]), np.inf)
    best = cand[np.arange(len(uv)), dist.argmin(axis=1)]
    return np.where(ok.any(axis=1), best, 0.0)


def static_projections(
    queries: np.ndarray, depths: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Where static query points (N, 2) of frame 0 appear in every frame of a window.

    depths (T, H, W) metres, K (T, 3, 3), poses ``T_world_cam`` (T, 4, 4). Returns the query depth
    (N,) (nearest pixel, as the lift samples it), pixels p (N, T, 2), expected depths d (N, T) and
    ``valid`` (N, T): the query depth exists and the point lies in front of frame t's camera.
    """
    n, t_len = len(queries), len(depths)
    if n == 0:
        return np.zeros(0), np.zeros((0, t_len, 2)), np.zeros((0, t_len)), np.zeros((0, t_len), bool)
    d0 = sample_depth_at(depths[0], queries).astype(np.float64)
    has0 = np.isfinite(d0) & (d0 > 0)
    ref = geometry.unproject(queries, np.where(has0, d0, 1.0), K[0])
    world = geometry.transform_points(T_world_cam[0], ref)
    cam = geometry.transform_points(geometry.invert_transform(T_world_cam)[:, None], world[None])  # (T, N, 3)
    z = cam[..., 2]
    front = z > MIN_DEPTH_M
    safe = np.where(front[..., None], cam, np.array([0.0, 0.0, 1.0]))
    uv = geometry.project(safe, K)  # (T, N, 2): one camera per frame
    valid = (front & has0[None]).T
    return d0, np.swapaxes(uv, 0, 1), z.T, valid


def mean_abs_difference(template: np.ndarray, patches: np.ndarray) -> np.ndarray:
    """(M,) mean absolute grey difference of patches (M, P) from their templates (M, P)."""
    return np.abs(patches - template).mean(axis=1)


def hold_static_points(
    grays: np.ndarray,
    track: TrackResult,
    depths: np.ndarray,
    K: np.ndarray,
    T_world_cam: np.ndarray,
    config: StaticHoldConfig,
    pose_ok: np.ndarray | None = None,
) -> StaticHoldResult:
    """Tracks (N, T) of frame-0 queries with static points held (module docstring).

    grays: (T, H, W) grey frames (uint8 or float); track: the tracker's result, whose step 0 holds
    the query pixels; depths (T, H, W) metres (0 or NaN: hole); K (T, 3, 3); ``T_world_cam`` (T, 4, 4);
    ``pose_ok`` (T,) bool: frames whose pose is known (odometry's failed frames hold nothing).
    With ``config.enabled`` False the tracks are returned unchanged.
    """
    uv = track.uv.copy()
    vis = track.visible.copy()
    n, t_len = vis.shape
    static = np.zeros((n, t_len), bool)
    revealed = np.zeros((n, t_len), bool)
    if n == 0 or t_len < 2 or not config.enabled:
        return StaticHoldResult(TrackResult(uv, vis), static, revealed)
    h, w = grays[0].shape[:2]
    queries = uv[:, 0]
    _, p, d, valid = static_projections(queries, depths, K, T_world_cam)
    valid &= inside_image(queries, w, h)[:, None]
    if pose_ok is not None:
        valid &= np.asarray(pose_ok, bool)[None]
    template = sample_patches(grays[0], queries, config.patch)
    context = sample_patches(grays[0], queries, config.context_patch) if config.context_patch else None
    flat = (template - template.mean(axis=1, keepdims=True)).std(axis=1) < config.texture_std
    gone = np.zeros(n, bool)  # latched: the point's surface has left its query position
    was_static = np.zeros(n, bool)  # the point's last accepted state was static
    for t in range(1, t_len):
        pt = p[:, t]
        cand = valid[:, t] & inside_image(pt, w, h, BORDER_TOLERANCE_PX) & ~gone
        expected = d[:, t]
        seen = observed_depth(depths[t], pt, expected, config.depth_radius_px)
        tol = np.maximum(config.depth_abs_m, config.depth_rel * expected)
        has_depth = seen > 0
        depth_ok = has_depth & (np.abs(seen - expected) <= tol)
        behind = has_depth & (seen > expected + tol)  # the background where the point was
        at_static_patch = sample_patches(grays[t], pt, config.patch)
        at_static = mean_abs_difference(template, at_static_patch)
        looks = np.where(
            flat,
            at_static <= config.max_flat_difference,
            patch_ncc(template, at_static_patch) >= config.min_ncc,
        )
        hypothesis = cand & depth_ok & looks
        tracked = vis[:, t]
        at_tracked = mean_abs_difference(template, sample_patches(grays[t], uv[:, t], config.patch))
        dist = np.linalg.norm(uv[:, t] - pt, axis=1)
        near = dist <= config.near_px
        better_near = at_static <= at_tracked + config.margin
        # the surroundings at p_t (a larger patch) still look like the query's: a moved arm's edges
        # show there even where the point's own patch is flat
        context_ok = np.ones(n, bool)
        if context is not None:
            around = sample_patches(grays[t], pt, config.context_patch)
            context_ok = mean_abs_difference(context, around) <= config.max_context_difference
        clearly_better = (at_static + config.far_margin < at_tracked) & (
            at_static <= config.far_ratio * at_tracked
        )
        better_far = clearly_better | (context_ok & better_near)
        take = hypothesis & np.where(tracked, np.where(near, better_near, better_far), context_ok)
        # the tracker clearly follows the point away from p_t (its patch matches better there)
        followed = tracked & ~near & ~flat & ~take & ~better_near
        if config.latch_moved:
            gone |= cand & (behind | followed)
        # After a static step, a tracked position far from p_t that is not clearly better is the
        # tracker's lag, not motion: the point is invisible there (it keeps its query position).
        lagging = was_static & tracked & ~take & ~near & ~followed
        if config.guard_release:
            vis[lagging, t] = False
        was_static = np.where(take, True, np.where(tracked & ~lagging, False, was_static))
        uv[take, t] = pt[take]
        static[take, t] = True
        revealed[take & ~tracked, t] = True
        vis[take, t] = True
    return StaticHoldResult(TrackResult(uv, vis), static, revealed)
