"""RGB-D odometry: per-frame camera poses from tracked points and depth (robust Kabsch, then PnP).

For each frame t of a window, tracked points visible in the query frame and in frame t are lifted
with both frames' depth. A RANSAC over 3-point Kabsch fits gives the rigid motion of the dominant
(static) scene and rejects moving points (hands, robots, objects); PnP RANSAC on the inliers'
query-frame 3D points and frame-t pixels then refines it (sub-pixel 2D tracks are more precise
than sensor depth). Poses are ``T_world_cam`` with the world frame = the query camera, so the
query frame's pose is the identity and no drift accumulates inside a window.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tracegen import geometry
from tracegen.forge.config import OdometryConfig
from tracegen.trace import sample_depth_at

MIN_POINTS_FOR_FIT = 3


def ransac_kabsch(
    src: np.ndarray, dst: np.ndarray, config: OdometryConfig, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Robust (R, t) with dst ≈ R src + t and the inlier mask (M,); all hypotheses scored at once."""
    m = len(src)
    if m < MIN_POINTS_FOR_FIT:
        return np.eye(3), np.zeros(3), np.zeros(m, bool)
    thr = np.maximum(config.inlier_abs_m, config.inlier_rel * np.abs(dst[:, 2]))
    samples = rng.integers(0, m, (config.ransac_iterations, MIN_POINTS_FOR_FIT))
    a, b, c = samples.T
    samples = samples[(a != b) & (a != c) & (b != c)]  # 3 distinct points per hypothesis
    R, t = geometry.kabsch(src[samples], dst[samples])
    pred = np.einsum("kij,mj->kmi", R, src) + t[:, None, :]
    inliers = np.linalg.norm(pred - dst[None], axis=-1) < thr[None]
    best = inliers[np.argmax(inliers.sum(axis=1))]
    if best.sum() < MIN_POINTS_FOR_FIT:
        return np.eye(3), np.zeros(3), np.zeros(m, bool)
    for _ in range(2):  # refit on inliers, then re-select
        R1, t1 = geometry.kabsch(src[best], dst[best])
        best_new = np.linalg.norm(src @ R1.T + t1 - dst, axis=-1) < thr
        if best_new.sum() < MIN_POINTS_FOR_FIT:
            break
        best = best_new
    R1, t1 = geometry.kabsch(src[best], dst[best])
    return R1, t1, best


@dataclass
class OdometryResult:
    """T_world_cam (T, 4, 4) with world = query camera; failed (T,) frames; inliers (T,) counts;
    used / inlier_mask (T, M): the points each frame's fit used and those it kept as inliers."""

    T_world_cam: np.ndarray
    failed: np.ndarray
    inliers: np.ndarray
    used: np.ndarray | None = None
    inlier_mask: np.ndarray | None = None


def _pnp_refine(
    obj: np.ndarray, img: np.ndarray, K: np.ndarray, T_cam_ref: np.ndarray, config: OdometryConfig
) -> tuple[np.ndarray, int] | None:
    import cv2

    rvec, _ = cv2.Rodrigues(T_cam_ref[:3, :3])
    tvec = T_cam_ref[:3, 3].reshape(3, 1).copy()
    ok, rvec, tvec, inl = cv2.solvePnPRansac(
        obj.astype(np.float64),
        img.astype(np.float64),
        K,
        None,
        rvec=rvec,
        tvec=tvec,
        useExtrinsicGuess=True,
        iterationsCount=100,
        reprojectionError=config.pnp_reprojection_px,
        confidence=0.999,
        flags=cv2.SOLVEPNP_ITERATIVE,
    )
    if not ok or inl is None or len(inl) < config.min_inliers:
        return None
    inl = inl.ravel()
    rvec, tvec = cv2.solvePnPRefineLM(
        obj[inl].astype(np.float64), img[inl].astype(np.float64), K, None, rvec, tvec
    )
    R, _ = cv2.Rodrigues(rvec)
    return geometry.make_transform(R, tvec.ravel()), len(inl)


def estimate_poses(
    uv: np.ndarray,
    visible: np.ndarray,
    depths: np.ndarray,
    K: np.ndarray,
    config: OdometryConfig,
    points: np.ndarray | None = None,
) -> OdometryResult:
    """Camera poses of a window from tracks (M, T, 2) + visibility (M, T), depths (T, H, W) m, K (T, 3, 3).

    ``points`` (M,) bool restricts the fits to those points (e.g. the background). Frames whose fit
    has fewer than ``config.min_inliers`` inliers are marked failed and keep the previous frame's pose.
    """
    rng = np.random.default_rng(config.seed)
    m, t_len, _ = uv.shape
    poses = np.repeat(np.eye(4)[None], t_len, axis=0)
    failed = np.zeros(t_len, bool)
    counts = np.zeros(t_len, int)
    counts[0] = m
    d0 = sample_depth_at(depths[0], uv[:, 0])
    good0 = visible[:, 0] & (d0 > 0) & np.isfinite(d0)
    if points is not None:
        good0 &= points
    used = np.zeros((t_len, m), bool)
    inlier_mask = np.zeros((t_len, m), bool)
    P0 = np.zeros((m, 3))
    P0[good0] = geometry.unproject(uv[good0, 0], d0[good0], K[0])
    for t in range(1, t_len):
        dt = sample_depth_at(depths[t], uv[:, t])
        sel = good0 & visible[:, t] & (dt > 0) & np.isfinite(dt)
        if sel.sum() < config.min_inliers:
            failed[t] = True
            poses[t] = poses[t - 1]
            continue
        Pt = geometry.unproject(uv[sel, t], dt[sel], K[t])
        R, tr, inl = ransac_kabsch(Pt, P0[sel], config, rng)  # maps frame-t camera -> query camera
        used[t] = sel
        inlier_mask[t, np.nonzero(sel)[0][inl]] = True
        if inl.sum() < config.min_inliers:
            failed[t] = True
            poses[t] = poses[t - 1]
            continue
        T_ref_cam = geometry.make_transform(R, tr)
        counts[t] = int(inl.sum())
        if config.pnp_refine:
            obj, img = P0[sel][inl], uv[sel, t][inl]
            refined = _pnp_refine(obj, img, K[t], geometry.invert_transform(T_ref_cam), config)
            if refined is not None:
                T_ref_cam = geometry.invert_transform(refined[0])
                counts[t] = refined[1]
        poses[t] = T_ref_cam
    return OdometryResult(poses, failed, counts, used, inlier_mask)
