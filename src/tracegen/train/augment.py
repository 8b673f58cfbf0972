"""Augmentations that keep a trace consistent with its image (flip, shift by grid cells, colour jitter).

All functions work on one sample: ``image`` (3, H, W) float [0, 1], ``depth`` (1, H, W) metres,
``uvz`` (N, L+1, 3) with u/W, v/H image fractions, ``visible`` (N, L+1), ``K`` (3, 3) pixels of the original
image of width ``width``. Randomness comes from an explicit ``torch.Generator`` so that a sample's
augmentation depends only on (seed, epoch, index) and a resumed run sees the same images.
"""

from __future__ import annotations

import math
import re

import torch

from tracegen.errors import InputError

_LEFT_RIGHT = re.compile(r"\b(left|right)(most|ward|wards)?\b", re.IGNORECASE)


def swap_left_right(text: str) -> str:
    """'Push the left cup to the right' -> 'Push the right cup to the left' (case kept)."""

    def repl(match: re.Match[str]) -> str:
        word, suffix = match.group(1), match.group(2) or ""
        new = "right" if word.lower() == "left" else "left"
        if word.isupper():
            new = new.upper()
        elif word[0].isupper():
            new = new.capitalize()
        return new + suffix

    return _LEFT_RIGHT.sub(repl, text)


def mirror_trace(uvz: torch.Tensor, visible: torch.Tensor, width: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Mirror a trace for a horizontally flipped image.

    Pixel u maps to W-1-u, i.e. the fraction u/W maps to (W-1)/W - u/W. The grid columns are reversed so
    that point n = G*row + col again starts at the canonical query grid position of (row, col).
    """
    n = uvz.shape[0]
    g = math.isqrt(n)
    if g * g != n:
        raise InputError(f"uvz: {n} points do not form a square query grid")
    out = mirror_points(uvz, width)
    order = torch.arange(n).reshape(g, g).flip(1).reshape(-1)
    return out[order], visible[order]


def mirror_points(uvz: torch.Tensor, width: int) -> torch.Tensor:
    """(..., 3) u/W, v/H, z of points (e.g. the end-effector's track) in the horizontally flipped image."""
    out = uvz.clone()
    out[..., 0] = (width - 1.0) / width - uvz[..., 0]
    return out


def mirror_intrinsics(K: torch.Tensor, width: int) -> torch.Tensor:
    """K of the flipped image: the principal point cx -> W-1-cx (fx stays positive: the image is mirrored)."""
    out = K.clone()
    out[0, 2] = (width - 1.0) - K[0, 2]
    return out


def color_jitter(
    image: torch.Tensor, brightness: float, contrast: float, saturation: float, generator: torch.Generator
) -> torch.Tensor:
    """Random brightness, contrast and saturation (factors in [1-s, 1+s]), random order, clamped."""

    def factor(strength: float) -> float:
        return 1.0 + strength * (2.0 * float(torch.rand((), generator=generator)) - 1.0)

    ops = []
    if brightness > 0:
        ops.append(("b", factor(brightness)))
    if contrast > 0:
        ops.append(("c", factor(contrast)))
    if saturation > 0:
        ops.append(("s", factor(saturation)))
    order = torch.randperm(len(ops), generator=generator).tolist()
    out = image
    weights = torch.tensor([0.299, 0.587, 0.114], dtype=image.dtype).view(3, 1, 1)
    for i in order:
        kind, f = ops[i]
        if kind == "b":
            out = out * f
        elif kind == "c":
            mean = (out * weights).sum(0).mean()
            out = (out - mean) * f + mean
        else:
            gray = (out * weights).sum(0, keepdim=True)
            out = (out - gray) * f + gray
        out = out.clamp(0.0, 1.0)
    return out


def cell_fractions(width: int, height: int, grid_size: int) -> tuple[float, float]:
    """One query-grid cell as image fractions (du, dv): the grid is linspace(0, W-1, G) pixels."""
    return (width - 1.0) / ((grid_size - 1) * width), (height - 1.0) / ((grid_size - 1) * height)


def shift_image(image: torch.Tensor, du: float, dv: float, padding: str) -> torch.Tensor:
    """(C, S, S) image whose content moves by (du, dv) image fractions (right / down positive); the
    uncovered border is filled by ``padding`` (``border``: edge pixels repeated, ``zeros``). Bilinear for
    ``border``, nearest for ``zeros`` (depth: missing pixels (0) never blend with others)."""
    theta = torch.tensor([[1.0, 0.0, -2.0 * du], [0.0, 1.0, -2.0 * dv]], dtype=torch.float32)[None]
    grid = torch.nn.functional.affine_grid(theta, [1, *image.shape], align_corners=False)
    mode = "bilinear" if padding == "border" else "nearest"
    out = torch.nn.functional.grid_sample(
        image[None].float(), grid, mode=mode, padding_mode=padding, align_corners=False
    )
    return out[0].to(image.dtype)


def shift_trace(
    uvz: torch.Tensor, visible: torch.Tensor, cells: tuple[int, int], du: float, dv: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """The trace of an image shifted by ``cells`` = (columns, rows) whole grid cells of (du, dv) fractions.

    Point (row, col) of the shifted grid is point (row - rows, col - cols) of the original one, moved by the
    shift, so step 0 stays the canonical grid. Points that come in from outside the image have no data:
    they repeat the displacement of the nearest original point and are marked invisible throughout.
    """
    n = uvz.shape[0]
    g = math.isqrt(n)
    if g * g != n:
        raise InputError(f"uvz: {n} points do not form a square query grid")
    kx, ky = cells
    index = torch.arange(g)
    src_col, src_row = (index - kx).clamp(0, g - 1), (index - ky).clamp(0, g - 1)
    src = (src_row[:, None] * g + src_col[None, :]).reshape(-1)
    row_in, col_in = ((index - ky) >= 0) & ((index - ky) < g), ((index - kx) >= 0) & ((index - kx) < g)
    inside = row_in[:, None] & col_in[None, :]
    moved = uvz[src] - uvz[src, :1]
    offset_col = (index[None, :] - src_col[None, :]).expand(g, g).reshape(-1).to(uvz.dtype)
    offset_row = (index[:, None] - src_row[:, None]).expand(g, g).reshape(-1).to(uvz.dtype)
    start = uvz[src, 0].clone()
    start[:, 0] += offset_col * du
    start[:, 1] += offset_row * dv
    out = start[:, None] + moved
    out[..., 2] = uvz[src, :, 2]
    return out, visible[src] & inside.reshape(-1, 1)


def shift_points(points: torch.Tensor, du: float, dv: float) -> torch.Tensor:
    """(..., 3) u/W, v/H, z of points (e.g. the end-effector's track) in an image shifted by (du, dv)."""
    out = points.clone()
    out[..., 0] += du
    out[..., 1] += dv
    return out


def shift_intrinsics(K: torch.Tensor, du: float, dv: float, width: int, height: int) -> torch.Tensor:
    """K of an image shifted by (du, dv) fractions: a translation of the pixel grid moves the principal
    point by the same pixels, so the shifted image is an exact pinhole image of the same scene."""
    out = K.clone()
    out[0, 2] += du * width
    out[1, 2] += dv * height
    return out
