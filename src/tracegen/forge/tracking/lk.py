"""OpenCV Lucas-Kanade tracking that re-finds lost points (the default tracker).

Occlusion-aware (``tracking.occlusion.enabled``, default), every frame t:

1. *prediction*: OpenCV's DIS dense optical flow (forward and backward fields, cached per frame pair,
   so overlapping windows compute them once) predicts each visible point's position; lost points are
   predicted by the dominant frame-to-frame similarity of the visible textured points (the camera's
   motion; identity for a still camera), not by the flow at their pixel, which follows whatever
   covers them;
2. *visible textured points* follow chained LK from frame t-1 with the forward-backward check (as
   before); optionally (``chain_appearance_check``) their patch must still resemble the query patch;
3. *lost textured points* are looked for again by LK from their query-frame patch, starting at the
   prediction, and count as found within ``reacquire_radius_px`` where the patch matches the query
   patch (NCC >= ``min_ncc``), so points re-appear after an occlusion;
4. *still textured points* (``still_hold``): where the query patch still matches the frame at the
   query pixel within the frame's noise (measured from the accepted tracks' residuals), and not
   clearly worse than at the tracked position, the point is held at its query pixel, so LK's slow
   slide on weak texture and beside a moving arm does not accumulate; a point released from a hold
   is measured by LK from the query frame;
5. *flat points* (query patch without texture: LK cannot measure them, dense flow there is mostly
   interpolation) move by the agreeing displacement of their textured neighbours, or stay at their
   query pixel while the scene there is still (which wins while the neighbours' agreed displacement is
   below ``flat_follow_min_px``: their LK slide); either way only while their patch keeps its grey level.

A point that fails is invisible at that frame (it keeps its last good position in the result) and is
looked for again in every later frame.

Chained (``enabled=false``, the previous behaviour): LK frame to frame with a forward-backward check;
a failed step marks the point lost for the rest of the window.
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict

import numpy as np

from tracegen.errors import InputError
from tracegen.forge.config import OcclusionConfig, TrackingConfig
from tracegen.forge.tracking.base import TrackResult

MIN_SIMILARITY_POINTS = 3
"""Fewest visible points from which the frame-to-frame similarity of lost points is estimated."""
SIMILARITY_RANSAC_PX = 1.0
"""RANSAC inlier threshold (pixels) of that similarity."""
NCC_EPS = 1e-6
BORDER_TOLERANCE_PX = 0.5
"""A measurement this close outside the image still counts as inside (grid points lie on the border)."""


def inside_image(uv: np.ndarray, width: int, height: int, tolerance: float = 0.0) -> np.ndarray:
    """(M,) True where pixels uv (M, 2) are finite and inside [0, W-1] x [0, H-1] (+- tolerance)."""
    finite = np.isfinite(uv).all(axis=1)
    u = np.where(finite, uv[:, 0], -np.inf)
    v = np.where(finite, uv[:, 1], -np.inf)
    lo, hi_u, hi_v = -tolerance, width - 1 + tolerance, height - 1 + tolerance
    return finite & (u >= lo) & (u <= hi_u) & (v >= lo) & (v <= hi_v)


def sample_patches(gray: np.ndarray, uv: np.ndarray, side: int) -> np.ndarray:
    """Bilinear grey patches (M, side*side) float32 centred on pixels uv (M, 2) of gray (H, W)."""
    import cv2

    if len(uv) == 0:
        return np.zeros((0, side * side), np.float32)
    half = side // 2
    offsets = np.arange(-half, half + 1, dtype=np.float32)
    dy, dx = (a.ravel() for a in np.meshgrid(offsets, offsets, indexing="ij"))
    safe = np.nan_to_num(uv, nan=0.0, posinf=0.0, neginf=0.0).astype(np.float32)
    map_x = safe[:, :1] + dx[None]
    map_y = safe[:, 1:2] + dy[None]
    return cv2.remap(gray.astype(np.float32), map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def patch_ncc(template: np.ndarray, patches: np.ndarray) -> np.ndarray:
    """(M,) normalised cross-correlation of patches (M, P) with their templates (M, P)."""
    tc = template - template.mean(axis=1, keepdims=True)
    pc = patches - patches.mean(axis=1, keepdims=True)
    t_std = np.sqrt((tc**2).mean(axis=1))
    p_std = np.sqrt((pc**2).mean(axis=1))
    return (tc * pc).mean(axis=1) / (t_std * p_std + NCC_EPS)


def appearance_ok(template: np.ndarray, patches: np.ndarray, config: OcclusionConfig) -> np.ndarray:
    """(M,) True where patches (M, P) still look like their query templates (M, P).

    Textured templates (std >= ``texture_std``): NCC >= ``min_ncc``; flat ones: mean absolute grey
    difference <= ``max_flat_difference``.
    """
    ncc = patch_ncc(template, patches)
    flat = (template - template.mean(axis=1, keepdims=True)).std(axis=1) < config.texture_std
    mad = np.abs(template - patches).mean(axis=1)
    return np.where(flat, mad <= config.max_flat_difference, ncc >= config.min_ncc)


def sample_flow(flow: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear flow vectors (M, 2) of a dense flow field (H, W, 2) at pixels uv (M, 2)."""
    import cv2

    if len(uv) == 0:
        return np.zeros((0, 2))
    safe = np.nan_to_num(uv, nan=0.0, posinf=0.0, neginf=0.0).astype(np.float32)
    out = cv2.remap(
        flow, safe[:, :1], safe[:, 1:2], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
    )  # (M, 1, 2)
    return out.reshape(-1, 2).astype(np.float64)


def similarity_step(
    src: np.ndarray, dst: np.ndarray, fallback: np.ndarray | None = None
) -> np.ndarray | None:
    """The dominant 2x3 similarity mapping src (M, 2) to dst (M, 2) (RANSAC); ``fallback`` if none fits."""
    import cv2

    if len(src) >= MIN_SIMILARITY_POINTS:
        A, _ = cv2.estimateAffinePartial2D(
            src.astype(np.float32),
            dst.astype(np.float32),
            method=cv2.RANSAC,
            ransacReprojThreshold=SIMILARITY_RANSAC_PX,
        )
        if A is not None and np.isfinite(A).all():
            return A.astype(np.float64)
    return fallback


class LKTracker:
    name = "lk"

    def __init__(self, config: TrackingConfig) -> None:
        self.config = config
        self._flows: OrderedDict[tuple[bytes, bytes], tuple[np.ndarray, np.ndarray]] = OrderedDict()
        self._dis = None

    def _lk(self, prev, nxt, p0, guess=None):
        import cv2

        cfg = self.config
        criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, cfg.lk_max_iterations, cfg.lk_epsilon)
        p0 = np.ascontiguousarray(p0, dtype=np.float32).reshape(-1, 1, 2)
        kwargs = {}
        if guess is not None:
            guess = np.ascontiguousarray(guess, dtype=np.float32).reshape(-1, 1, 2)
            kwargs["flags"] = cv2.OPTFLOW_USE_INITIAL_FLOW
        p1, status, _ = cv2.calcOpticalFlowPyrLK(
            prev,
            nxt,
            p0,
            guess,
            winSize=(cfg.lk_window, cfg.lk_window),
            maxLevel=cfg.lk_levels,
            criteria=criteria,
            minEigThreshold=cfg.lk_min_eigen,
            **kwargs,
        )
        return p1.reshape(-1, 2).astype(np.float64), status.ravel() == 1

    def _flow_pair(self, prev: np.ndarray, nxt: np.ndarray, keys: tuple[bytes, bytes]):
        """Forward and backward DIS flow (H, W, 2) float32 between two grey frames, cached."""
        import cv2

        cached = self._flows.get(keys)
        if cached is not None:
            self._flows.move_to_end(keys)
            return cached
        if self._dis is None:
            self._dis = cv2.DISOpticalFlow_create(self.config.occlusion.dense_preset)
        pair = (self._dis.calc(prev, nxt, None), self._dis.calc(nxt, prev, None))
        self._flows[keys] = pair
        while len(self._flows) > max(2, self.config.window_frames):
            self._flows.popitem(last=False)
        return pair

    def track(self, frames: np.ndarray, queries: np.ndarray) -> TrackResult:
        """Tracks of queries (M, 2) pixels on frame 0 through frames (T, H, W, 3) uint8 RGB."""
        import cv2

        frames = np.asarray(frames)
        if frames.ndim != 4 or frames.shape[-1] != 3 or len(frames) < 1:
            raise InputError(f"frames: expected (T, H, W, 3) uint8 RGB, got {frames.shape}")
        queries = np.asarray(queries, dtype=np.float64).reshape(-1, 2)
        t_len, h, w = frames.shape[:3]
        m = len(queries)
        uv = np.zeros((m, t_len, 2), np.float64)
        vis = np.zeros((m, t_len), bool)
        uv[:, 0] = queries
        inside0 = inside_image(queries, w, h)
        vis[:, 0] = inside0
        if m == 0 or t_len == 1:
            return TrackResult(uv, vis)
        grays = [cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) for f in frames]
        if self.config.occlusion.enabled:
            self._track_occlusion_aware(grays, queries, inside0, uv, vis)
        else:
            self._track_chained(grays, queries, inside0, uv, vis)
        return TrackResult(uv, vis)

    def _track_chained(self, grays, queries, inside0, uv, vis) -> None:
        """The previous behaviour: frame-to-frame LK, forward-backward check, lost for good."""
        h, w = grays[0].shape
        current = queries.copy()
        alive = inside0.copy()
        for t in range(1, len(grays)):
            idx = np.nonzero(alive)[0]
            if len(idx):
                p1, st1 = self._lk(grays[t - 1], grays[t], current[idx])
                p0r, st2 = self._lk(grays[t], grays[t - 1], p1)
                fb = np.linalg.norm(p0r - current[idx], axis=1)
                ok = st1 & st2 & (fb <= self.config.fb_threshold) & inside_image(p1, w, h)
                current[idx[ok]] = p1[ok]
                alive[idx[~ok]] = False
            uv[:, t] = current
            vis[:, t] = alive

    def _track_occlusion_aware(self, grays, queries, inside0, uv, vis) -> None:
        """Dense-flow prediction, chained LK, re-acquisition from the query patch, flat points."""
        cfg = self.config.occlusion
        h, w = grays[0].shape
        keys = [hashlib.blake2b(np.ascontiguousarray(g).data, digest_size=16).digest() for g in grays]
        template = sample_patches(grays[0], queries, cfg.patch)
        t_centred = template - template.mean(axis=1, keepdims=True)
        flat = np.sqrt((t_centred**2).mean(axis=1)) < cfg.texture_std
        idx = np.nonzero(inside0)[0]
        if len(idx) == 0:
            return
        neighbours, near_enough = flat_neighbours(queries, flat & inside0, ~flat & inside0, (w, h), cfg)
        flat_idx = np.nonzero(flat & inside0)[0]
        textured_idx = np.nonzero(~flat & inside0)[0]
        last_good = queries.copy()
        ghost = queries.copy()  # where each point is expected (visible: its position)
        alive = inside0.copy()
        was_held = np.zeros(len(queries), bool)
        for t in range(1, len(grays)):
            flow_f, flow_b = self._flow_pair(grays[t - 1], grays[t], (keys[t - 1], keys[t]))
            step = sample_flow(flow_f, ghost)
            pred = ghost + step
            dense_ok = np.linalg.norm(step + sample_flow(flow_b, pred), axis=1) <= cfg.dense_fb_px
            src = alive & dense_ok & ~flat  # flat points carry no motion evidence
            A = similarity_step(ghost[src], pred[src], fallback=np.eye(2, 3))
            pred = np.where(alive[:, None], pred, ghost @ A[:, :2].T + A[:, 2])
            # Visible textured points: chained LK from the previous frame (starting at the dense-flow
            # prediction) with a forward-backward check, kept while the patch still resembles its
            # query patch at least loosely (NCC >= chain_min_ncc: an occluder's texture does not).
            cand = pred.copy()
            ok = np.zeros(len(pred), bool)
            chain = np.nonzero(alive & ~flat)[0]
            if len(chain):
                p1, st1 = self._lk(grays[t - 1], grays[t], last_good[chain])
                back, st2 = self._lk(grays[t], grays[t - 1], p1)
                fb = np.linalg.norm(back - last_good[chain], axis=1)
                good = (
                    st1 & st2 & (fb <= self.config.fb_threshold) & inside_image(p1, w, h, BORDER_TOLERANCE_PX)
                )
                if cfg.chain_appearance_check:
                    ncc = patch_ncc(template[chain], sample_patches(grays[t], p1, cfg.patch))
                    good &= ncc >= cfg.chain_min_ncc
                cand[chain[good]] = p1[good]
                ok[chain[good]] = True
            # Lost textured points are looked for again (every reacquire_every frames): LK from their
            # query patch, starting where they are expected, accepted within reacquire_radius_px where
            # the patch matches (NCC >= min_ncc).
            lost = np.nonzero(inside0 & ~ok & ~flat)[0] if t % cfg.reacquire_every == 0 else idx[:0]
            if len(lost):
                found, status = self._lk(grays[0], grays[t], queries[lost], pred[lost])
                good = status & (np.linalg.norm(found - pred[lost], axis=1) <= cfg.reacquire_radius_px)
                good &= inside_image(found, w, h, BORDER_TOLERANCE_PX)
                good &= appearance_ok(template[lost], sample_patches(grays[t], found, cfg.patch), cfg)
                cand[lost[good]] = found[good]
                ok[lost[good]] = True
            # Still textured points: where the query patch still matches the frame at the query pixel
            # (within this frame's noise) and no better elsewhere, the point has not moved.
            if cfg.still_hold and len(textured_idx):
                held = still_at_query(grays[t], queries, template, cand, ok, textured_idx, cfg)
                # ... only under a still camera: the tracked points' dominant similarity from the query
                # frame must move them by at most hold_max_camera_px (a moving camera holds nothing)
                tracked = np.nonzero(ok & ~flat)[0]
                camera = similarity_step(queries[tracked], cand[tracked])
                shift = np.inf if camera is None else camera_shift(camera, queries[inside0])
                if shift > cfg.hold_max_camera_px:
                    held[:] = False
                # A point released after a hold moved by less than the hold could see, so its chained
                # LK (which started from the query pixel) misses that: measure it from the query frame.
                released = np.nonzero(was_held & ~held & ok)[0]
                if len(released):
                    found, status = self._lk(grays[0], grays[t], queries[released], cand[released])
                    good = status & (
                        np.linalg.norm(found - cand[released], axis=1) <= cfg.reacquire_radius_px
                    )
                    good &= inside_image(found, w, h, BORDER_TOLERANCE_PX)
                    cand[released[good]] = found[good]
                cand[held] = queries[held]
                ok[held] = True
                was_held = held
            # Flat points (no evidence of their own): moved like their textured neighbours where those
            # agree, or kept in place while the camera and the dense flow there are still.
            if len(flat_idx):
                flat_pred, flat_ok = flat_prediction(
                    queries, cand, ok, flat_idx, textured_idx, neighbours, near_enough, pred, cfg
                )
                flat_ok &= inside_image(flat_pred, w, h, BORDER_TOLERANCE_PX)
                sel = flat_idx[flat_ok]
                keep = appearance_ok(
                    template[sel], sample_patches(grays[t], flat_pred[flat_ok], cfg.patch), cfg
                )
                cand[sel[keep]] = flat_pred[flat_ok][keep]
                ok[sel[keep]] = True
            last_good = np.where(ok[:, None], cand, last_good)
            ghost = np.where(ok[:, None], cand, pred)
            alive = ok
            uv[:, t] = last_good
            vis[:, t] = ok


def robust_difference(template: np.ndarray, patches: np.ndarray, quantile: float) -> np.ndarray:
    """(M,) ``quantile`` of the absolute grey differences of patches (M, P) from their templates (M, P).

    Below 1 it ignores that share of changed pixels (an arm entering the patch's edge)."""
    return np.quantile(np.abs(patches - template), quantile, axis=1)


def still_at_query(
    gray: np.ndarray,
    queries: np.ndarray,
    template: np.ndarray,
    cand: np.ndarray,
    ok: np.ndarray,
    textured_idx: np.ndarray,
    cfg: OcclusionConfig,
) -> np.ndarray:
    """(M,) True for the textured points (indices textured_idx) whose query patch (M, P) still matches
    gray (H, W) at their query pixel (M, 2) within the frame's noise, and not clearly worse than at
    their accepted candidate (M, 2; accepted: ok, M): they have not moved (``still_hold``).

    The noise is measured where the tracking is right, not where the points started: the residual of
    the query patch at the accepted candidates (its ``hold_noise_percentile``), so a moving camera,
    which changes every query pixel, holds nothing."""
    held = np.zeros(len(queries), bool)
    tex_ok = textured_idx[ok[textured_idx]]
    at_query = robust_difference(
        template[textured_idx], sample_patches(gray, queries[textured_idx], cfg.patch), cfg.hold_quantile
    )
    at_cand = np.full(len(queries), np.inf)
    if len(tex_ok):
        at_cand[tex_ok] = robust_difference(
            template[tex_ok], sample_patches(gray, cand[tex_ok], cfg.patch), cfg.hold_quantile
        )
        noise = float(np.percentile(at_cand[tex_ok], cfg.hold_noise_percentile))
    else:
        noise = 0.0
    limit = float(np.clip(cfg.hold_noise_factor * noise, cfg.hold_min_difference, cfg.hold_max_difference))
    held[textured_idx] = (at_query <= limit) & (at_query <= at_cand[textured_idx] + cfg.hold_margin * limit)
    return held


def camera_shift(similarity: np.ndarray, points: np.ndarray) -> float:
    """Median distance (pixels) by which a 2x3 similarity moves points (M, 2)."""
    if len(points) == 0:
        return 0.0
    moved = points @ similarity[:, :2].T + similarity[:, 2]
    return float(np.median(np.linalg.norm(moved - points, axis=1)))


def flat_neighbours(
    queries: np.ndarray, flat: np.ndarray, textured: np.ndarray, size: tuple[int, int], cfg: OcclusionConfig
) -> tuple[np.ndarray, np.ndarray]:
    """For each flat query (F of M), its ``flat_neighbours`` nearest textured queries (F, K) as indices
    into the textured ones, and (F, K) whether each lies within ``flat_neighbour_radius`` of it."""
    fq, tq = queries[flat], queries[textured]
    k = min(cfg.flat_neighbours, len(tq))
    if len(fq) == 0 or k == 0:
        return np.zeros((len(fq), 0), int), np.zeros((len(fq), 0), bool)
    dist = np.linalg.norm(fq[:, None] - tq[None], axis=-1)
    order = np.argsort(dist, axis=1)[:, :k]
    return order, np.take_along_axis(dist, order, axis=1) <= cfg.flat_neighbour_radius * max(size)


def flat_prediction(
    queries: np.ndarray,
    cand: np.ndarray,
    ok: np.ndarray,
    flat_idx: np.ndarray,
    textured_idx: np.ndarray,
    neighbours: np.ndarray,
    near_enough: np.ndarray,
    pred: np.ndarray,
    cfg: OcclusionConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """Positions (F, 2) of the flat points at this frame and whether they may be visible (F,).

    A flat point moves by the median displacement (from the query frame) of its accepted textured
    neighbours when at least ``flat_min_neighbours`` are near and all agree within
    ``flat_max_spread_px``; otherwise it stays at its dense-flow prediction only while that and the
    camera motion (the dominant similarity of the accepted textured points) stay within
    ``flat_max_shift_px`` of its query pixel. Where both hold, the still test wins while the neighbours'
    median displacement is below ``flat_follow_min_px`` (their LK slide, not motion).
    """
    fq = queries[flat_idx]
    if neighbours.shape[1] == 0:
        neighbours, near_enough = np.zeros((len(fq), 1), int), np.zeros((len(fq), 1), bool)
        textured_idx = np.zeros(1, int)
    disp = (cand - queries)[textured_idx][neighbours]  # (F, K, 2)
    use = near_enough & ok[textured_idx][neighbours]
    count = use.sum(axis=1)
    # median of the used neighbours per axis (sorting puts the unused, +inf, last)
    ranked = np.sort(np.where(use[..., None], disp, np.inf), axis=1)
    lo = np.maximum(count - 1, 0) // 2
    hi = np.maximum(count, 1) // 2
    pick = np.arange(len(fq))
    median = 0.5 * (ranked[pick, lo] + ranked[pick, np.minimum(hi, ranked.shape[1] - 1)])
    median = np.where((count > 0)[:, None], median, 0.0)
    spread = np.where(use, np.linalg.norm(disp - median[:, None], axis=-1), 0.0).max(axis=1)
    agree = (count >= cfg.flat_min_neighbours) & (spread <= cfg.flat_max_spread_px)
    accepted = np.nonzero(ok & ~np.isin(np.arange(len(ok)), flat_idx))[0]
    camera = similarity_step(queries[accepted], cand[accepted])
    dense = pred[flat_idx]
    if camera is None:  # the camera's motion is unknown: no point counts as still
        still = np.zeros(len(fq), bool)
    else:
        near = np.linalg.norm(fq @ camera[:, :2].T + camera[:, 2] - fq, axis=1)
        still = (near <= cfg.flat_max_shift_px) & (
            np.linalg.norm(dense - fq, axis=1) <= cfg.flat_max_shift_px
        )
    kept = fq if cfg.flat_still_at_query else dense
    # A still flat point does not follow its neighbours' agreed displacement while that is smaller than
    # flat_follow_min_px: such a displacement is the neighbours' LK slide, not motion.
    follow = agree & ~(still & (np.linalg.norm(median, axis=1) < cfg.flat_follow_min_px))
    out = np.where(follow[:, None], fq + median, np.where(still[:, None], kept, dense))
    return out, agree | still
