"""The table plane found in a depth image, and heights above it along pixel rays."""

from __future__ import annotations

import numpy as np
import torch

from tracegen.model.table_plane import depth_at_height, fit_table_plane, point_height

W, H = 64, 48
K = np.array([[60.0, 0.0, 32.0], [0.0, 60.0, 24.0], [0.0, 0.0, 1.0]])


def _camera(height: float, tilt_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """A camera ``height`` m above the world's z = 0 table, looking along +y tilted down by ``tilt_deg``:
    (R_world_cam, camera centre)."""
    t = np.deg2rad(tilt_deg)
    forward = np.array([0.0, np.cos(t), -np.sin(t)])
    right = np.array([1.0, 0.0, 0.0])
    down = np.cross(forward, right)
    return np.stack([right, down, forward], axis=1), np.array([0.0, 0.0, height])


def _render(height: float, tilt_deg: float, box: bool = False) -> np.ndarray:
    """(H, W) depth (optical axis, m) of the table, optionally with a 12 cm tall box (a strip along the
    view, 24 cm wide) covering over a third of the image: each pixel's ray cast on the surfaces in numpy."""
    R, c = _camera(height, tilt_deg)
    u, v = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    rays_cam = np.linalg.solve(K, np.stack([u, v, np.ones_like(u)], -1).reshape(-1, 3).T).T  # z = 1
    rays_world = rays_cam @ R.T
    depth = np.where(rays_world[:, 2] < 0, -c[2] / np.minimum(rays_world[:, 2], -1e-9), 0.0)
    if box:  # a box top at 0.12 m over the image's centre columns
        top = (0.12 - c[2]) / np.minimum(rays_world[:, 2], -1e-9)
        hit = c[None] + top[:, None] * rays_world
        on_top = (np.abs(hit[:, 0]) < 0.12) & (hit[:, 1] > 0) & (rays_world[:, 2] < 0)
        depth = np.where(on_top, top, depth)
    return depth.reshape(H, W)


def _batch(depths: list[np.ndarray]):
    d = torch.tensor(np.stack(depths), dtype=torch.float32)[:, None]
    k = torch.tensor(K, dtype=torch.float32).expand(len(depths), 3, 3)
    wh = torch.tensor([[W, H]], dtype=torch.float32).expand(len(depths), 2)
    return d, k, wh


def test_the_fitted_plane_is_the_table_and_gives_the_cameras_height():
    depths = [_render(0.8, 40.0), _render(0.65, 60.0, box=True)]
    plane = fit_table_plane(*_batch(depths))
    assert plane.ok.all()
    # The camera's own height is the offset (despite the box top: 37 % of the pixels on another plane).
    np.testing.assert_allclose(plane.offset.numpy(), [0.8, 0.65], atol=2e-3)
    for i, (h, tilt) in enumerate([(0.8, 40.0), (0.65, 60.0)]):
        R, _ = _camera(h, tilt)
        up_in_cam = R.T @ np.array([0.0, 0.0, 1.0])
        np.testing.assert_allclose(plane.normal[i].numpy(), up_in_cam, atol=5e-3)


def test_heights_of_camera_points_and_depths_at_heights_agree_with_the_world():
    height, tilt = 0.8, 40.0
    plane = fit_table_plane(*_batch([_render(height, tilt)]))
    R, c = _camera(height, tilt)
    world = np.array([[0.05, 0.6, 0.2], [-0.1, 0.9, 0.02], [0.0, 0.5, 0.35]])
    cam = (world - c) @ R  # camera coordinates
    uv = (cam @ K.T)[:, :2] / cam[:, 2:3] / np.array([W, H])
    k, wh = torch.tensor(K, dtype=torch.float32)[None], torch.tensor([[W, H]], dtype=torch.float32)
    uv_t = torch.tensor(uv, dtype=torch.float32)[None]
    heights = point_height(plane, uv_t, torch.tensor(cam[:, 2], dtype=torch.float32)[None], k, wh)
    np.testing.assert_allclose(heights[0].numpy(), world[:, 2], atol=2e-3)
    z = depth_at_height(plane, uv_t, torch.tensor(world[:, 2], dtype=torch.float32)[None], k, wh)
    np.testing.assert_allclose(z[0].numpy(), cam[:, 2], atol=3e-3)


def test_no_depth_is_no_plane():
    plane = fit_table_plane(*_batch([np.zeros((H, W))]))
    assert not bool(plane.ok[0])
    assert torch.isfinite(plane.normal).all() and torch.isfinite(plane.offset).all()


def test_the_same_image_gives_the_same_plane():
    batch = _batch([_render(0.7, 50.0, box=True)])
    a, b = fit_table_plane(*batch), fit_table_plane(*batch)
    assert torch.equal(a.normal, b.normal) and torch.equal(a.offset, b.offset)


def test_an_images_plane_does_not_depend_on_the_rest_of_its_batch():
    alone = fit_table_plane(*_batch([_render(0.7, 50.0, box=True)]))
    together = fit_table_plane(*_batch([_render(0.8, 40.0), _render(0.7, 50.0, box=True)]))
    assert torch.equal(alone.normal[0], together.normal[1]) and torch.equal(
        alone.offset[0], together.offset[1]
    )
