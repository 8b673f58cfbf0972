"""Depth rescaling (paper appendix): the pixel-wise blurred ratio map recovers a known scale field."""

import numpy as np
import pytest

from tracegen import geometry
from tracegen.control.config import DepthRescaleConfig
from tracegen.control.depth_rescale import median_ratio, ratio_map, rescale_trace
from tracegen.errors import InputError
from tracegen.trace import Trace, TraceMeta, query_grid

W, H = 80, 64


def _scene(scale_field):
    """Sensor depth (a tilted plane), the reference depth = sensor / scale, and a moving trace in the
    reference's scale (z_ref(t) = z_true(t) / scale at the point's pixel)."""
    v, u = np.mgrid[0:H, 0:W].astype(float)
    sensor = 0.8 + 0.6 * v / H + 0.1 * u / W
    scale = scale_field(u, v)
    reference = sensor / scale
    K = geometry.intrinsics_from_fov(W, H, 1.0)
    grid = query_grid(W, H, 20)
    steps = 9
    uv = np.repeat(grid[:, None], steps, axis=1)
    uv[:, :, 0] += np.linspace(0, 12, steps)[None]  # every point slides right
    rows = np.clip(np.rint(uv[..., 1]).astype(int), 0, H - 1)
    cols = np.clip(np.rint(uv[..., 0]).astype(int), 0, W - 1)
    z_true = sensor[rows, cols] - np.linspace(0, 0.1, steps)[None]  # and towards the camera
    s_at = scale[rows, cols]
    z_ref = z_true / s_at
    trace = Trace.from_pixels(uv, z_ref, TraceMeta(image_size=(W, H), K=K))
    return trace, reference, sensor, z_true


def smooth_field(u, v):
    return 1.0 + 0.25 * np.sin(u / W * np.pi) * np.cos(v / H * np.pi / 2)


def test_gaussian_ratio_map_recovers_a_smooth_scale_field_and_beats_the_median():
    trace, reference, sensor, z_true = _scene(smooth_field)
    gauss = rescale_trace(
        trace, reference, sensor, DepthRescaleConfig(method="gaussian", sigma_fraction=0.03)
    )
    median = rescale_trace(trace, reference, sensor, DepthRescaleConfig(method="median"))
    err_gauss = np.abs(gauss.trace.uvz[..., 2] - z_true).mean()
    err_median = np.abs(median.trace.uvz[..., 2] - z_true).mean()
    err_none = np.abs(trace.uvz[..., 2] - z_true).mean()
    assert err_gauss < 0.01  # under 1 cm on ~1.1 m depths
    assert err_gauss < 0.25 * err_median
    assert err_median < err_none


def test_both_methods_recover_a_constant_scale_exactly():
    trace, reference, sensor, z_true = _scene(lambda u, v: np.full_like(u, 1.3))
    for method in ("gaussian", "median"):
        out = rescale_trace(trace, reference, sensor, DepthRescaleConfig(method=method))
        np.testing.assert_allclose(out.trace.uvz[..., 2], z_true, rtol=1e-5)
        assert out.global_ratio == pytest.approx(1.3)


def test_holes_are_filled_from_neighbours_and_reported():
    _trace, reference, sensor, _z_true = _scene(lambda u, v: np.full_like(u, 0.8))
    sensor = sensor.copy()
    sensor[20:40, 30:50] = 0.0  # a hole in the sensor depth
    reference = reference.copy()
    reference[:5] = np.nan
    ratio = ratio_map(reference, sensor)
    assert np.isfinite(ratio).all()
    np.testing.assert_allclose(ratio[30, 40], 0.8, rtol=1e-6)  # inside the hole: from neighbours
    ratio_value, fraction = median_ratio(reference, sensor)
    assert ratio_value == pytest.approx(0.8)
    assert 0.8 < fraction < 0.95


def test_without_reference_map_the_trace_step0_is_the_sparse_reference():
    trace, _reference, sensor, z_true = _scene(lambda u, v: np.full_like(u, 1.2))
    out = rescale_trace(trace, None, sensor)
    np.testing.assert_allclose(out.trace.uvz[..., 2], z_true, rtol=2e-3)


def test_ratio_is_clipped_to_the_configured_range():
    ref = np.ones((10, 10))
    ratio = ratio_map(ref, np.full((10, 10), 5.0), DepthRescaleConfig(ratio_max=2.0))
    assert ratio.max() == pytest.approx(2.0)


def test_malformed_depth_maps_give_one_clear_error():
    trace, reference, sensor, _ = _scene(smooth_field)
    with pytest.raises(InputError, match="sensor depth: expected shape"):
        rescale_trace(trace, reference, sensor[:-1])
    with pytest.raises(InputError, match="no pixel has both"):
        ratio_map(np.zeros_like(sensor), sensor)
