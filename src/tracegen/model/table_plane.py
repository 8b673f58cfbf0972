"""The table under a table-top scene, found in the depth image, and heights above it.

A gripper's path is simple in heights above the table (carry at a height, come down to the table, lift)
and awkward in camera depth, where the same height is a different depth on every ray. Given the query
frame's depth and intrinsics, :func:`fit_table_plane` finds the dominant plane (RANSAC over back-projected
pixels, then a least-squares refit on its inliers); :func:`point_height` and :func:`depth_at_height`
convert between a camera point and its height above that plane along the pixel's ray.

Points are in the camera frame of ``K`` (OpenCV: x right, y down, z forward, metres); image positions are
fractions u/W, v/H of the original image ``image_wh`` that ``K`` belongs to. Depth is along the optical
axis (the trace format's z).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import torch


@dataclass(frozen=True)
class PlaneFitConfig:
    """RANSAC settings of :func:`fit_table_plane`."""

    points: int = 2048
    """Valid depth pixels drawn per image (fewer where fewer are valid)."""
    hypotheses: int = 128
    """Planes tried per image, each through three drawn points."""
    inlier_m: float = 0.01
    """Distance (metres) within which a point supports a plane."""
    min_inlier_fraction: float = 0.2
    """A fit with a smaller share of the drawn points on it is not a table (``ok`` False)."""
    seed: int = 0
    """Seed of the draws: the same image always gives the same plane."""


class Plane(NamedTuple):
    """normal (B, 3) unit, offset (B,) metres — height of a camera point X is normal·X + offset, positive
    on the camera's side (offset = the camera's own height) — and ok (B,) bool, whether a plane was found."""

    normal: torch.Tensor
    offset: torch.Tensor
    ok: torch.Tensor


def pixel_rays(uv: torch.Tensor, K: torch.Tensor, image_wh: torch.Tensor) -> torch.Tensor:
    """(B, M, 2) image fractions -> (B, M, 3) rays with z = 1: the camera point at depth z is z * ray."""
    pixels = uv.double() * image_wh.double()[:, None, :]
    ones = torch.ones_like(pixels[..., :1])
    homogeneous = torch.cat([pixels, ones], dim=-1)  # (B, M, 3)
    return torch.linalg.solve(K.double()[:, None], homogeneous[..., None])[..., 0].to(uv.dtype)


def fit_table_plane(
    depth: torch.Tensor, K: torch.Tensor, image_wh: torch.Tensor, config: PlaneFitConfig | None = None
) -> Plane:
    """The dominant plane of each depth image (B, 1, H, W) metres (0 = none), with ``K`` (B, 3, 3) of the
    original image ``image_wh`` (B, 2) pixels (the depth may be resized; positions are fractions)."""
    cfg = config or PlaneFitConfig()
    b, _, h, w = depth.shape
    device = depth.device
    gen = torch.Generator(device="cpu").manual_seed(cfg.seed)
    v, u = torch.meshgrid(
        (torch.arange(h, dtype=torch.float32) + 0.5) / h,
        (torch.arange(w, dtype=torch.float32) + 0.5) / w,
        indexing="ij",
    )
    uv = torch.stack([u, v], dim=-1).reshape(1, h * w, 2).to(device).expand(b, -1, -1)
    z = depth.float().reshape(b, h * w)
    valid = z > 0
    # Draw valid pixels: random keys, invalid ones last. The same draws for every image of the batch, so an
    # image's plane does not depend on what else is in its batch.
    keys = torch.rand(1, h * w, generator=gen).to(device) + (~valid).float() * 2.0
    count = min(cfg.points, h * w)
    order = keys.argsort(dim=1)[:, :count]
    drawn_valid = valid.gather(1, order)  # (B, P)
    rays = pixel_rays(uv.gather(1, order[..., None].expand(-1, -1, 2)), K, image_wh)
    points = rays.float() * z.gather(1, order)[..., None]  # (B, P, 3)
    n_valid = drawn_valid.sum(dim=1)  # (B,)

    # Hypotheses through three of the valid drawn points.
    picks = torch.rand(1, cfg.hypotheses, 3, generator=gen).to(device).expand(b, -1, -1)
    index = (picks * n_valid.clamp_min(1)[:, None, None]).long().clamp_max(count - 1)
    p = points.gather(1, index.reshape(b, -1, 1).expand(-1, -1, 3)).reshape(b, cfg.hypotheses, 3, 3)
    normal = torch.linalg.cross(p[:, :, 1] - p[:, :, 0], p[:, :, 2] - p[:, :, 0])
    length = torch.linalg.vector_norm(normal, dim=-1, keepdim=True)
    normal = normal / length.clamp_min(1e-12)
    offset = -(normal * p[:, :, 0]).sum(-1)  # (B, M)
    dist = (torch.einsum("bmk,bpk->bmp", normal, points) + offset[..., None]).abs()
    support = ((dist < cfg.inlier_m) & drawn_valid[:, None, :]).sum(-1)
    support = torch.where(length[..., 0] > 1e-9, support, torch.zeros_like(support))
    best = support.argmax(dim=1)  # (B,)
    inliers = dist[torch.arange(b, device=device), best] < cfg.inlier_m
    inliers = inliers & drawn_valid

    # Least-squares refit on the inliers: the centroid and the smallest principal direction.
    weight = inliers.float()[..., None]
    total = weight.sum(dim=1).clamp_min(1.0)
    centroid = (points * weight).sum(dim=1) / total
    centred = (points - centroid[:, None]) * weight
    cov = centred.transpose(1, 2) @ centred / total[..., None]
    _, vectors = torch.linalg.eigh(cov.double())
    n = vectors[..., 0].float()  # (B, 3), eigenvalues ascending
    d = -(n * centroid).sum(-1)
    flip = torch.where(d < 0, -1.0, 1.0)
    n, d = n * flip[:, None], d * flip
    ok = inliers.sum(dim=1) >= (cfg.min_inlier_fraction * count)
    ok = ok & (n_valid >= 3)
    return Plane(n, d, ok)


def point_height(plane: Plane, uv: torch.Tensor, z: torch.Tensor, K: torch.Tensor, image_wh: torch.Tensor):
    """Heights (B, M) metres above the plane of the camera points at image fractions uv (B, M, 2) and
    depths z (B, M) metres."""
    rays = pixel_rays(uv, K, image_wh).float()
    return z.float() * (rays * plane.normal[:, None]).sum(-1) + plane.offset[:, None]


def depth_at_height(
    plane: Plane,
    uv: torch.Tensor,
    height: torch.Tensor,
    K: torch.Tensor,
    image_wh: torch.Tensor,
    min_slope: float = 0.05,
) -> torch.Tensor:
    """Depths (B, M) metres along the rays of image fractions uv (B, M, 2) at which the ray is ``height``
    (B, M) metres above the plane. Rays nearly parallel to the plane (|normal·ray| < ``min_slope``) are
    clamped to that slope, so the depth stays finite."""
    rays = pixel_rays(uv, K, image_wh).float()
    slope = (rays * plane.normal[:, None]).sum(-1)  # dh/dz along the ray: negative toward the table
    slope = torch.where(slope.abs() < min_slope, torch.full_like(slope, -min_slope), slope)
    return (height.float() - plane.offset[:, None]) / slope
