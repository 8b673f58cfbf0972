"""Shifts by whole grid cells keep image, trace, end-effector track and intrinsics one consistent scene."""

from __future__ import annotations

import numpy as np
import torch

from tracegen.trace import query_grid
from tracegen.train import augment

G, W, H, L = 20, 128, 96, 6


def _scene(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """K and 3D camera-frame points (G*G, L+1, 3) seen at the query grid at step 0, moving afterwards."""
    rng = np.random.default_rng(seed)
    K = np.array([[110.0, 0.0, 61.0], [0.0, 105.0, 50.0], [0.0, 0.0, 1.0]])
    grid = query_grid(W, H, G)  # (G*G, 2) pixels
    depth = rng.uniform(0.5, 1.5, size=len(grid))
    start = np.stack(
        [(grid[:, 0] - K[0, 2]) / K[0, 0] * depth, (grid[:, 1] - K[1, 2]) / K[1, 1] * depth, depth], -1
    )
    motion = np.cumsum(rng.normal(0.0, 0.01, size=(len(grid), L, 3)), axis=1)
    return K, np.concatenate([start[:, None], start[:, None] + motion], axis=1)


def _project(points: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(..., 3) camera points -> (..., 3) u/W, v/H, z with pixel coordinates u = fx X/Z + cx."""
    z = points[..., 2]
    u = K[0, 0] * points[..., 0] / z + K[0, 2]
    v = K[1, 1] * points[..., 1] / z + K[1, 2]
    return np.stack([u / W, v / H, z], -1)


def test_a_shifted_trace_is_the_same_scene_seen_through_the_shifted_intrinsics():
    K, points = _scene()
    uvz = torch.from_numpy(_project(points, K))
    visible = torch.ones(G * G, L + 1, dtype=torch.bool)
    kx, ky = 2, -1
    cell_u, cell_v = augment.cell_fractions(W, H, G)
    shifted, shifted_visible = augment.shift_trace(uvz, visible, (kx, ky), cell_u, cell_v)
    K_shifted = augment.shift_intrinsics(torch.from_numpy(K), kx * cell_u, ky * cell_v, W, H).numpy()

    # the reference: the principal point moves by whole grid cells of linspace(0, W-1, G) pixels
    K_ref = K.copy()
    K_ref[0, 2] += kx * (W - 1) / (G - 1)
    K_ref[1, 2] += ky * (H - 1) / (G - 1)
    np.testing.assert_allclose(K_shifted, K_ref, atol=1e-9)

    grid_frac = query_grid(W, H, G) / np.array([W, H])
    np.testing.assert_allclose(shifted[:, 0, :2].numpy(), grid_frac, atol=1e-9)  # step 0 stays the grid
    for row in range(G):
        for col in range(G):
            n = row * G + col
            src_row, src_col = row - ky, col - kx
            inside = 0 <= src_row < G and 0 <= src_col < G
            assert bool(shifted_visible[n].any()) == inside
            if inside:
                expected = _project(points[src_row * G + src_col], K_ref)
                np.testing.assert_allclose(shifted[n].numpy(), expected, atol=1e-9)


def test_image_content_moves_by_the_same_cells_as_the_trace():
    size = 256
    image = torch.zeros(3, size, size)
    image[:, 100:103, 60:63] = 1.0
    kx, ky = 2, 1
    cell_u, cell_v = augment.cell_fractions(W, H, G)
    out = augment.shift_image(image, kx * cell_u, ky * cell_v, "border")

    def centroid(img: torch.Tensor) -> tuple[float, float]:
        mass = img[0]
        ys, xs = torch.meshgrid(
            torch.arange(size, dtype=torch.float64), torch.arange(size, dtype=torch.float64), indexing="ij"
        )
        return float((mass * xs).sum() / mass.sum()), float((mass * ys).sum() / mass.sum())

    (x0, y0), (x1, y1) = centroid(image), centroid(out)
    assert abs((x1 - x0) - kx * cell_u * size) < 0.05
    assert abs((y1 - y0) - ky * cell_v * size) < 0.05


def test_depth_uncovered_by_a_shift_is_missing_not_blended():
    depth = torch.full((1, 64, 64), 2.0)
    out = augment.shift_image(depth, 0.1, 0.0, "zeros")
    assert torch.all(out[:, :, :5] == 0.0)  # the border that came in: missing depth
    assert set(torch.unique(out).tolist()) <= {0.0, 2.0}  # nearest: no depth between 0 and 2


def test_end_effector_points_move_with_the_shift():
    ee = torch.tensor([[0.25, 0.5, 0.8], [0.3, 0.55, 0.7]])
    out = augment.shift_points(ee, 0.05, -0.02)
    np.testing.assert_allclose(out.numpy(), [[0.30, 0.48, 0.8], [0.35, 0.53, 0.7]], atol=1e-7)
