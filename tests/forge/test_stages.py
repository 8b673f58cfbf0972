"""Each stage on tiny synthetic inputs with known answers: tracking, odometry, lift, chunking."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from tracegen import geometry
from tracegen.errors import BackendUnavailableError
from tracegen.forge.chunking import Chunk, chunks_from_events, chunks_from_motion, frame_motion
from tracegen.forge.config import ChunkingConfig, OdometryConfig, TrackingConfig
from tracegen.forge.depth_pose.odometry import estimate_poses, ransac_kabsch
from tracegen.forge.episode import Event
from tracegen.forge.lift import forward_fill, lift_2d, lift_with_depth
from tracegen.forge.synthetic import rotation_xyz, texture
from tracegen.forge.tracking import make_tracker
from tracegen.forge.tracking.base import TrackResult
from tracegen.geometry import kabsch
from tracegen.trace import TraceMeta, query_grid


def shifted_frames(shift=(1.5, -0.75), steps=6, size=96):
    """A textured image translated by ``shift`` pixels per frame (exact known tracks)."""
    import cv2

    tex = texture(192, seed=3)
    frames = []
    for k in range(steps):
        M = np.array([[1.0, 0, shift[0] * k - 40], [0, 1.0, shift[1] * k - 40]])
        frames.append(cv2.warpAffine(tex, M, (size, size), flags=cv2.INTER_LINEAR))
    return np.stack(frames)


def test_lk_recovers_a_known_translation():
    frames = shifted_frames()
    queries = query_grid(96, 96, 6)
    queries = queries[(queries.min(axis=1) > 5) & (queries.max(axis=1) < 85)]  # stay inside the image
    result = make_tracker(TrackingConfig()).track(frames, queries)
    expected = queries[:, None, :] + np.arange(6)[None, :, None] * np.array([1.5, -0.75])
    assert result.visible.all()
    assert np.abs(result.uv - expected).max() < 0.1


def test_lk_marks_points_that_leave_the_image_invisible_and_keeps_them_finite():
    frames = shifted_frames(shift=(6.0, 0.0), steps=6)
    queries = np.array([[93.0, 48.0], [40.0, 48.0]])
    result = make_tracker(TrackingConfig()).track(frames, queries)
    assert not result.visible[0, -1] and result.visible[1, -1]
    assert np.isfinite(result.uv).all()


def test_lk_forward_backward_check_flags_an_unmatched_frame():
    frames = shifted_frames(steps=4)
    frames[2] = np.random.default_rng(0).integers(0, 255, frames[2].shape, dtype=np.uint8)  # scene cut
    queries = query_grid(96, 96, 5)
    queries = queries[(queries.min(axis=1) > 5) & (queries.max(axis=1) < 85)]
    result = make_tracker(TrackingConfig()).track(frames, queries)
    assert result.visible[:, 1].mean() > 0.9
    assert result.visible[:, 2].mean() < 0.3


def test_cotracker_unavailable_gives_a_clear_error(tmp_path):
    config = replace(TrackingConfig(), backend="cotracker3", cotracker_repo=str(tmp_path / "missing"))
    with pytest.raises(BackendUnavailableError, match="cotracker_repo"):
        make_tracker(config)


def random_rigid(rng):
    return geometry.make_transform(rotation_xyz(*rng.normal(0, 0.2, 3)), rng.normal(0, 0.3, 3))


def test_kabsch_is_exact_and_ransac_rejects_moving_points():
    rng = np.random.default_rng(0)
    T = random_rigid(rng)
    src = rng.uniform(-1, 1, (60, 3)) + np.array([0.0, 0.0, 3.0])
    dst = geometry.transform_points(T, src)
    R, t = kabsch(src, dst)
    np.testing.assert_allclose(geometry.make_transform(R, t), T, atol=1e-9)
    dst_bad = dst.copy()
    dst_bad[:20] += rng.normal(0, 0.3, (20, 3))  # a third of the points move (a hand, an object)
    R, t, inliers = ransac_kabsch(src, dst_bad, OdometryConfig(), rng)
    assert inliers[20:].all() and not inliers[:20].any()
    np.testing.assert_allclose(geometry.make_transform(R, t), T, atol=1e-6)


def test_odometry_recovers_a_hand_held_camera_from_tracks_and_depth(scenes):
    scene = scenes["handheld"]
    frames = [scene.render(t) for t in range(scene.num_frames)]
    rgb = np.stack([f[0] for f in frames])
    depth = np.stack([f[1] for f in frames])
    track = make_tracker(TrackingConfig()).track(rgb, query_grid(scene.width, scene.height, 12))
    K = np.repeat(scene.K[None], scene.num_frames, axis=0)
    result = estimate_poses(track.uv, track.visible, depth, K, OdometryConfig())
    truth = geometry.invert_transform(scene.T_world_cam[0])[None] @ scene.T_world_cam  # world = query camera
    assert not result.failed.any()
    assert np.abs(result.T_world_cam[:, :3, 3] - truth[:, :3, 3]).max() < 0.01  # metres
    assert np.abs(result.T_world_cam[:, :3, :3] - truth[:, :3, :3]).max() < 0.01


def test_forward_fill_holds_the_last_good_value():
    values = np.arange(5, dtype=float)[None, :, None].repeat(2, 0)
    good = np.array([[True, False, True, False, False], [False, True, True, True, True]])
    out = forward_fill(values, good)[..., 0]
    np.testing.assert_array_equal(out, [[0, 0, 2, 2, 2], [1, 1, 2, 3, 4]])


def test_lift_compensates_a_moving_camera_so_static_points_stay_constant(scenes):
    """Exact tracks of static wall points under a hand-held camera: constant (u, v, z) in the query camera
    with compensation, moving without it."""
    scene = scenes["handheld"]
    uv0 = query_grid(scene.width, scene.height, 6)
    gt, seen = scene.ground_truth(0, uv0, scene.num_frames)  # (N, T, 3) in the query camera
    # Pixel tracks in each frame's own camera, from the exact world points.
    T_world_ref = scene.T_world_cam[0]
    world = geometry.transform_points(T_world_ref, geometry.unproject(gt[..., :2], gt[..., 2], scene.K))
    cam = geometry.transform_points(geometry.invert_transform(scene.T_world_cam)[None], world)
    uv_t = geometry.project(cam, scene.K)
    depths = np.stack([scene.render(t)[1] for t in range(scene.num_frames)])
    static = (np.abs(gt[:, -1] - gt[:, 0]).max(axis=1) < 1e-6) & (np.abs(gt[:, 0, 2] - 2.0) < 0.5)
    track = TrackResult(uv_t[static], seen[static])
    K = np.repeat(scene.K[None], scene.num_frames, axis=0)
    meta = TraceMeta(image_size=(scene.width, scene.height), K=scene.K)
    compensated = lift_with_depth(track, depths, K, scene.T_world_cam, meta)
    spread = np.ptp(compensated.to_pixels()[compensated.visible.all(axis=1)], axis=1).max()
    assert spread < 0.6  # pixels (depth sampled at the nearest pixel)
    raw = lift_with_depth(track, depths, K, scene.T_world_cam, meta, compensate=False)
    assert np.ptp(raw.to_pixels(), axis=1).max() > 5.0


def test_lift_2d_gives_a_2d_only_trace_and_applies_homographies():
    uv = np.array([[[10.0, 10.0], [12.0, 10.0], [14.0, 10.0]]])
    track = TrackResult(uv, np.ones((1, 3), bool))
    meta = TraceMeta(image_size=(40, 20))
    trace = lift_2d(track, meta)
    assert not trace.has_depth and trace.meta.K is None
    H = np.stack([np.eye(3), geometry.make_transform(np.eye(3), np.zeros(3))[:3, :3]] * 1 + [np.eye(3)])
    H[1, 0, 2] = -2.0
    H[2, 0, 2] = -4.0  # camera panned: removing it leaves a static point
    still = lift_2d(track, meta, H)
    np.testing.assert_allclose(still.to_pixels()[0, :, 0], [10.0, 10.0, 10.0], atol=1e-5)


def test_chunks_from_events_sorts_clips_and_trims_overlaps():
    events = [Event("place", 10, 30), Event("reach", 0, 12), Event("tail", 25, 99)]
    assert chunks_from_events(events, 40) == [
        Chunk(0, 12, "reach"),
        Chunk(12, 30, "place"),
        Chunk(30, 40, "tail"),
    ]


def test_chunks_from_motion_drops_still_spans_and_splits_at_pauses():
    cfg = replace(ChunkingConfig(), pause_frames=5, min_chunk_frames=3, margin_frames=1, still_threshold=0.01)
    motion = np.array([0.0] * 6 + [0.05] * 8 + [0.0] * 7 + [0.05] * 2 + [0.0, 0.05, 0.05] + [0.0] * 6)
    indices = list(range(0, 2 * len(motion), 2))  # source frame numbers of a stride-2 sampling
    chunks, dropped = chunks_from_motion(indices, motion, cfg)
    assert [(c.start, c.end) for c in chunks] == [(10, 30), (40, 54)]
    assert dropped == len(motion) - 10 - 7


def test_frame_motion_ignores_camera_motion_but_sees_object_motion():
    import cv2

    cfg = ChunkingConfig()
    frames = shifted_frames(shift=(3.0, 1.0), steps=2)
    gray = [cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) for f in frames]
    assert frame_motion(gray[0], gray[1], cfg) < 0.002  # a global shift is camera motion
    moved = gray[1].copy()
    moved[30:70, 30:70] = np.roll(gray[0][30:70, 30:70], 6, axis=1)  # a patch moves on its own
    assert frame_motion(gray[0], moved, cfg) > 0.01


def test_implausible_homographies_are_refused():
    from tracegen.forge.homography import plausible_homography

    assert plausible_homography(np.eye(3), (100, 80))
    shift = np.array([[1.0, 0, 5], [0, 1, -3], [0, 0, 1]])
    assert plausible_homography(shift, (100, 80))
    assert not plausible_homography(np.diag([0.2, 0.2, 1.0]), (100, 80))  # collapses the image
    flip = np.array([[1.0, 0, 0], [0, 1, 0], [0.02, 0, 1]])  # horizon through the image
    assert not plausible_homography(flip, (100, 80))


def test_depth_jumps_mark_points_that_slip_across_an_edge():
    from tracegen.forge.lift import depth_consistent

    # point 0 slips onto a nearer surface and back; point 1 approaches the camera smoothly
    depth = np.array([[2.0, 2.0, 1.2, 1.2, 2.0], [1.0, 1.03, 1.06, 1.09, 1.12]])
    ok = depth_consistent(depth, np.ones_like(depth, bool), 0.05, 0.1)
    np.testing.assert_array_equal(ok[0], [True, True, False, False, True])
    assert ok[1].all()  # smooth motion towards the camera is kept


def test_homography_smoothing_removes_jitter_but_keeps_a_steady_pan():
    from tracegen.forge.homography import smooth_homographies

    t = np.arange(12)
    pan = np.stack([np.array([[1.0, 0, -2.0 * k], [0, 1, 0], [0, 0, 1]]) for k in t])
    jitter = pan.copy()
    jitter[1:, 0, 2] += np.where(t[1:] % 2, 1.5, -1.5)
    smooth = smooth_homographies(jitter, (100, 80), 5)
    np.testing.assert_allclose(smooth_homographies(pan, (100, 80), 5)[3:-3], pan[3:-3], atol=1e-6)
    assert np.abs(smooth[3:-3, 0, 2] - pan[3:-3, 0, 2]).max() < 0.5  # jitter of 1.5 px cut to < 0.5


def test_continuous_depth_keeps_a_rim_point_on_its_object():
    from tracegen.forge.lift import sample_depth_continuous

    # a 1 m object occupies columns < 10 of a 3 m background; point 0 sits on the object's rim and its
    # tracked pixel lands one pixel outside it at step 1; point 1 is a background point
    depths = np.full((3, 20, 20), 3.0)
    depths[:, :, :10] = 1.0
    depths[2, :, :10] = 0.9  # the object then comes 10 cm closer
    uv = np.array([[[9.0, 5.0], [10.0, 5.0], [10.0, 5.0]], [[15.0, 5.0], [15.0, 5.0], [15.0, 5.0]]])
    np.testing.assert_allclose(sample_depth_continuous(depths, uv, 2), [[1.0, 1.0, 0.9], [3.0, 3.0, 3.0]])
    np.testing.assert_allclose(sample_depth_continuous(depths, uv, 0), [[1.0, 3.0, 3.0], [3.0, 3.0, 3.0]])


def test_continuous_depth_skips_holes_and_gives_zero_when_all_are_holes():
    from tracegen.forge.lift import sample_depth_continuous

    depths = np.full((2, 10, 10), 2.0)
    depths[1, 4:7, 4:7] = 0.0
    depths[1, 5, 5] = np.nan
    uv = np.array([[[5.0, 5.0], [5.0, 5.0]]])
    assert sample_depth_continuous(depths, uv, 1)[0, 1] == 0.0  # every candidate is a hole
    assert sample_depth_continuous(depths, uv, 2)[0, 1] == 2.0  # the ring around the hole
