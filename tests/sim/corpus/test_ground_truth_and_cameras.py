"""Every embodiment's episodes pass the suite's ground-truth checks; moving cameras really move while the
ground-truth traces of static points stay fixed in the reference camera."""

from __future__ import annotations

import numpy as np
import pytest

from tracegen.geometry import quat_to_matrix
from tracegen.sim.corpus.embodiments import EMBODIMENTS, embodiment
from tracegen.sim.corpus.generate import make_camera
from tracegen.sim.families import make_family
from tracegen.sim.ground_truth import SimGroundTruth
from tracegen.sim.policy import ExpertPolicy, rollout
from tracegen.trace import query_grid

CAMERA_OF = {
    "fr3": "fixed",
    "ur5e": "handheld",
    "small_arm": "fixed",
    "bimanual": "handheld",
    "hand": "egocentric",
}


def _episode(name, camera, tiny_config, family="place_region", seed=0):
    draw = embodiment(name).draw(np.random.default_rng(seed))
    rig = make_camera(camera, draw.follow_body, tiny_config)
    env = draw.env_class(make_family(family, draw.reach), seed, tiny_config, camera=rig, robot=draw.builder)
    result = rollout(env, ExpertPolicy())
    env.close()
    return env, result, SimGroundTruth.from_env(env)


@pytest.fixture(scope="module", params=sorted(EMBODIMENTS))
def episode(request, tiny_config):
    name = request.param
    return name, *_episode(name, CAMERA_OF[name], tiny_config)


def test_expert_succeeds_and_object_points_follow_the_object(episode):
    name, env, result, gt = episode
    assert result.success, f"{name}: expert failed ({result.detail})"
    obj = env.body_id("obj")
    w, h = gt.image_size
    tracked = gt.track(0, query_grid(w, h, w))  # grid on pixel centres: no depth blending at edges
    idx = np.nonzero(tracked.body == obj)[0]
    assert len(idx) >= 1, f"{name}: the object must be under some grid pixels"
    xpos, xquat = gt.body_xpos[:, obj], gt.body_xquat[:, obj]
    assert np.linalg.norm(xpos[-1] - xpos[0]) > 0.05, "the object must move"
    local0 = (tracked.points_world[idx, 0] - xpos[0]) @ quat_to_matrix(xquat[0])
    for t in range(0, gt.num_frames, 7):
        local = (tracked.points_world[idx, t] - xpos[t]) @ quat_to_matrix(xquat[t])
        np.testing.assert_allclose(local, local0, atol=1e-9)
    half = np.asarray(env.layout["object"]["half"])
    assert (np.abs(local0) <= half.max() + 2e-3).all(), "tracked points lie on the object"


def test_static_points_stay_fixed_in_the_reference_camera(episode):
    name, _env, _, gt = episode
    moving = CAMERA_OF[name] != "fixed"
    travel = np.linalg.norm(gt.T_world_cam[:, :3, 3] - gt.T_world_cam[0, :3, 3], axis=1).max()
    turn = max(
        np.linalg.norm(gt.T_world_cam[t, :3, :3] - gt.T_world_cam[0, :3, :3]) for t in range(gt.num_frames)
    )
    if moving:
        assert travel > 0.01 or turn > 0.02, f"{name}: the {CAMERA_OF[name]} camera must move"
    else:
        assert travel == 0.0
    w, h = gt.image_size
    tracked = gt.track(0, query_grid(w, h, 16))
    static = tracked.has_surface & (tracked.body == 0)
    assert static.sum() > 30
    trace = gt.trace(0, grid_size=16, horizon=24, retarget=False)
    assert np.abs(trace.uvz[static] - trace.uvz[static, :1]).max() < 1e-4


def test_trace_has_the_embodiment_in_its_metadata(episode):
    name, _, _, gt = episode
    trace = gt.trace(0)
    assert trace.uvz.shape == (400, 33, 3) and trace.meta.embodiment == name


def test_handheld_camera_walks_smoothly_and_shakes(tiny_config):
    from tracegen.sim.cameras_extra import HandheldCameraRig

    rig = HandheldCameraRig()
    rig.sample(np.random.default_rng(0))
    poses = np.stack([rig.pose_at(t) for t in range(120)])
    step = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    assert np.linalg.norm(poses[-1, :3, 3] - poses[0, :3, 3]) > 0.02, "the walk wanders"
    assert step.max() < 0.03, "no jumps between frames"
    R = poses[:, :3, :3]
    np.testing.assert_allclose(
        np.einsum("tji,tjk->tik", R, R), np.broadcast_to(np.eye(3), R.shape), atol=1e-9
    )
    other = HandheldCameraRig()
    other.sample(np.random.default_rng(1))
    assert abs(other.fovy_rad - rig.fovy_rad) > 1e-6 or not np.allclose(other.pose_at(0), rig.pose_at(0))


def test_egocentric_gaze_follows_the_hand(tiny_config):
    _env, _, gt = _episode("hand", "egocentric", tiny_config, family="push", seed=1)
    z = gt.T_world_cam[:, :3, 2]  # optical axes
    assert np.degrees(np.arccos(np.clip((z[0] * z).sum(1), -1, 1))).max() > 1.0, "the head turns"
    assert (gt.T_world_cam[:, 2, 3] > 0.35).all(), "the head is above the table"
