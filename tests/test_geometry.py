"""tracegen.geometry: projection round trips, intrinsics scaling, frame-named transforms, errors."""

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from tracegen import geometry as g
from tracegen.errors import InputError


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


intrinsics = st.tuples(st.floats(50, 2000), st.floats(50, 2000), st.floats(0, 1000), st.floats(0, 1000)).map(
    lambda p: g.intrinsics_matrix(*p)
)


@settings(max_examples=60, deadline=None)
@given(
    K=intrinsics,
    uv=arrays(np.float64, (7, 2), elements=st.floats(-500, 1500)),
    depth=arrays(np.float64, (7,), elements=st.floats(0.01, 50)),
)
def test_unproject_then_project_returns_the_pixels_and_depth(K, uv, depth):
    points = g.unproject(uv, depth, K)
    uvz = g.project_uvz(points, K)
    np.testing.assert_allclose(uvz[:, :2], uv, rtol=1e-9, atol=1e-6)
    np.testing.assert_allclose(uvz[:, 2], depth, rtol=1e-12)


@settings(max_examples=40, deadline=None)
@given(K=intrinsics, seed=st.integers(0, 2**31 - 1))
def test_project_then_unproject_returns_the_points_under_a_random_pose(K, seed):
    rng = np.random.default_rng(seed)
    T_world_cam = g.make_transform(random_rotation(rng), rng.normal(size=3))
    points_cam = rng.uniform([-2, -2, 0.1], [2, 2, 10], size=(5, 9, 3))
    points_world = g.transform_points(T_world_cam, points_cam)
    back_cam = g.transform_points(g.invert_transform(T_world_cam), points_world)
    uvz = g.project_uvz(back_cam, K)
    np.testing.assert_allclose(g.unproject(uvz[..., :2], uvz[..., 2], K), points_cam, atol=1e-9)


def test_torch_and_numpy_agree_and_torch_stays_differentiable():
    rng = np.random.default_rng(0)
    K = g.intrinsics_matrix(300.0, 310.0, 128.0, 96.0)
    points = rng.uniform([-1, -1, 0.5], [1, 1, 3], size=(4, 3))
    pt = torch.tensor(points, requires_grad=True)
    out_t = g.project_uvz(pt, torch.tensor(K))
    np.testing.assert_allclose(out_t.detach().numpy(), g.project_uvz(points, K), atol=1e-12)
    out_t.sum().backward()
    assert pt.grad is not None and torch.isfinite(pt.grad).all()


def test_batched_intrinsics_apply_one_camera_per_row():
    K1 = g.intrinsics_matrix(100, 100, 50, 50)
    K2 = g.intrinsics_matrix(200, 200, 10, 10)
    points = np.array([[[0.1, 0.2, 1.0]] * 3, [[0.1, 0.2, 1.0]] * 3])  # (2, 3, 3)
    uv = g.project(points, np.stack([K1, K2]))
    np.testing.assert_allclose(uv[0, 0], [60, 70])
    np.testing.assert_allclose(uv[1, 0], [30, 50])


def test_scaled_intrinsics_project_a_point_to_the_resized_pixel():
    K = g.intrinsics_matrix(500.0, 480.0, 319.5, 239.5)
    point = np.array([0.3, -0.2, 2.0])
    u, v = g.project(point, K)
    K_half = g.scale_intrinsics(K, (640, 480), (320, 240))
    u2, v2 = g.project(point, K_half)
    # Pixel-centre convention of cv2.resize: (u + 0.5) * s - 0.5.
    np.testing.assert_allclose([u2, v2], [(u + 0.5) * 0.5 - 0.5, (v + 0.5) * 0.5 - 0.5])
    np.testing.assert_allclose(K_half[0, 2], 159.5)


def test_static_world_point_keeps_constant_uvz_under_a_moving_camera():
    rng = np.random.default_rng(3)
    K = g.intrinsics_from_fov(256, 192, np.deg2rad(55))
    T_world_ref = g.make_transform(random_rotation(rng), np.array([0.2, -0.1, 0.3]))
    static_cam = np.array([[0.1, 0.05, 1.5], [-0.3, 0.2, 2.5]])
    static_world = g.transform_points(T_world_ref, static_cam)
    tracks = np.repeat(static_world[:, None], 16, axis=1)  # (2 points, 16 steps, 3)
    # The camera moving during the clip must not matter: tracks are expressed in the query camera.
    uvz = g.world_to_reference_uvz(tracks, T_world_ref, K)
    np.testing.assert_allclose(uvz, np.repeat(uvz[:, :1], 16, axis=1), atol=1e-12)
    np.testing.assert_allclose(uvz[:, 0, 2], static_cam[:, 2])


def test_pose_composition_checks_frame_names():
    rng = np.random.default_rng(1)
    T_world_cam = g.Pose.from_rt(random_rotation(rng), rng.normal(size=3), "world", "cam")
    T_base_world = g.Pose.from_rt(random_rotation(rng), rng.normal(size=3), "base", "world")
    T_base_cam = T_base_world @ T_world_cam
    assert T_base_cam.name == "T_base_cam"
    p_cam = rng.normal(size=(4, 3))
    np.testing.assert_allclose(T_base_cam.apply(p_cam), T_base_world.apply(T_world_cam.apply(p_cam)))
    np.testing.assert_allclose(T_base_cam.inverse().apply(T_base_cam.apply(p_cam)), p_cam, atol=1e-12)
    with pytest.raises(InputError, match="T_world_cam @ T_base_world"):
        T_world_cam @ T_base_world


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: g.project(np.array([[0.0, 0.0, -1.0]]), np.eye(3)), "depth that is NaN or <= 0"),
        (lambda: g.project(np.array([[0.0, 0.0, np.nan]]), np.eye(3)), "depth that is NaN"),
        (lambda: g.unproject(np.zeros((2, 2)), np.array([1.0, 0.0]), np.eye(3)), "NaN or <= 0 m"),
        (lambda: g.unproject(np.zeros((2, 2)), np.ones(3), np.eye(3)), "to match uv"),
        (lambda: g.project(np.zeros((4, 2)), np.eye(3)), r"expected shape \(\.\.\., 3\)"),
        (lambda: g.project(np.ones((1, 3)), np.zeros((3, 3))), "singular"),
        (lambda: g.project(np.ones((1, 3)), np.eye(4)), r"\(\.\.\., 3, 3\)"),
        (lambda: g.invert_transform(np.zeros((4, 4))), "singular"),
        (lambda: g.invert_transform(np.diag([1.0, 1.0, -1.0, 1.0])), "not a proper rotation"),
        (lambda: g.intrinsics_from_fov(0, 10, 1.0), "positive integer"),
        (lambda: g.scale_intrinsics(np.eye(3), (10, 10), (0, 5)), "to_size"),
    ],
)
def test_bad_inputs_raise_one_line_input_errors(call, message):
    with pytest.raises(InputError, match=message) as info:
        call()
    assert "\n" not in str(info.value)


# ---------------------------------------------------------------------------------------- rotations


def test_rotvec_matrix_and_quaternion_round_trip_at_every_angle():
    rng = np.random.default_rng(0)
    for k in range(200):
        axis = rng.normal(size=3)
        angle = np.pi if k % 4 == 0 else rng.uniform(0, np.pi)  # top-down TCP poses are exactly pi
        rv = axis / np.linalg.norm(axis) * angle
        R = g.rotvec_to_matrix(rv)
        np.testing.assert_allclose(g.rotvec_to_matrix(g.matrix_to_rotvec(R)), R, atol=1e-12)
        np.testing.assert_allclose(g.quat_to_matrix(g.matrix_to_quat(R)), R, atol=1e-12)
        assert abs(float(g.rotation_angle(R)) - angle) < 1e-6
    small = np.array([1e-12, -2e-12, 3e-12])
    np.testing.assert_allclose(g.matrix_to_rotvec(g.rotvec_to_matrix(small)), small, atol=1e-18)


def test_quaternions_are_wxyz_and_yaw_helpers_agree():
    yaw = 0.7
    q = np.asarray(g.yaw_quat(yaw))
    np.testing.assert_allclose(g.quat_to_matrix(q), g.yaw_matrix(yaw), atol=1e-12)
    np.testing.assert_allclose(g.matrix_to_quat(g.yaw_matrix(yaw)), q, atol=1e-12)
    R = g.tcp_down_rotation(yaw)
    assert g.yaw_angle(R) == pytest.approx(yaw)
    np.testing.assert_allclose(R[:, 2], [0.0, 0.0, -1.0], atol=1e-12)  # tool z points down


def test_kabsch_is_exact_batched_and_weighted():
    rng = np.random.default_rng(1)
    src = rng.normal(size=(4, 6, 3))
    R_true = np.stack([random_rotation(rng) for _ in range(4)])
    t_true = rng.normal(size=(4, 3))
    dst = np.einsum("bij,bmj->bmi", R_true, src) + t_true[:, None]
    R, t = g.kabsch(src, dst)
    np.testing.assert_allclose(R, R_true, atol=1e-10)
    np.testing.assert_allclose(t, t_true, atol=1e-10)
    outlier = dst[0].copy()
    outlier[0] += 5.0
    w = np.ones(6)
    w[0] = 0.0
    R0, t0 = g.kabsch(src[0], outlier, w)  # a zero weight ignores the corrupted point
    np.testing.assert_allclose(R0, R_true[0], atol=1e-10)
    np.testing.assert_allclose(t0, t_true[0], atol=1e-10)
    with pytest.raises(InputError, match=">= 3 points"):
        g.kabsch(src[0, :2], dst[0, :2])
