"""End-effector point selection, robust Kabsch and path aggregation on synthetic traces."""

import numpy as np
import pytest

from tracegen.control.config import PathConfig, SelectionConfig
from tracegen.control.ee_path import (
    aggregate_path,
    ee_path_from_trace,
    robust_rigid_motion,
    select_ee_points,
    select_moving_cluster,
)
from tracegen.errors import InputError
from tracegen.geometry import kabsch, matrix_to_rotvec, rotation_angle, rotvec_to_matrix

from .conftest import motion_sequence, rigid_scene_trace


def test_kabsch_recovers_a_known_rigid_motion():
    rng = np.random.default_rng(0)
    src = rng.normal(size=(12, 3))
    R = rotvec_to_matrix(np.array([0.3, -0.5, 0.8]))
    t = np.array([0.1, -0.2, 0.3])
    Rf, tf = kabsch(src, src @ R.T + t)
    np.testing.assert_allclose(Rf, R, atol=1e-10)
    np.testing.assert_allclose(tf, t, atol=1e-10)
    assert np.linalg.det(Rf) == pytest.approx(1.0)


def test_robust_rigid_fit_ignores_outliers():
    rng = np.random.default_rng(1)
    src = rng.uniform(-0.05, 0.05, size=(20, 3))
    R = rotvec_to_matrix(np.array([0.0, 0.0, 0.4]))
    dst = src @ R.T + np.array([0.05, 0.0, 0.02])
    dst[:4] += rng.normal(scale=0.1, size=(4, 3))  # 20 % gross outliers (static background, bad tracks)
    Rf, _, inliers = robust_rigid_motion(src, dst, PathConfig(inlier_threshold_m=0.005))
    assert rotation_angle(Rf.T @ R) < 1e-6
    assert not inliers[:4].any() and inliers[4:].all()
    R_plain, _ = kabsch(src, dst)
    assert rotation_angle(R_plain.T @ R) > 0.01  # the plain fit is pulled away: robustness matters


def test_gripper_selection_finds_the_points_at_the_projected_gripper():
    centre = np.array([0.45, 0.05, 0.0])
    motion = motion_sequence(np.array([0.0, 0.15, 0.1]), np.zeros(3), centre, 6)
    distractor = (np.array([0.5, -0.2, 0.0]), 0.09, np.array([0.2, 0.0, 0.0]))  # a bigger moving object
    trace, T_base_cam, blob = rigid_scene_trace(centre, 0.07, motion, distractor)
    T_base_tcp = np.eye(4)
    T_base_tcp[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T_base_tcp[:3, 3] = centre
    sel = select_ee_points(trace, T_base_cam, T_base_tcp, SelectionConfig(gripper_offsets_m=(0.0,)))
    assert sel.method == "gripper"
    assert sel.count >= 3
    assert blob[sel.indices].all()  # only points of the gripper's blob, not the distractor
    # Without robot state the larger moving object is the dominant cluster.
    cluster = select_ee_points(trace, T_base_cam, None)
    assert cluster.method == "moving-cluster"
    assert not blob[cluster.indices].any()


def test_gripper_selection_falls_back_to_the_moving_cluster_when_nothing_is_near():
    centre = np.array([0.45, 0.05, 0.0])
    trace, T_base_cam, blob = rigid_scene_trace(
        centre, 0.05, motion_sequence(np.array([0.1, 0, 0]), np.zeros(3), centre, 5)
    )
    far = np.eye(4)
    far[:3, 3] = [0.2, 0.6, 0.3]  # gripper outside the image
    sel = select_ee_points(trace, T_base_cam, far)
    assert sel.method == "moving-cluster"
    assert blob[sel.indices].all()


def test_static_scene_without_robot_state_selects_nothing():
    centre = np.array([0.45, 0.0, 0.0])
    trace, T_base_cam, _ = rigid_scene_trace(centre, 0.05, [np.eye(4)] * 4)
    assert select_moving_cluster(trace, T_base_cam).method == "none"
    with pytest.raises(InputError, match="no moving point"):
        ee_path_from_trace(trace, T_base_cam, None)


@pytest.mark.parametrize("orientation", ["kabsch", "fixed"])
def test_path_follows_the_rigid_motion_of_the_selected_points(orientation):
    """Kabsch: position and rotation of the rigid motion; fixed: the translation, orientation kept."""
    centre = np.array([0.45, 0.0, 0.0])
    translation = np.array([0.05, 0.12, 0.08])
    rotvec = np.array([0.0, 0.0, 0.5]) if orientation == "kabsch" else np.zeros(3)
    motion = motion_sequence(translation, rotvec, centre, 7)
    trace, T_base_cam, _ = rigid_scene_trace(centre, 0.07, motion)
    start = np.eye(4)
    start[:3, :3] = np.diag([1.0, -1.0, -1.0])
    start[:3, 3] = centre + np.array([0.0, 0.0, 0.05])
    sel = select_ee_points(
        trace, T_base_cam, start, SelectionConfig(gripper_radius_m=0.08, depth_tolerance_m=0.2)
    )
    path = aggregate_path(trace, T_base_cam, sel, start, PathConfig(orientation=orientation, smooth_window=1))
    final = path.poses[-1]
    if orientation == "kabsch":
        R = rotvec_to_matrix(rotvec)
        expected = R @ (start[:3, 3] - centre) + centre + translation
        np.testing.assert_allclose(final[:3, 3], expected, atol=2e-3)
        np.testing.assert_allclose(matrix_to_rotvec(final[:3, :3] @ start[:3, :3].T), rotvec, atol=1e-3)
        assert path.orientation == "kabsch"
    else:
        np.testing.assert_allclose(final[:3, :3], start[:3, :3], atol=1e-12)
        np.testing.assert_allclose(final[:3, 3], start[:3, 3] + translation, atol=1e-6)
    np.testing.assert_allclose(path.poses[0], start, atol=1e-12)


def test_rotation_cap_limits_wild_rotations():
    centre = np.array([0.45, 0.0, 0.0])
    trace, T_base_cam, _ = rigid_scene_trace(
        centre, 0.07, motion_sequence(np.zeros(3), np.array([0, 0, 2.0]), centre, 5)
    )
    sel = select_moving_cluster(trace, T_base_cam, SelectionConfig(cluster_tolerance_m=1.0))
    path = aggregate_path(
        trace,
        T_base_cam,
        sel,
        np.eye(4),
        PathConfig(orientation="kabsch", max_rotation_rad=0.5, smooth_window=1),
    )
    assert rotation_angle(path.rotations[-1]) == pytest.approx(0.5, abs=1e-6)


def test_kabsch_falls_back_to_fixed_orientation_for_non_rigid_motion():
    centre = np.array([0.45, 0.0, 0.0])
    trace, T_base_cam, blob = rigid_scene_trace(
        centre, 0.08, motion_sequence(np.array([0.1, 0, 0]), np.zeros(3), centre, 5)
    )
    uvz = trace.uvz.copy()
    rng = np.random.default_rng(0)
    uvz[blob, 1:, 2] += rng.normal(
        scale=0.03, size=(int(blob.sum()), uvz.shape[1] - 1)
    )  # a deforming "cloth"
    from tracegen.trace import Trace

    soft = Trace(uvz, trace.valid, trace.visible, True, trace.meta)
    sel = select_moving_cluster(soft, T_base_cam, SelectionConfig(cluster_tolerance_m=1.0))
    path = aggregate_path(soft, T_base_cam, sel, np.eye(4), PathConfig(orientation="kabsch"))
    assert path.orientation == "fixed"
    assert any("rigidly" in n for n in path.notes)


def test_a_trace_with_an_end_effector_track_is_followed_by_that_track():
    """The track (u/W, v/H, z in the query camera) is lifted to the base frame and its displacement moves
    the start pose; with ``use_ee_track=False`` the grid points decide again."""
    from tracegen.control.ee_path import ee_path_from_trace

    centre = np.array([0.45, 0.0, 0.0])
    motion = motion_sequence(np.array([0.05, 0.12, 0.08]), np.zeros(3), centre, 7)
    trace, T_base_cam, _ = rigid_scene_trace(centre, 0.07, motion)
    # The end-effector goes from 5 cm over the centre 20 cm along base -y and 3 cm down, linearly.
    base = centre + np.array([0.0, 0.0, 0.05]) + np.linspace(0, 1, 7)[:, None] * np.array([0.0, -0.2, -0.03])
    cam = (np.linalg.inv(T_base_cam) @ np.c_[base, np.ones(7)].T).T[:, :3]
    K = trace.meta.K
    pix = (K @ (cam / cam[:, 2:3]).T).T
    w, h = trace.meta.image_size
    trace.meta.extra["ee_uvz"] = np.c_[pix[:, 0] / w, pix[:, 1] / h, cam[:, 2]].tolist()
    start = np.eye(4)
    start[:3, :3] = np.diag([1.0, -1.0, -1.0])
    start[:3, 3] = [0.3, 0.1, 0.2]  # the robot's TCP, wherever it is: the track's motion is applied to it
    path = ee_path_from_trace(trace, T_base_cam, start, None, PathConfig(smooth_window=1))
    assert path.selection.method == "ee-track"
    np.testing.assert_allclose(path.positions - path.positions[0], base - base[0], atol=1e-6)
    np.testing.assert_allclose(path.poses[0], start, atol=1e-12)
    points = ee_path_from_trace(
        trace,
        T_base_cam,
        start,
        SelectionConfig(use_ee_track=False, gripper_radius_m=0.08, depth_tolerance_m=0.2),
        PathConfig(smooth_window=1),
    )
    assert points.selection.method != "ee-track"
    assert np.linalg.norm(points.positions[-1] - path.positions[-1]) > 0.05
