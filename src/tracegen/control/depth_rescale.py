"""Depth rescaling of predicted traces to the sensor depth (paper appendix "Depth rescaling").

A predicted trace's z lives in the scale of the depth the model was given (a monocular estimate, a
different sensor, or depth quantised by preprocessing). The paper computes a **pixel-wise** ratio map
``sensor / reference`` over all pixels, smooths it with a Gaussian blur and multiplies the trace's z by
it; NovaFlow uses one global **median** ratio instead. Both are here (``DepthRescaleConfig.method``).

Differences from the authors' released script: holes are handled by *normalised*
convolution (blur of ratio x mask divided by blur of mask) instead of a 15x15 mean fill, the blur
width scales with the image, units are metres on both sides (their script divides only one side by
1000), and it works for any image size and batch.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from tracegen.control.config import DepthRescaleConfig
from tracegen.errors import InputError
from tracegen.trace import Trace


@dataclass(frozen=True)
class RescaleResult:
    """A rescaled trace plus what was applied.

    trace: the rescaled trace.  ratio_map: (H, W) sensor/reference ratio that was applied (constant
    for ``median``).  global_ratio: median ratio over valid pixels.  valid_fraction: share of pixels
    where both depths were valid.
    """

    trace: Trace
    ratio_map: np.ndarray
    global_ratio: float
    valid_fraction: float


def _check_pair(reference: np.ndarray, sensor: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    reference = np.asarray(reference, dtype=np.float64)
    sensor = np.asarray(sensor, dtype=np.float64)
    if reference.ndim != 2:
        raise InputError(f"reference depth: expected shape (H, W), got {reference.shape}")
    if sensor.shape != reference.shape:
        raise InputError(
            f"sensor depth: expected shape {reference.shape} to match the reference, got {sensor.shape}"
        )
    return reference, sensor


def _valid(depth: np.ndarray, min_depth: float) -> np.ndarray:
    return np.isfinite(depth) & (depth > min_depth)


def gaussian_matrix(size: int, sigma: float) -> np.ndarray:
    """(size, size) 1D Gaussian blur as a matrix (zero padding, truncated at 4 sigma)."""
    idx = np.arange(size, dtype=np.float64)
    diff = idx[:, None] - idx[None, :]
    weights = np.exp(-0.5 * (diff / sigma) ** 2)
    weights[np.abs(diff) > 4.0 * sigma] = 0.0
    return weights


def normalized_blur(values: np.ndarray, mask: np.ndarray, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """Gaussian normalised convolution of ``values`` (H, W) where ``mask``: (blurred values, support).

    Holes (mask False) are filled from their neighbourhood; ``support`` (H, W) is the blurred mask, near 0
    where no valid value lies within a few sigma.
    """
    h, w = values.shape
    gv, gw = gaussian_matrix(h, sigma), gaussian_matrix(w, sigma)
    m = mask.astype(np.float64)
    num = gv @ (np.where(mask, values, 0.0)) @ gw.T
    den = gv @ m @ gw.T
    out = np.divide(num, den, out=np.zeros_like(num), where=den > 1e-12)
    return out, den


def median_ratio(reference: np.ndarray, sensor: np.ndarray, min_depth_m: float = 1e-3) -> tuple[float, float]:
    """Global ``median(sensor / reference)`` over pixels valid in both -> (ratio, valid fraction)."""
    reference, sensor = _check_pair(reference, sensor)
    both = _valid(reference, min_depth_m) & _valid(sensor, min_depth_m)
    if not both.any():
        raise InputError("depth rescaling: no pixel has both a valid reference and a valid sensor depth")
    return float(np.median(sensor[both] / reference[both])), float(both.mean())


def ratio_map(
    reference: np.ndarray, sensor: np.ndarray, config: DepthRescaleConfig | None = None
) -> np.ndarray:
    """The smoothed per-pixel ratio ``sensor / reference`` (H, W) (``gaussian`` method).

    Both maps in metres, 0/NaN = no measurement. The raw ratio is clipped to [ratio_min, ratio_max],
    blurred by normalised convolution (holes filled), and clipped again; pixels with no valid
    neighbour at all get the global median ratio.
    """
    cfg = config or DepthRescaleConfig()
    reference, sensor = _check_pair(reference, sensor)
    both = _valid(reference, cfg.min_depth_m) & _valid(sensor, cfg.min_depth_m)
    if not both.any():
        raise InputError("depth rescaling: no pixel has both a valid reference and a valid sensor depth")
    raw = np.ones_like(reference)
    raw[both] = np.clip(sensor[both] / reference[both], cfg.ratio_min, cfg.ratio_max)
    sigma = cfg.sigma_fraction * max(reference.shape)
    smooth, support = normalized_blur(raw, both, max(sigma, 0.5))
    fallback = float(np.median(raw[both]))
    smooth = np.where(support > 1e-6, smooth, fallback)
    return np.clip(smooth, cfg.ratio_min, cfg.ratio_max)


def sample_map(values: np.ndarray, uv_fraction: np.ndarray) -> np.ndarray:
    """Bilinear sample of ``values`` (H, W) at image fractions (..., 2) (u/W, v/H), clamped to the image."""
    h, w = values.shape
    u = np.clip(uv_fraction[..., 0] * w, 0.0, w - 1.0)
    v = np.clip(uv_fraction[..., 1] * h, 0.0, h - 1.0)
    u0 = np.floor(u).astype(int)
    v0 = np.floor(v).astype(int)
    u1 = np.minimum(u0 + 1, w - 1)
    v1 = np.minimum(v0 + 1, h - 1)
    fu, fv = u - u0, v - v0
    top = values[v0, u0] * (1 - fu) + values[v0, u1] * fu
    bottom = values[v1, u0] * (1 - fu) + values[v1, u1] * fu
    return top * (1 - fv) + bottom * fv


def rescale_trace(
    trace: Trace,
    reference_depth: np.ndarray | None,
    sensor_depth: np.ndarray,
    config: DepthRescaleConfig | None = None,
) -> RescaleResult:
    """Rescale the z of ``trace`` from the reference depth's scale to the sensor's.

    reference_depth: (H, W) metres, the depth map the trace's z is expressed in (what the model was
        given). ``None`` uses the trace itself: its step-0 z at the query grid is a sparse reference,
        spread over the image by the same normalised Gaussian blur.
    sensor_depth: (H, W) metres at the trace's image size.
    """
    cfg = config or DepthRescaleConfig()
    if not trace.has_depth:
        raise InputError("depth rescaling: the trace has no depth (2D-only); nothing to rescale")
    sensor = np.asarray(sensor_depth, dtype=np.float64)
    w, h = trace.meta.image_size
    if sensor.shape != (h, w):
        raise InputError(
            f"sensor depth: expected shape {(h, w)} to match the trace's image, got {sensor.shape}"
        )
    if reference_depth is None:
        reference = _sparse_reference(trace, sensor.shape)
    else:
        reference, sensor = _check_pair(reference_depth, sensor)
    if cfg.method == "none":
        ratio = np.ones_like(sensor)
        global_ratio, fraction = (
            median_ratio(reference, sensor, cfg.min_depth_m) if reference_depth is not None else (1.0, 1.0)
        )
    elif cfg.method == "median":
        global_ratio, fraction = median_ratio(reference, sensor, cfg.min_depth_m)
        ratio = np.full_like(sensor, global_ratio)
    else:
        ratio = ratio_map(reference, sensor, cfg)
        global_ratio, fraction = median_ratio(reference, sensor, cfg.min_depth_m)
    uvz = trace.uvz.astype(np.float64)
    where = uvz[..., :2] if cfg.sample_at == "step" else np.broadcast_to(uvz[:, :1, :2], uvz[..., :2].shape)
    scale = sample_map(ratio, where)
    out = uvz.copy()
    out[..., 2] = uvz[..., 2] * scale
    meta = dataclasses.replace(trace.meta, extra=dict(trace.meta.extra))
    if meta.extra.get("ee_uvz") is not None:  # the end-effector's own track, rescaled the same way
        ee = np.asarray(meta.extra["ee_uvz"], dtype=np.float64)
        at = ee[:, :2] if cfg.sample_at == "step" else np.broadcast_to(ee[:1, :2], ee[:, :2].shape)
        ee[:, 2] = ee[:, 2] * sample_map(ratio, at[None])[0]
        meta.extra["ee_uvz"] = ee.tolist()
    meta.extra["depth_rescale"] = {
        "method": cfg.method,
        "global_ratio": global_ratio,
        "valid_fraction": fraction,
        "sample_at": cfg.sample_at,
    }
    rescaled = Trace(out, trace.valid.copy(), trace.visible.copy(), True, meta)
    return RescaleResult(rescaled, ratio, global_ratio, fraction)


def _sparse_reference(trace: Trace, shape: tuple[int, int]) -> np.ndarray:
    """A reference depth map that is the trace's step-0 z at the query pixels and 0 elsewhere."""
    h, w = shape
    reference = np.zeros(shape)
    pix = trace.to_pixels()[:, 0]
    cols = np.clip(np.rint(pix[:, 0]).astype(int), 0, w - 1)
    rows = np.clip(np.rint(pix[:, 1]).astype(int), 0, h - 1)
    reference[rows, cols] = trace.uvz[:, 0, 2]
    return reference
