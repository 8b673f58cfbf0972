"""Camera motion only where the camera moves: still detection, background-only fits, the per-sample record."""

from __future__ import annotations

import json

import numpy as np

from tracegen.forge.config import CameraMotionConfig, tiny_config, with_overrides
from tracegen.forge.depth_pose.camera_motion import background_mask, is_still
from tracegen.forge.forger import EpisodeForger
from tracegen.forge.homography import camera_homographies, fit_homographies
from tracegen.forge.sources import discover
from tracegen.forge.tracking.base import TrackResult

T = 12


def tracks(background: int, moving: int, camera_px: float, object_px: float, seed: int = 0):
    """Background points shifted by ``camera_px`` per frame (u), object points by ``object_px`` (v)."""
    rng = np.random.default_rng(seed)
    start = rng.uniform(10, 90, (background + moving, 2))
    steps = np.arange(T)[None, :, None]
    uv = np.repeat(start[:, None], T, axis=1)
    uv[:background, :, 0] += camera_px * steps[0, :, 0]
    uv[background:, :, 1] += object_px * steps[0, :, 0]
    uv += rng.normal(0, 0.02, uv.shape)
    return uv, np.ones(uv.shape[:2], bool)


def test_a_still_camera_is_detected_although_an_arm_moves():
    uv, vis = tracks(background=60, moving=40, camera_px=0.0, object_px=3.0)
    assert is_still(uv, vis, (100, 100), CameraMotionConfig())
    uv, vis = tracks(background=60, moving=40, camera_px=1.0, object_px=3.0)
    assert not is_still(uv, vis, (100, 100), CameraMotionConfig())


def test_background_mask_keeps_points_that_fit_most_frames():
    seen = np.ones((T, 3), bool)
    inliers = np.ones((T, 3), bool)
    inliers[1:4, 1] = False  # lost a few frames' RANSAC: still background
    inliers[2:, 2] = False  # fits only by chance: moving
    assert background_mask(inliers, seen, 0.5).tolist() == [True, True, False]


def test_background_only_fit_ignores_a_moving_region_that_wins_some_frames():
    """Frames 1-3: part of the background is hidden and the (larger) moving region wins RANSAC."""
    uv, vis = tracks(background=50, moving=40, camera_px=1.0, object_px=2.5)
    vis[:20, 1:4] = False
    track = TrackResult(uv, vis)
    config = tiny_config().depth_pose
    size = (100, 130)

    def background_error(H):
        pts = np.concatenate([uv[20:50], np.ones((30, T, 1))], axis=-1)
        mapped = np.einsum("tij,ntj->nti", H, pts)
        return np.abs(mapped[..., :2] / mapped[..., 2:] - uv[20:50, :1]).max()

    plain = fit_homographies(track, size, config.homography_smoothing).H
    assert background_error(plain) > 2.0  # the moving region became "camera" motion in frames 1-3
    refit, failed = camera_homographies(track, size, config)
    assert background_error(refit) < 0.3 and not failed.any()


def test_each_sample_records_whether_the_camera_was_still(rgbd_root):
    for backend in ("none", "rgbd-odometry"):
        config = with_overrides(tiny_config(), depth_pose={"backend": backend})
        motions = {}
        for ref in discover(rgbd_root):
            rows = EpisodeForger(config).forge(ref).rows
            assert rows, (backend, ref.name)
            motions[ref.name] = {json.loads(r["meta_json"])["extra"]["camera_motion"] for r in rows}
        assert motions == {"fixed": {"still"}, "handheld": {"estimated"}}, backend
    config = with_overrides(tiny_config(), depth_pose={"backend": "sensor"})
    ref = next(r for r in discover(rgbd_root) if r.name == "handheld")
    rows = EpisodeForger(config).forge(ref).rows
    assert {json.loads(r["meta_json"])["extra"]["camera_motion"] for r in rows} == {"sensor"}
