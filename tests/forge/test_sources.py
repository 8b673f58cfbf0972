"""Every source kind opens a small sample; bad inputs give one clear one-line error."""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest

from tracegen.errors import InputError
from tracegen.forge.sources import discover, open_episode

from .conftest import FRAMES, REAL, SIZE, write_video


def frames_of(ref):
    return list(open_episode(ref).iter_frames())


def test_rgbd_folder_reads_depth_in_metres_with_intrinsics_and_poses(rgbd_root, scenes):
    refs = discover(rgbd_root)
    assert [r.name for r in refs] == ["fixed", "handheld"]
    episode = open_episode(refs[1])
    assert episode.has_depth and episode.has_poses and episode.has_intrinsics
    assert episode.instructions == ["Slide the card to the right."]
    frames = list(episode.iter_frames())
    assert len(frames) == FRAMES
    _, true_depth = scenes["handheld"].render(3)
    assert np.abs(frames[3].depth - true_depth).max() < 1e-3  # millimetre PNG -> metres
    np.testing.assert_allclose(frames[3].T_world_cam, scenes["handheld"].T_world_cam[3])


def test_video_file_streams_all_frames(video_file):
    (ref,) = discover(video_file)
    assert ref.kind == "video"
    episode = open_episode(ref)
    assert not episode.has_depth and episode.image_size == SIZE
    assert len(frames_of(ref)) == FRAMES


def test_image_folder(tmp_path, scenes):
    for t in range(5):
        cv2.imwrite(str(tmp_path / f"f{t}.png"), scenes["fixed"].render(t)[0][..., ::-1])
    (ref,) = discover(tmp_path)
    assert ref.kind == "images"
    frames = frames_of(ref)
    assert len(frames) == 5 and frames[0].rgb.shape == (SIZE[1], SIZE[0], 3)


def test_lerobot_v3_splits_the_shared_mp4_by_timestamps(lerobot_root):
    refs = discover(lerobot_root)
    assert [r.option("episode_index") for r in refs] == [0, 1]
    episodes = [open_episode(r) for r in refs]
    assert episodes[1].instructions == ["slide the card while filming"]
    counts = [len(list(e.iter_frames())) for e in episodes]
    assert counts == [FRAMES, FRAMES]
    # The second episode starts where the first ends: its first frame is the hand-held scene's first.
    first0 = next(episodes[0].iter_frames()).rgb.astype(float)
    first1 = next(episodes[1].iter_frames()).rgb.astype(float)
    assert np.abs(first0 - first1).mean() > 5


def write_released_episode(ep):
    """An authors'-layout episode: one 4x4-grid sample moving 1 px per step for 6 of 10 steps."""
    from tracegen.trace import query_grid

    (ep / "images").mkdir(parents=True)
    (ep / "samples").mkdir()
    cv2.imwrite(str(ep / "images" / "vid_0.png"), np.zeros((40, 50, 3), np.uint8))
    grid = query_grid(50, 40, 4)
    traj = np.full((16, 10, 3), -np.inf, np.float32)
    for k in range(6):
        traj[:, k, :2] = grid + np.array([k, 0])
        traj[:, k, 2] = 1.0
    np.savez(
        ep / "samples" / "vid_0.npz",
        traj=traj,
        keypoints=grid,
        valid_steps=np.arange(10) < 6,
        frame_index=np.array([0]),
        image_path=np.array("images/vid_0.png"),
    )
    (ep / "three_instructions.json").write_text(
        json.dumps({"instruction_1": "Push it.", "instruction_2": "a", "instruction_3": "b"})
    )
    return grid


def test_released_episode_is_forged_without_tracking(tmp_path):
    from dataclasses import replace

    from tracegen.forge.config import tiny_config
    from tracegen.forge.forger import EpisodeForger
    from tracegen.trace import TraceSpec

    write_released_episode(tmp_path / "vid")
    config = replace(tiny_config(), trace=TraceSpec(grid_size=4, horizon=8))
    result = EpisodeForger(config).forge(discover(tmp_path)[0])
    assert result.error is None and len(result.rows) == 1
    assert result.rows[0]["instructions"][0] == "Push it." and result.rows[0]["has_depth"]
    other = EpisodeForger(tiny_config()).forge(discover(tmp_path)[0])  # an 8x8 dataset cannot take 4x4 traces
    assert not other.rows and other.rejected == {"grid_mismatch": 1}


def test_sim_episode_folder_is_detected_as_sim(tmp_path, rgbd_root):
    shutil.copytree(rgbd_root / "fixed", tmp_path / "ep")
    (tmp_path / "ep" / "sim").mkdir()
    (ref,) = discover(tmp_path / "ep")
    assert ref.kind == "sim" and open_episode(ref).kind == "sim"


def test_released_layout_becomes_traces(tmp_path):
    from tracegen.forge.sources.released import read_instructions, read_released_samples
    from tracegen.trace import TraceSpec

    ep = tmp_path / "vid"
    grid = write_released_episode(ep)
    assert discover(tmp_path)[0].kind == "released"
    (sample,) = read_released_samples(ep, TraceSpec(grid_size=4, horizon=8), "src", "vid")
    assert sample.trace.num_valid == 6 and sample.trace.has_depth
    np.testing.assert_allclose(sample.trace.uvz[:, 5, 0], (grid[:, 0] + 5) / 50, rtol=1e-6)
    np.testing.assert_allclose(sample.trace.uvz[:, 8], sample.trace.uvz[:, 5])  # padded with the last step
    assert read_instructions(ep)[0] == "Push it."


def one_line(err: pytest.ExceptionInfo) -> str:
    text = str(err.value)
    assert "\n" not in text
    return text


@pytest.mark.parametrize("content", [b"", b"\x00" * 10, b"not a video at all" * 100])
def test_corrupt_or_empty_video_gives_one_line_error(tmp_path, content):
    path = tmp_path / "bad.mp4"
    path.write_bytes(content)
    with pytest.raises(InputError) as err:
        ref = discover(path)[0]
        frames_of(ref)
    assert "bad.mp4" in one_line(err)


def test_truncated_video_gives_one_line_error(tmp_path, video_file):
    data = video_file.read_bytes()
    path = tmp_path / "cut.mp4"
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError) as err:
        frames_of(discover(path)[0])
    assert "cut.mp4" in one_line(err)


def test_zero_frame_video_gives_one_line_error(tmp_path):
    path = write_video(tmp_path / "empty.mp4", np.zeros((0, 16, 16, 3), np.uint8))
    with pytest.raises(InputError) as err:
        frames_of(discover(path)[0])
    assert "empty.mp4" in one_line(err)


def test_wrong_depth_unit_is_refused(tmp_path, rgbd_root):
    ep = tmp_path / "ep"
    shutil.copytree(rgbd_root / "fixed", ep)
    meta = json.loads((ep / "meta.json").read_text())
    meta["depth_unit_m"] = 1.0  # millimetre values read as metres: median about 1900 m
    (ep / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(InputError) as err:
        open_episode(discover(ep)[0])
    assert "depth unit" in one_line(err)


def test_unknown_depth_unit_and_missing_unit_are_refused(tmp_path, rgbd_root):
    ep = tmp_path / "ep"
    shutil.copytree(rgbd_root / "fixed", ep)
    (ep / "meta.json").unlink()
    with pytest.raises(InputError, match="depth unit not stated"):
        open_episode(discover(ep)[0])
    with pytest.raises(InputError, match="unknown depth unit"):
        open_episode(discover(ep, options={"depth_unit": "furlongs"})[0])
    assert open_episode(discover(ep, options={"depth_unit": "mm"})[0]).has_depth


def test_depth_of_wrong_size_is_refused(tmp_path, rgbd_root):
    ep = tmp_path / "ep"
    shutil.copytree(rgbd_root / "fixed", ep)
    cv2.imwrite(str(ep / "depth" / "000000.png"), np.full((10, 10), 1000, np.uint16))
    with pytest.raises(InputError) as err:
        open_episode(discover(ep)[0])
    assert "000000.png" in one_line(err) and "10x10" in str(err.value)


def test_missing_path_and_empty_folder(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        discover(tmp_path / "nope")
    with pytest.raises(InputError, match="no episodes found"):
        discover(tmp_path)


@pytest.mark.skipif(not (REAL / "franka_drawer_rgbd").is_dir(), reason="real data folder absent")
def test_real_single_rgbd_frame_uses_its_depth_scale_and_colour_intrinsics():
    (ref,) = discover(REAL / "franka_drawer_rgbd")
    episode = open_episode(ref)
    (frame,) = list(episode.iter_frames())
    valid = frame.depth[frame.depth > 0]
    assert 0.2 < np.median(valid) < 3.0  # depth_scale 0.001 (not the misleading "x10" note)
    assert abs(frame.K[0, 0] - 642.867) < 0.01  # colour intrinsics preferred


@pytest.mark.skipif(not (REAL / "droid_candybar").is_dir(), reason="real data folder absent")
def test_real_droid_video_takes_its_task_text_from_the_sidecar():
    episode = open_episode(discover(REAL / "droid_candybar" / "exterior1.mp4")[0])
    assert any("candy bar" in text for text in episode.instructions)
    assert episode.image_size == (320, 180)
