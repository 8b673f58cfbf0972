"""tracegen.viz: overlays draw moving tracks where they are, and refuse mismatched images."""

import numpy as np
import pytest
from PIL import Image

from tracegen import geometry as g
from tracegen.errors import InputError
from tracegen.trace import Trace, TraceMeta
from tracegen.viz import render_overlay, save_overlay, save_trace_3d


def one_moving_point_trace(width=96, height=64) -> Trace:
    uv = np.zeros((4, 10, 2))
    uv[:, :, 0] = [[5.0], [90.0], [5.0], [90.0]]
    uv[:, :, 1] = [[5.0], [5.0], [60.0], [60.0]]
    uv[0, :, 0] = np.linspace(10, 80, 10)  # point 0 sweeps across the middle row
    uv[0, :, 1] = 32.0
    meta = TraceMeta(image_size=(width, height), K=g.intrinsics_from_fov(width, height, 1.0))
    return Trace.from_pixels(uv, np.ones((4, 10)), meta)


def test_overlay_marks_the_path_of_the_moving_point_and_leaves_far_pixels_alone():
    image = np.zeros((64, 96, 3), np.uint8)
    out = render_overlay(image, one_moving_point_trace())
    assert out.dtype == np.uint8 and out.ndim == 3
    scale = out.shape[1] / 96
    row = int(32 * scale)
    on_path = out[row - 1 : row + 2, int(20 * scale) : int(70 * scale)]
    far_away = out[int(50 * scale) : int(55 * scale), int(40 * scale) : int(50 * scale)]
    assert on_path.max() > 100  # coloured line drawn on a black image
    assert far_away.max() == 0


def test_the_end_effector_track_is_drawn_where_it_goes_in_white():
    """meta.extra["ee_uvz"] (what the controller follows) is drawn as a white line along its own path,
    away from the grid's tracks; without it those pixels stay black."""
    trace = one_moving_point_trace()
    steps = trace.num_steps
    v = np.full(steps, 50.0 / 64)  # a row no grid track crosses
    u = np.linspace(15.0, 75.0, steps) / 96
    trace.meta.extra["ee_uvz"] = np.stack([u, v, np.ones(steps)], axis=1).tolist()
    image = np.zeros((64, 96, 3), np.uint8)
    out = render_overlay(image, trace)
    scale = out.shape[1] / 96
    row = int(50 * scale)
    band = out[row - 1 : row + 2, int(30 * scale) : int(60 * scale)]
    assert (band.min(axis=-1) > 200).any()  # white: every channel high
    del trace.meta.extra["ee_uvz"]
    plain = render_overlay(image, trace)
    assert plain[row - 1 : row + 2, int(30 * scale) : int(60 * scale)].max() == 0


def test_overlay_rejects_an_image_of_another_size():
    with pytest.raises(InputError, match="made for a"):
        render_overlay(np.zeros((10, 10, 3), np.uint8), one_moving_point_trace())
    with pytest.raises(InputError, match="uint8 RGB"):
        render_overlay(np.zeros((64, 96), np.uint8), one_moving_point_trace())


def test_pngs_are_written_and_readable(tmp_path):
    trace = one_moving_point_trace()
    save_overlay(tmp_path / "o.png", np.full((64, 96, 3), 128, np.uint8), trace)
    save_trace_3d(tmp_path / "t.png", trace)
    for name in ("o.png", "t.png"):
        assert Image.open(tmp_path / name).size[0] > 96
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o.png", "t.png"]
