"""From a 3D trace to one end-effector path in the robot base frame.

1. **Select** the trace points that belong to the end-effector: when the robot state is known, the
   points whose query pixel lies near the *projected* gripper (TCP and points up the hand) at a
   similar depth, preferring the ones that move; otherwise the **dominant moving cluster** (points whose
   displacement tracks agree).
2. **Aggregate** them robustly: per step, a rigid fit (Kabsch with iterative outlier rejection) of the
   selected points from the query step to that step, applied to the gripper's start pose, so the TCP
   follows the local rigid motion; or, with ``orientation="fixed"`` (or too few / too clustered
   points), the robust median displacement with the orientation kept.

Shapes: N trace points, S valid steps. Frames: ``T_base_cam`` maps query-camera to robot-base
coordinates; all poses returned are ``T_base_tcp`` (4, 4).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from tracegen import geometry
from tracegen.control.config import PathConfig, SelectionConfig
from tracegen.errors import InputError
from tracegen.geometry import kabsch, make_transform, matrix_to_rotvec, rotation_angle, rotvec_to_matrix
from tracegen.trace import Trace

SelectionMethod = Literal["gripper", "moving-cluster", "none", "ee-track"]


@dataclass(frozen=True)
class Selection:
    """Which trace points stand for the end-effector.

    indices: (K,) point indices into the trace.  method: how they were found (``none``: no point moves
    and no gripper is known, so there is nothing to follow).  gripper_uv: (2,) projected TCP in pixels
    (gripper mode).  radius_m: the search radius that was finally used.
    """

    indices: np.ndarray
    method: SelectionMethod
    gripper_uv: np.ndarray | None = None
    radius_m: float = 0.0

    @property
    def count(self) -> int:
        return len(self.indices)


@dataclass(frozen=True)
class EEPath:
    """An end-effector path: ``poses`` (S, 4, 4) ``T_base_tcp`` per valid trace step, step 0 = start.

    inlier_fraction: (S,) share of selected points the rigid fit kept per step.
    orientation: ``kabsch`` if rotations were applied, else ``fixed``.  selection: the points used.
    """

    poses: np.ndarray
    selection: Selection
    inlier_fraction: np.ndarray
    orientation: Literal["kabsch", "fixed"]
    notes: list[str] = field(default_factory=list)

    @property
    def positions(self) -> np.ndarray:
        """(S, 3) TCP positions in the base frame (metres)."""
        return self.poses[:, :3, 3]

    @property
    def rotations(self) -> np.ndarray:
        """(S, 3, 3) TCP orientations in the base frame."""
        return self.poses[:, :3, :3]

    @property
    def length_m(self) -> float:
        return float(np.linalg.norm(np.diff(self.positions, axis=0), axis=1).sum())


def trace_points_base(trace: Trace, T_base_cam: np.ndarray) -> np.ndarray:
    """All points of the valid steps in the robot base frame: (N, S, 3) metres."""
    geometry.check_transform(np.asarray(T_base_cam, dtype=np.float64), name="T_base_cam")
    steps = max(trace.num_valid, 1)
    xyz_cam = trace.to_camera_xyz()[:, :steps]
    return geometry.transform_points(np.asarray(T_base_cam, dtype=np.float64), xyz_cam)


def _moving(points: np.ndarray, threshold: float) -> np.ndarray:
    """(N,) bool: the point's track leaves a ball of ``threshold`` metres around its start."""
    return np.linalg.norm(points - points[:, :1], axis=-1).max(axis=1) > threshold


def select_gripper_points(
    trace: Trace,
    T_base_cam: np.ndarray,
    T_base_tcp: np.ndarray,
    config: SelectionConfig | None = None,
) -> Selection:
    """Points near the projected gripper in the query frame (see :class:`SelectionConfig`).

    Falls back to :func:`select_moving_cluster` when no point is found up to ``max_radius_m``.
    """
    cfg = config or SelectionConfig()
    if trace.meta.K is None:
        raise InputError("trace.meta.K: intrinsics are needed to project the gripper into the image")
    T_base_cam = np.asarray(T_base_cam, dtype=np.float64)
    T_base_tcp = np.asarray(T_base_tcp, dtype=np.float64)
    geometry.check_transform(T_base_tcp, name="T_base_tcp")
    T_cam_base = geometry.invert_transform(T_base_cam)
    offsets = np.asarray(cfg.gripper_offsets_m, dtype=np.float64)
    centres_base = T_base_tcp[:3, 3] + offsets[:, None] * T_base_tcp[:3, 2]
    centres_cam = geometry.transform_points(T_cam_base, centres_base)
    in_front = centres_cam[:, 2] > 1e-3
    if not in_front.any():
        return select_moving_cluster(trace, T_base_cam, cfg, note="gripper behind the camera")
    centres_uvz = geometry.project_uvz(centres_cam[in_front], trace.meta.K)
    fx = float(trace.meta.K[0, 0])
    pix0 = trace.to_pixels()[:, 0]
    z0 = trace.uvz[:, 0, 2].astype(np.float64)
    points = trace_points_base(trace, T_base_cam)
    moving = _moving(points, cfg.moving_threshold_m)
    visible0 = trace.visible[:, 0]
    radius = cfg.gripper_radius_m
    while True:
        near = np.zeros(trace.num_points, bool)
        for u, v, zc in centres_uvz:
            r_px = fx * radius / zc
            close_px = np.hypot(pix0[:, 0] - u, pix0[:, 1] - v) < r_px
            near |= close_px & (np.abs(z0 - zc) < cfg.depth_tolerance_m) & visible0
        if (near & moving).sum() >= cfg.min_points or radius >= cfg.max_radius_m:
            break
        radius = min(radius * cfg.radius_growth, cfg.max_radius_m)
    # Moving points near the gripper are the gripper (and what it holds); if none moves, the trace
    # says the gripper stays, and the static points near it say where.
    chosen = near & moving if (near & moving).any() else near
    if not chosen.any():
        return select_moving_cluster(trace, T_base_cam, cfg, note="no trace point near the gripper")
    return Selection(np.flatnonzero(chosen), "gripper", centres_uvz[0, :2].copy(), radius)


def select_moving_cluster(
    trace: Trace, T_base_cam: np.ndarray, config: SelectionConfig | None = None, note: str = ""
) -> Selection:
    """The dominant moving cluster: the largest group of moving points whose displacement tracks agree.

    The seed is the moving point with the most neighbours (RMS difference of displacement tracks below
    ``cluster_tolerance_m``); the cluster is the seed's neighbourhood. Returns method ``none`` with no
    indices when nothing moves.
    """
    cfg = config or SelectionConfig()
    points = trace_points_base(trace, T_base_cam)
    moving = np.flatnonzero(_moving(points, cfg.moving_threshold_m))
    if len(moving) == 0:
        return Selection(np.zeros(0, int), "none")
    disp = points[moving] - points[moving, :1]  # (M, S, 3)
    flat = disp.reshape(len(moving), -1)
    sq = (flat**2).sum(axis=1)
    d2 = np.maximum(sq[:, None] + sq[None, :] - 2.0 * flat @ flat.T, 0.0) / max(disp.shape[1], 1)
    neighbours = d2 < cfg.cluster_tolerance_m**2
    counts = neighbours.sum(axis=1)
    travel = np.linalg.norm(disp, axis=-1).max(axis=1)
    seed = int(np.lexsort((-travel, -counts))[0])
    members = moving[neighbours[seed]]
    if len(members) < cfg.min_cluster_points:
        members = moving[np.argsort(-travel)[: cfg.min_cluster_points]]
    return Selection(np.sort(members), "moving-cluster")


def select_ee_points(
    trace: Trace,
    T_base_cam: np.ndarray,
    T_base_tcp: np.ndarray | None = None,
    config: SelectionConfig | None = None,
) -> Selection:
    """Gripper-based selection when ``T_base_tcp`` (robot state at the query frame) is known, else the
    dominant moving cluster."""
    if T_base_tcp is not None:
        return select_gripper_points(trace, T_base_cam, T_base_tcp, config)
    return select_moving_cluster(trace, T_base_cam, config)


def robust_rigid_motion(
    source: np.ndarray, target: np.ndarray, config: PathConfig | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rigid fit ``target ≈ R source + t`` of (K, 3) points with iterative outlier rejection.

    Returns (R, t, inliers (K,) bool). Residuals above ``max(inlier_threshold_m, inlier_mad_factor *
    1.4826 * MAD)`` are dropped and the fit repeated ``robust_iterations`` times.
    """
    cfg = config or PathConfig()
    inliers = np.ones(len(source), bool)
    R, t = kabsch(source, target)
    for _ in range(cfg.robust_iterations):
        residual = np.linalg.norm(target - (source @ R.T + t), axis=1)
        mad = 1.4826 * np.median(np.abs(residual - np.median(residual)))
        keep = residual <= max(cfg.inlier_threshold_m, cfg.inlier_mad_factor * mad)
        if keep.sum() < 3 or (keep == inliers).all():
            break
        inliers = keep
        R, t = kabsch(source[inliers], target[inliers])
    return R, t, inliers


def robust_translation(
    source: np.ndarray, target: np.ndarray, config: PathConfig | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Median displacement of (K, 3) correspondences after dropping outliers -> (t (3,), inliers (K,))."""
    cfg = config or PathConfig()
    disp = target - source
    med = np.median(disp, axis=0)
    dev = np.linalg.norm(disp - med, axis=1)
    mad = 1.4826 * np.median(np.abs(dev - np.median(dev)))
    # The median deviation is part of the bound, so at least half the points always stay.
    inliers = dev <= max(cfg.inlier_threshold_m, cfg.inlier_mad_factor * mad, float(np.median(dev)))
    return np.median(disp[inliers], axis=0), inliers


def _spread(points: np.ndarray) -> float:
    """Second singular value of the centred points / sqrt(K): how far from collinear they are (m)."""
    centred = points - points.mean(axis=0)
    sv = np.linalg.svd(centred, compute_uv=False)
    return float(sv[1] / np.sqrt(len(points))) if len(sv) > 1 else 0.0


def _smooth(values: np.ndarray, window: int) -> np.ndarray:
    """Centred moving average along axis 0 with a window that shrinks at the ends (endpoints kept)."""
    if window <= 1 or len(values) < 3:
        return values
    out = values.copy()
    half = window // 2
    for i in range(1, len(values) - 1):
        h = min(half, i, len(values) - 1 - i)
        out[i] = values[i - h : i + h + 1].mean(axis=0)
    return out


def aggregate_path(
    trace: Trace,
    T_base_cam: np.ndarray,
    selection: Selection,
    T_base_tcp0: np.ndarray | None = None,
    config: PathConfig | None = None,
) -> EEPath:
    """The TCP path (one pose per valid step) that follows the selected points' motion.

    T_base_tcp0: the gripper's pose at the query frame. When unknown (no robot state), the path
    starts at the selection's centroid with the base frame's orientation flipped to point down (z of
    the tool towards -z of the base), the usual top-down grasp.
    """
    cfg = config or PathConfig()
    points = trace_points_base(trace, T_base_cam)
    steps = points.shape[1]
    notes: list[str] = []
    if T_base_tcp0 is None:
        if selection.count == 0:
            raise InputError("end-effector path: no robot state and no moving point in the trace")
        start = make_transform(np.diag([1.0, -1.0, -1.0]), points[selection.indices, 0].mean(axis=0))
        notes.append("start pose from the selected points' centroid (top-down)")
    else:
        start = np.asarray(T_base_tcp0, dtype=np.float64)
        geometry.check_transform(start, name="T_base_tcp0")
    if selection.count == 0:
        notes.append("no point to follow: the path holds the start pose")
        return EEPath(np.repeat(start[None], steps, axis=0), selection, np.ones(steps), "fixed", notes)
    sel = points[selection.indices]  # (K, S, 3)
    use_rotation = (
        cfg.orientation == "kabsch"
        and selection.count >= cfg.min_kabsch_points
        and _spread(sel[:, 0]) >= cfg.min_kabsch_spread_m
    )
    if cfg.orientation == "kabsch" and not use_rotation:
        notes.append(f"orientation fixed: {selection.count} points too few or too close for a rigid fit")
    translations = np.zeros((steps, 3))
    rotvecs = np.zeros((steps, 3))
    inlier_fraction = np.ones(steps)
    centroid0 = sel[:, 0].mean(axis=0)
    if use_rotation:
        residuals = []
        for s in range(1, steps):
            R, t, inliers = robust_rigid_motion(sel[:, 0], sel[:, s], cfg)
            fit = sel[inliers, 0] @ R.T + t - sel[inliers, s]
            residuals.append(float(np.sqrt((fit**2).sum(axis=1).mean())))
            angle = float(rotation_angle(R))
            if angle > cfg.max_rotation_rad:
                R = rotvec_to_matrix(matrix_to_rotvec(R) * (cfg.max_rotation_rad / angle))
                t = sel[inliers, s].mean(axis=0) - R @ sel[inliers, 0].mean(axis=0)
            rotvecs[s] = matrix_to_rotvec(R)
            # The motion as a rotation about the selection's start centroid plus a translation.
            translations[s] = R @ centroid0 + t - centroid0
            inlier_fraction[s] = inliers.mean()
        if residuals and np.median(residuals) > cfg.max_rigid_residual_m:
            use_rotation = False
            notes.append(
                f"orientation fixed: the points do not move rigidly (residual {np.median(residuals):.3f} m)"
            )
    if not use_rotation:
        rotvecs[:] = 0.0
        for s in range(1, steps):
            translations[s], inliers = robust_translation(sel[:, 0], sel[:, s], cfg)
            inlier_fraction[s] = inliers.mean()
    translations = _smooth(translations, cfg.smooth_window)
    rotvecs = _smooth(rotvecs, cfg.smooth_window)
    poses = np.empty((steps, 4, 4))
    for s in range(steps):
        R = rotvec_to_matrix(rotvecs[s])
        # Motion M_s = rotate about centroid0 by R, then translate; applied to the start pose.
        motion = make_transform(R, centroid0 + translations[s] - R @ centroid0)
        poses[s] = motion @ start
    return EEPath(poses, selection, inlier_fraction, "kabsch" if use_rotation else "fixed", notes)


def end_effector_track(trace: Trace) -> np.ndarray | None:
    """The trace's own end-effector track, ``meta.extra["ee_uvz"]`` as (L+1, 3), or None without one.

    Forged traces of robot recordings carry the logged one, traces predicted by a model with
    ``fusion.ee_track`` the predicted one (docs/data-format.md)."""
    raw = trace.meta.extra.get("ee_uvz")
    if raw is None:
        return None
    track = np.asarray(raw, dtype=np.float64)
    if track.shape != (trace.num_steps, 3) or not np.isfinite(track).all():
        raise InputError(
            f"trace.meta.extra.ee_uvz: expected finite ({trace.num_steps}, 3), got {track.shape}"
        )
    return track


def path_from_ee_track(
    trace: Trace,
    track: np.ndarray,
    T_base_cam: np.ndarray,
    T_base_tcp0: np.ndarray | None = None,
    config: PathConfig | None = None,
) -> EEPath:
    """The TCP path that moves as the end-effector track (L+1, 3) does: the start pose translated by the
    track's displacement in the base frame (orientation kept), one pose per valid trace step.

    Without robot state the path starts at the track's own start, pointing down."""
    cfg = config or PathConfig()
    if trace.meta.K is None:
        raise InputError("trace.meta.K: intrinsics are needed to lift the end-effector track to 3D")
    steps = max(trace.num_valid, 1)
    w, h = trace.meta.image_size
    pixels = np.stack([track[:steps, 0] * w, track[:steps, 1] * h], axis=-1)
    K = np.asarray(trace.meta.K, dtype=np.float64)
    rays = np.linalg.solve(K, np.concatenate([pixels, np.ones((steps, 1))], axis=1).T).T
    cam = rays * track[:steps, 2:3]
    base = geometry.transform_points(np.asarray(T_base_cam, dtype=np.float64), cam)
    translations = _smooth(base - base[:1], cfg.smooth_window)
    notes = ["followed the trace's end-effector track"]
    if T_base_tcp0 is None:
        start = make_transform(np.diag([1.0, -1.0, -1.0]), base[0])
        notes.append("start pose from the track's start (top-down)")
    else:
        start = np.asarray(T_base_tcp0, dtype=np.float64)
        geometry.check_transform(start, name="T_base_tcp0")
    poses = np.repeat(start[None], steps, axis=0)
    poses[:, :3, 3] += translations
    selection = Selection(np.zeros(0, int), "ee-track")
    return EEPath(poses, selection, np.ones(steps), "fixed", notes)


def ee_path_from_trace(
    trace: Trace,
    T_base_cam: np.ndarray,
    T_base_tcp0: np.ndarray | None = None,
    selection_config: SelectionConfig | None = None,
    path_config: PathConfig | None = None,
) -> EEPath:
    """The end-effector's own track when the trace carries one and ``selection.use_ee_track`` (see
    :func:`path_from_ee_track`), else select the end-effector points and aggregate them
    (``select_ee_points`` + ``aggregate_path``)."""
    if not trace.has_depth:
        raise InputError("end-effector path: the trace has no depth (2D-only); a 3D path needs z")
    cfg = selection_config or SelectionConfig()
    track = end_effector_track(trace) if cfg.use_ee_track else None
    if track is not None:
        return path_from_ee_track(trace, track, T_base_cam, T_base_tcp0, path_config)
    selection = select_ee_points(trace, T_base_cam, T_base_tcp0, selection_config)
    return aggregate_path(trace, T_base_cam, selection, T_base_tcp0, path_config)
