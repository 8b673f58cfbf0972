"""tracegen.trace: the shared trace type, increments, normalisation, speed retargeting, files."""

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from tracegen import geometry as g
from tracegen import trace as tr
from tracegen.errors import InputError

SPEC = tr.TraceSpec()


def make_meta(**kw) -> tr.TraceMeta:
    return tr.TraceMeta(image_size=(256, 192), K=g.intrinsics_from_fov(256, 192, 1.0), **kw)


def linear_tracks(n: int, steps: int, velocity: np.ndarray, start_z: float = 1.0) -> np.ndarray:
    """(n, steps, 3) tracks moving with a constant per-step velocity (u/W, v/H, z)."""
    start = np.zeros((n, 3))
    start[:, 0] = np.linspace(0.1, 0.9, n)
    start[:, 2] = start_z
    return start[:, None] + np.arange(steps)[None, :, None] * velocity


# ------------------------------------------------------------------ query grid


def test_query_grid_is_row_major_and_spans_the_image():
    grid = tr.query_grid(width=64, height=32, grid_size=5)
    assert grid.shape == (25, 2)
    as_image = grid.reshape(5, 5, 2)
    np.testing.assert_allclose(as_image[0, :, 0], np.linspace(0, 63, 5))  # u varies along a row
    np.testing.assert_allclose(as_image[:, 0, 1], np.linspace(0, 31, 5))  # v varies down a column
    assert tuple(as_image[-1, -1]) == (63.0, 31.0)


def test_sample_depth_at_reads_the_nearest_pixel():
    depth = np.arange(12, dtype=np.float32).reshape(3, 4)
    np.testing.assert_array_equal(
        tr.sample_depth_at(depth, np.array([[0, 0], [3, 2], [1.4, 0.6]])), [0, 11, 5]
    )


# ------------------------------------------------------------------ increments


@settings(max_examples=40, deadline=None)
@given(arrays(np.float64, (6, 9, 3), elements=st.floats(-3, 3)))
def test_increments_to_absolute_round_trip_is_exact(uvz):
    rebuilt = tr.from_increments(uvz[:, 0], tr.increments(uvz))
    np.testing.assert_allclose(rebuilt, uvz, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(rebuilt[:, 0], uvz[:, 0])


def test_increments_round_trip_in_torch_with_batch_dims():
    uvz = torch.randn(2, 5, 7, 3, dtype=torch.float64)
    rebuilt = tr.from_increments(uvz[..., 0, :], tr.increments(uvz))
    assert torch.allclose(rebuilt, uvz, atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(arrays(np.float64, (4, 8, 3), elements=st.floats(-0.999, 0.999)))
def test_normalisation_round_trip_is_exact_inside_the_clip_range(unit):
    steps = unit * np.array(SPEC.increment_scale)
    normalised = tr.normalize_increments(steps, SPEC.increment_scale, SPEC.increment_clip)
    np.testing.assert_allclose(normalised, unit, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(tr.denormalize_increments(normalised, SPEC.increment_scale), steps, rtol=1e-12)


def test_normalisation_clamps_outside_the_range_and_uses_per_axis_scale():
    steps = np.array([[0.10, -0.01, 0.08]])
    np.testing.assert_allclose(tr.normalize_increments(steps, (0.05, 0.05, 0.04), 1.0), [[1.0, -0.2, 1.0]])
    np.testing.assert_allclose(tr.normalize_increments(steps, (0.05, 0.05, 0.04), None), [[2.0, -0.2, 2.0]])


# ------------------------------------------------------------------ speed retargeting


def test_constant_speed_trace_is_unchanged_up_to_resampling():
    velocity = np.array([0.02, 0.01, 0.0])  # robust speed = |velocity| for every point
    speed = np.linalg.norm(velocity)
    tracks = linear_tracks(400, 40, velocity)
    res = tr.speed_retarget(tracks, num_steps=33)
    k = np.arange(res.num_valid)
    expected = tracks[:, :1] + (k * 0.05 / speed)[None, :, None] * velocity
    np.testing.assert_allclose(res.uvz[:, : res.num_valid], expected, atol=1e-12)
    np.testing.assert_allclose(res.source_time[: res.num_valid], k * 0.05 / speed, atol=1e-9)


def test_trace_moving_exactly_one_interval_per_step_is_returned_unchanged():
    tracks = linear_tracks(400, 20, np.array([0.05, 0.0, 0.0]))
    res = tr.speed_retarget(tracks, num_steps=33)
    assert res.num_valid == 20
    np.testing.assert_allclose(res.uvz[:, :20], tracks, atol=1e-12)


def test_a_pause_is_removed():
    moving = linear_tracks(100, 21, np.array([0.01, 0.02, 0.005]))
    paused = np.concatenate([moving[:, :11], np.repeat(moving[:, 10:11], 15, axis=1), moving[:, 11:]], axis=1)
    res_moving = tr.speed_retarget(moving, num_steps=33)
    res_paused = tr.speed_retarget(paused, num_steps=33)
    assert res_paused.num_valid == res_moving.num_valid
    np.testing.assert_allclose(res_paused.uvz, res_moving.uvz, atol=1e-12)
    # Consecutive output steps never stand still inside the valid span.
    step = np.linalg.norm(np.diff(res_paused.uvz[:, : res_paused.num_valid], axis=1), axis=-1).max(axis=0)
    assert (step > 0.04).all()


@pytest.mark.parametrize("total_steps", [3, 17, 60])
def test_output_length_is_floor_of_arc_over_interval_plus_one_capped(total_steps):
    velocity = np.array([0.013, 0.0, 0.0])
    tracks = linear_tracks(50, total_steps, velocity)
    total_arc = 0.013 * (total_steps - 1)
    res = tr.speed_retarget(tracks, num_steps=33, interval=0.05)
    assert res.num_valid == min(math.floor(total_arc / 0.05) + 1, 33)
    assert res.uvz.shape == (50, 33, 3) and res.valid.shape == (33,)
    assert res.valid[: res.num_valid].all() and not res.valid[res.num_valid :].any()
    # Padding repeats the last valid step, so padded increments are zero.
    np.testing.assert_array_equal(
        res.uvz[:, res.num_valid :],
        np.repeat(res.uvz[:, res.num_valid - 1 : res.num_valid], 33 - res.num_valid, 1),
    )


def test_relative_timing_between_points_is_preserved():
    """Slow points keep moving at half the fast points' pace: resampling is synchronous."""
    n = 400
    velocity = np.zeros((n, 1, 3))
    velocity[: n // 2, 0, 0] = 0.01  # slow half
    velocity[n // 2 :, 0, 0] = 0.02  # fast half (holds the top-2 %)
    profile = np.concatenate([np.linspace(0, 1, 10), np.ones(5), np.linspace(1, 3, 10)])  # varying speed
    tracks = np.zeros((n, len(profile), 3)) + profile[None, :, None] * velocity
    tracks[..., 2] = 1.0
    res = tr.speed_retarget(tracks, num_steps=33)
    moved = res.uvz[:, : res.num_valid, 0] - res.uvz[:, :1, 0]
    np.testing.assert_allclose(moved[n // 2 :], 2 * moved[: n // 2], atol=1e-12)
    # The fast points advance one interval per output step.
    np.testing.assert_allclose(np.diff(moved[-1]), 0.05, atol=1e-9)


def test_robust_speed_ignores_a_single_outlier_point():
    tracks = linear_tracks(400, 10, np.array([0.01, 0.0, 0.0]))
    tracks[0, 5:, 0] += 5.0  # one tracker jump
    speeds = tr.robust_speeds(tracks, top_fraction=0.02)
    assert speeds.max() < 0.01 + 5.0 / 8 + 1e-9  # the jump is averaged with 7 ordinary points
    assert np.median(speeds) == pytest.approx(0.01)


def test_all_static_traces_give_one_valid_step():
    tracks = np.repeat(linear_tracks(400, 1, np.zeros(3)), 25, axis=1)
    res = tr.speed_retarget(tracks, num_steps=33)
    assert res.num_valid == 1
    np.testing.assert_array_equal(res.uvz, np.repeat(tracks[:, :1], 33, axis=1))


def test_two_d_traces_ignore_z_in_the_arc_length():
    tracks = linear_tracks(20, 10, np.array([0.0, 0.0, 0.3]))  # moves only in depth
    assert tr.speed_retarget(tracks, use_depth=False).num_valid == 1
    # with depth, a step counts as its depth change relative to the depth: 0.3 / (1 + 0.3 k)
    arc = sum(0.3 / (1.0 + 0.3 * k) for k in range(9))
    assert tr.speed_retarget(tracks, use_depth=True).num_valid == int(arc / 0.05) + 1


def test_depth_in_the_arc_length_counts_relative_to_the_depth():
    near = linear_tracks(20, 10, np.array([0.0, 0.0, 0.01]), start_z=0.5)
    far = linear_tracks(20, 10, np.array([0.0, 0.0, 0.04]), start_z=2.0)
    np.testing.assert_allclose(tr.robust_speeds(near)[0], tr.robust_speeds(far)[0])  # 2 % of the depth


def test_invisible_steps_do_not_drive_the_robust_speed():
    tracks = linear_tracks(400, 10, np.array([0.01, 0.0, 0.0]))
    tracks[:20, 5, 2] += 2.0  # 5 % of the points jump 2 m in depth at step 5 (an edge), flagged invisible
    visible = np.ones((400, 10), bool)
    visible[:20, 5] = False
    assert tr.robust_speeds(tracks, visible=visible).max() == pytest.approx(0.01)
    assert tr.robust_speeds(tracks).max() > 0.5  # unflagged, the jump would set the pace


def test_trace_retargeted_records_its_parameters():
    tracks = linear_tracks(400, 30, np.array([0.02, 0.0, 0.0]))
    trace = tr.Trace(tracks, np.ones(30, bool), np.ones((400, 30), bool), True, make_meta())
    out = trace.retargeted(SPEC)
    assert out.num_steps == SPEC.num_steps
    assert out.meta.retarget["interval"] == 0.05
    assert out.meta.retarget["total_arc"] == pytest.approx(0.58, abs=1e-5)
    assert out.num_valid == math.floor(0.58 / 0.05) + 1


# ------------------------------------------------------------------ the Trace type


def test_pixel_and_camera_conversions_round_trip():
    meta = make_meta()
    rng = np.random.default_rng(0)
    xyz = rng.uniform([-0.3, -0.3, 0.5], [0.3, 0.3, 2.0], size=(16, 5, 3))
    trace = tr.Trace.from_camera_xyz(xyz, meta)
    np.testing.assert_allclose(trace.to_camera_xyz(), xyz, atol=1e-5)
    back = tr.Trace.from_pixels(trace.to_pixels(), trace.uvz[..., 2], meta)
    np.testing.assert_allclose(back.uvz, trace.uvz, atol=1e-6)


def test_loss_mask_drops_padded_steps_and_depth_of_2d_traces():
    uv = np.zeros((4, 6, 2))
    valid = np.array([1, 1, 1, 0, 0, 0], bool)
    trace = tr.Trace.from_pixels(uv, None, make_meta(), valid=valid)
    mask = trace.loss_mask()
    assert mask.shape == (4, 5, 3)
    assert mask[:, :2, :2].all() and not mask[:, 2:].any() and not mask[..., 2].any()


def test_save_load_round_trip_keeps_arrays_and_metadata(tmp_path):
    rng = np.random.default_rng(0)
    uvz = rng.uniform(0.1, 0.9, size=(9, 4, 3)).astype(np.float32)
    meta = make_meta(query_frame=7, source="sim", episode="ep3", embodiment="fr3", extra={"task": "block"})
    meta.T_world_cam = np.repeat(np.eye(4)[None], 4, axis=0)
    trace = tr.Trace(uvz, np.array([1, 1, 1, 0], bool), rng.random((9, 4)) > 0.3, True, meta)
    path = trace.save(tmp_path / "t.npz")
    loaded = tr.Trace.load(path)
    np.testing.assert_array_equal(loaded.uvz, trace.uvz)
    np.testing.assert_array_equal(loaded.valid, trace.valid)
    np.testing.assert_array_equal(loaded.visible, trace.visible)
    np.testing.assert_array_equal(loaded.meta.K, meta.K)
    np.testing.assert_array_equal(loaded.meta.T_world_cam, meta.T_world_cam)
    assert (loaded.meta.query_frame, loaded.meta.episode, loaded.meta.extra) == (7, "ep3", {"task": "block"})
    assert loaded.meta.image_size == (256, 192)
    assert [p.name for p in tmp_path.iterdir()] == ["t.npz"]  # no temp files left behind


def test_loading_a_file_that_is_not_a_trace_fails_clearly(tmp_path):
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(InputError, match="not a tracegen trace file"):
        tr.Trace.load(tmp_path / "other.npz")
    (tmp_path / "garbage.npz").write_bytes(b"not a zip")
    with pytest.raises(InputError, match="cannot read trace file"):
        tr.Trace.load(tmp_path / "garbage.npz")


@pytest.mark.parametrize(
    ("build", "message"),
    [
        (
            lambda m: tr.Trace(np.full((4, 3, 3), np.nan), np.ones(3, bool), np.ones((4, 3), bool), True, m),
            "NaN or inf",
        ),
        (
            lambda m: tr.Trace(np.ones((4, 3, 3)), np.ones(2, bool), np.ones((4, 3), bool), True, m),
            "trace.valid",
        ),
        (
            lambda m: tr.Trace(np.ones((4, 3, 3)), np.ones(3, bool), np.ones((3, 3), bool), True, m),
            "trace.visible",
        ),
        (
            lambda m: tr.Trace(np.ones((4, 3, 2)), np.ones(3, bool), np.ones((4, 3), bool), True, m),
            "trace.uvz",
        ),
        (
            lambda m: tr.Trace(
                np.ones((4, 3, 3)) * [1, 1, -1], np.ones(3, bool), np.ones((4, 3), bool), True, m
            ),
            "<= 0 m",
        ),
        (
            lambda m: tr.Trace(np.ones((4, 3, 3)), np.array([1, 0, 1], bool), np.ones((4, 3), bool), True, m),
            "prefix",
        ),
        (lambda m: tr.Trace.from_pixels(np.zeros((4, 3, 2)), np.zeros((4, 2)), m), "to match uv_pixels"),
        (lambda m: tr.query_grid(0, 10), "positive integer"),
        (
            lambda m: tr.Trace(
                np.ones((4, 3, 3)), np.ones(3, bool), np.ones((4, 3), bool), True, tr.TraceMeta((0, 5))
            ),
            "image_size",
        ),
    ],
)
def test_bad_traces_raise_one_line_input_errors(build, message):
    with pytest.raises(InputError, match=message) as info:
        build(make_meta())
    assert "\n" not in str(info.value)


def test_nan_depth_is_allowed_outside_valid_steps_only():
    uvz = np.ones((4, 3, 3))
    uvz[:, 2, 2] = np.nan
    tr.Trace(uvz, np.array([1, 1, 0], bool), np.ones((4, 3), bool), True, make_meta())  # padded: fine
    with pytest.raises(InputError, match="NaN"):
        tr.Trace(uvz, np.ones(3, bool), np.ones((4, 3), bool), True, make_meta())
    tr.Trace(uvz, np.ones(3, bool), np.ones((4, 3), bool), False, make_meta())  # 2D trace: z ignored
