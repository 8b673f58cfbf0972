"""tracegen.view.items: every source becomes samples in the query camera's frame."""

from __future__ import annotations

import numpy as np
import pytest

from tracegen.errors import InputError
from tracegen.forge.writer import read_card
from tracegen.view import ViewConfig, load_items
from tracegen.view.items import relative_poses
from tracegen.view.record import cloud, moving_mask


def test_forged_dataset_gives_one_item_per_sample_with_its_trace_and_cameras(forged_root):
    items = load_items(forged_root)
    assert len(items) == read_card(forged_root)["counts"]["samples"]
    first = items[0]
    assert first.label.endswith(".fixed/000000")
    assert first.traces[0].num_points == 64 and first.instructions
    # later cameras are expressed in the query camera: the first one is the identity
    np.testing.assert_allclose(first.T_query_cam[0], np.eye(4), atol=1e-6)


def test_max_samples_limits_the_timeline(forged_root):
    assert len(load_items(forged_root, ViewConfig(max_samples=2))) == 2


def test_point_cloud_unprojects_depth_with_K_and_keeps_pixel_colours(forged_root):
    item = load_items(forged_root)[0]
    points, colours = cloud(item, ViewConfig(max_cloud_points=10_000))
    h, w = item.depth.shape
    assert len(points) == int((item.depth > 0).sum()) <= h * w
    # the pixel (0, 0) lies on the optical ray through it at its own depth
    K = item.K
    expected = np.array([-K[0, 2] / K[0, 0], -K[1, 2] / K[1, 1], 1.0]) * item.depth[0, 0]
    np.testing.assert_allclose(points[0], expected, rtol=1e-5)
    np.testing.assert_array_equal(colours[0], item.rgb[0, 0])


def test_cloud_is_subsampled_to_the_configured_size(forged_root):
    item = load_items(forged_root)[0]
    points, _ = cloud(item, ViewConfig(max_cloud_points=500))
    assert 0 < len(points) <= 500


def test_moving_points_are_those_leaving_the_threshold_circle(forged_root):
    trace = load_items(forged_root)[0].traces[0]
    uv = trace.to_pixels()[:, : trace.num_valid]
    radius = np.linalg.norm(uv - uv[:, :1], axis=-1).max(axis=1)
    np.testing.assert_array_equal(moving_mask(trace, 3.0), radius > 3.0)


def test_rgbd_episode_gives_a_query_frame_every_stride(rgbd_root):
    items = load_items(rgbd_root / "handheld", ViewConfig(episode_query_stride=5))
    assert [it.label for it in items] == [f"handheld/{q:06d}" for q in (0, 5, 10, 15)]
    assert items[0].depth is not None and items[0].traces == ()  # not simulated: no ground truth
    np.testing.assert_allclose(items[1].T_query_cam[0], np.eye(4), atol=1e-9)


def test_prediction_trace_file_is_shown_without_its_image(forged_root, tmp_path):
    trace = load_items(forged_root)[0].traces[0]
    path = trace.save(tmp_path / "trace.npz")
    (item,) = load_items(path)
    w, h = trace.meta.image_size
    assert item.rgb.shape == (h, w, 3) and item.depth is None
    np.testing.assert_array_equal(item.traces[0].uvz, trace.uvz)


def test_relative_poses_map_every_camera_into_the_first():
    a = np.eye(4)
    a[:3, 3] = [1.0, 2.0, 3.0]
    b = a.copy()
    b[0, 3] += 0.5
    rel = relative_poses(np.stack([a, b]))
    np.testing.assert_allclose(rel[1][:3, 3], [0.5, 0.0, 0.0])


def test_unknown_source_is_one_clear_error(tmp_path):
    with pytest.raises(InputError, match="not a forged dataset"):
        load_items(tmp_path)
    with pytest.raises(InputError, match="no such file"):
        load_items(tmp_path / "missing")


@pytest.fixture(scope="module")
def sim_episode(tmp_path_factory):
    pytest.importorskip("mujoco")
    from tracegen import cli

    out = tmp_path_factory.mktemp("view_sim")
    assert (
        cli.main(
            ["sim", "generate", "--task", "block", "--episodes", "1", "--out", str(out), "--config", "tiny"]
        )
        == 0
    )
    return next(out.iterdir())


def test_sim_episode_gives_ground_truth_traces_and_the_robot(sim_episode):
    items = load_items(sim_episode, ViewConfig(episode_query_stride=20))
    first = items[0]
    assert first.traces and first.traces[0].num_points == 400  # the exact ground truth on the 20x20 grid
    assert first.info["trace"] == "simulator ground truth"
    assert first.robot_path is not None and first.robot_path.shape[1] == 3
    assert len(first.robot_path) == len(first.T_query_cam)  # one hand position per window frame
    assert (first.robot_links[:, 2] > 0).all(), "the arm lies in front of the query camera"
    # the hand is where the ground-truth depth says something is: within the cloud's depth range
    z = first.depth[first.depth > 0]
    assert z.min() - 0.5 < first.robot_path[0, 2] < z.max() + 0.5


def test_prediction_folder_takes_its_input_image_and_samples(forged_root, tmp_path):
    import json

    import cv2

    sample = load_items(forged_root)[0]
    trace = sample.traces[0]
    pred = tmp_path / "pred"
    (pred / "samples").mkdir(parents=True)
    trace.save(pred / "trace.npz")
    for i in range(2):
        trace.save(pred / "samples" / f"sample_{i:02d}.npz")
    (pred / "summary.json").write_text(json.dumps({"instruction": "slide the card"}))
    cv2.imwrite(str(tmp_path / "rgb.png"), sample.rgb[..., ::-1])
    (item,) = load_items(pred, rgb=tmp_path / "rgb.png")
    np.testing.assert_array_equal(item.rgb, sample.rgb)
    assert len(item.traces) == 3 and item.instructions == ("slide the card",)
    with pytest.raises(InputError, match="the trace's is"):
        cv2.imwrite(str(tmp_path / "small.png"), sample.rgb[:10, :10])
        load_items(pred, rgb=tmp_path / "small.png")


def test_a_sample_clears_only_what_the_previous_one_drew_and_it_does_not(forged_root):
    import dataclasses

    from tracegen.view.record import log_item

    class Recorder:
        def __init__(self):
            self.logged = []

        def set_time(self, *args, **kwargs):
            pass

        def log(self, path, archetype, static=False):
            self.logged.append((path, type(archetype).__name__))

    first = load_items(forged_root)[0]
    without_frames = dataclasses.replace(first, T_query_cam=None)
    rec, config = Recorder(), ViewConfig()
    drawn = log_item(rec, 0, first, config)
    assert any(p.startswith("world/frames/") for p in drawn)
    rec.logged.clear()
    log_item(rec, 1, without_frames, config, drawn)
    cleared = {p for p, kind in rec.logged if kind == "Clear"}
    assert cleared == {p for p in drawn if p.startswith("world/frames/")}
    assert "world/camera" not in cleared  # redrawn, never cleared (that breaks Rerun's pinhole frames)
