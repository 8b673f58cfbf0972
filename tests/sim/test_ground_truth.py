"""Ground-truth traces: static points stay put, body points follow their body, step 0 matches the render."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from tracegen import geometry
from tracegen.errors import InputError
from tracegen.geometry import quat_to_matrix
from tracegen.sim.camera import OrbitingCameraRig
from tracegen.sim.env import SimEnv
from tracegen.sim.ground_truth import SimGroundTruth
from tracegen.sim.policy import ExpertPolicy, rollout
from tracegen.sim.tasks import make_task
from tracegen.trace import query_grid, query_grid_fractions, sample_depth_at


@pytest.fixture(scope="module")
def handheld_block(tiny_config):
    env = SimEnv(make_task("block"), 2, tiny_config, camera=OrbitingCameraRig(tiny_config.camera))
    rollout(env, ExpertPolicy())
    env.close()
    return env, SimGroundTruth.from_env(env)


def test_static_points_keep_constant_uvz_under_a_moving_camera(handheld_block):
    _, gt = handheld_block
    assert np.linalg.norm(gt.T_world_cam[-1, :3, 3] - gt.T_world_cam[0, :3, 3]) > 0.05, "camera must move"
    w, h = gt.image_size
    uv = query_grid(w, h, 16)
    tracked = gt.track(0, uv)
    static = tracked.has_surface & (tracked.body == 0)
    assert static.sum() > 50
    trace = gt.trace(0, grid_size=16, horizon=20, retarget=False)
    drift = np.abs(trace.uvz[static] - trace.uvz[static, :1]).max()
    assert drift < 1e-4
    # Without camera-motion compensation the same points would move in the image of each frame.
    last = gt.num_frames - 1
    p_cam = geometry.transform_points(
        geometry.invert_transform(gt.T_world_cam[last]), tracked.points_world[static, -1]
    )
    moved = np.abs(geometry.project(p_cam, gt.K[last]) - uv[static]).max()
    assert moved > 1.0


def test_points_on_the_moving_block_follow_its_pose_exactly(handheld_block):
    env, gt = handheld_block
    block = env.body_id("block")
    w, h = gt.image_size
    tracked = gt.track(0, query_grid(w, h, 64))
    idx = np.nonzero(tracked.body == block)[0]
    assert len(idx) >= 2, "the block must be under some grid pixels"
    xpos, xquat = np.stack(env.recording.body_xpos)[:, block], np.stack(env.recording.body_xquat)[:, block]
    assert np.linalg.norm(xpos[-1] - xpos[0]) > 0.05, "the block must move"
    for t in range(0, gt.num_frames, 5):
        R = np.zeros(9)
        mujoco.mju_quat2Mat(R, xquat[t])
        local = (tracked.points_world[idx, t] - xpos[t]) @ R.reshape(3, 3)
        local0 = (tracked.points_world[idx, 0] - xpos[0]) @ quat_to_matrix(xquat[0])
        np.testing.assert_allclose(local, local0, atol=1e-9)
    half = env.task.block_half
    assert (np.abs(local0) <= half + 2e-3).all(), "tracked points must lie on the block's surface"


def test_step0_agrees_with_rendered_depth_and_ray_casting(tiny_config):
    with SimEnv(make_task("ball"), 0, tiny_config) as env:
        gt = SimGroundTruth.from_env(env)
        trace = gt.trace(0, grid_size=12, retarget=False, horizon=4, end_frame=1)
        w, h = gt.image_size
        uv = query_grid(w, h, 12)
        np.testing.assert_allclose(trace.uvz[:, 0, :2], query_grid_fractions(w, h, 12), atol=1e-6)
        np.testing.assert_allclose(trace.uvz[:, 0, 2], sample_depth_at(gt.depth[0], uv), rtol=1e-5)
        # Independent check: cast rays in the physics model through the pixel centres the depth was read at.
        T, K = gt.T_world_cam[0], gt.K[0]
        centres = np.rint(uv)
        rays_cam = np.concatenate([(centres - K[:2, 2]) / np.diag(K)[:2], np.ones((len(uv), 1))], axis=1)
        z_ray = np.empty(len(uv))
        geom = np.zeros(1, np.int32)
        labels = np.empty(len(uv))
        for n, ray in enumerate(rays_cam):
            dist = mujoco.mj_ray(env.model, env.data, T[:3, 3], T[:3, :3] @ ray, None, 1, -1, geom)
            z_ray[n] = dist  # ray has unit z in the camera frame, so distance = depth
            labels[n] = geom[0]
        err = np.abs(trace.uvz[:, 0, 2] - z_ray)
        assert np.median(err) < 5e-4 and np.mean(err < 2e-3) > 0.95
        assert np.mean(labels == sample_depth_at(gt.labels[0].astype(float), uv)) > 0.9, (
            "segmentation = ray hits"
        )
        assert trace.visible[:, 0].all()


def test_cloth_points_stay_on_the_cloth_surface(tiny_config):
    with SimEnv(make_task("clothes"), 0, tiny_config) as env:
        rollout(env, ExpertPolicy())
        gt = SimGroundTruth.from_env(env)
    w, h = gt.image_size
    tracked = gt.track(0, query_grid(w, h, 40))
    cloth = tracked.label >= gt.ngeom
    assert cloth.sum() > 20
    pts = tracked.points_world[cloth]
    travel = np.linalg.norm(pts[:, -1] - pts[:, 0], axis=-1)
    assert travel.max() > 0.1, "the folded half must move"
    tri = gt.flex_elem[0] + gt.flex_vertadr[0]
    for t in (0, gt.num_frames // 2, gt.num_frames - 1):
        v = gt.flexvert_xpos[t]
        centers = v[tri].mean(axis=1)
        nearest = np.linalg.norm(pts[:, t, None] - centers[None], axis=-1).min(axis=1)
        edge = np.linalg.norm(v[tri[:, 0]] - v[tri[:, 1]], axis=-1).max()
        assert nearest.max() < edge, f"frame {t}: a cloth point left the cloth"


def test_retargeted_trace_has_the_trace_spec_shape(recorded_block):
    env, _ = recorded_block
    gt = SimGroundTruth.from_env(env)
    trace = gt.trace(0)
    assert trace.uvz.shape == (400, 33, 3)
    assert trace.valid[0] and trace.num_valid > 5
    assert trace.meta.query_frame == 0 and trace.meta.source == "sim" and trace.meta.embodiment == "fr3"
    moving = np.linalg.norm(trace.uvz[:, -1, :2] - trace.uvz[:, 0, :2], axis=-1) > 0.02
    assert 0 < moving.sum() < 400, "the arm and block move, the table does not"


def test_visibility_marks_points_hidden_behind_the_arm(handheld_block):
    _, gt = handheld_block
    trace = gt.trace(0, grid_size=32, retarget=False, horizon=gt.num_frames - 1)
    assert trace.visible[:, 0].mean() > 0.95
    assert (~trace.visible[:, 1:]).any(), "the moving arm must occlude something"


def test_bad_query_frames_raise(recorded_block):
    env, _ = recorded_block
    gt = SimGroundTruth.from_env(env)
    with pytest.raises(InputError, match="query_frame"):
        gt.trace(gt.num_frames)
    with pytest.raises(InputError, match="end_frame"):
        gt.trace(3, end_frame=2)
