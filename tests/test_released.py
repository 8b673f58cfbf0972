"""tracegen.released: the one reader of the authors' layout, and forging and training agreeing on it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from tracegen import released
from tracegen.errors import InputError
from tracegen.trace import TraceSpec

SPEC = TraceSpec(grid_size=3, horizon=6)
W, H = 40, 30


def write_episode(
    root: Path,
    name: str = "vid",
    steps: int = 10,
    moving: int = 5,
    depth: str = "raw",
    instructions: object = None,
    frames: int = 3,
    frame: int = 1,
) -> Path:
    """One episode: a 3x3 grid moving 2 px right per step for ``moving`` steps at 0.8 m, -inf after."""
    ep = root / name
    for sub in ("images", "samples", "depth"):
        (ep / sub).mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.full((H, W, 3), 100, np.uint8)).save(ep / "images" / f"{name}_{frame}.png")
    u, v = np.meshgrid(np.linspace(0, W - 1, 3), np.linspace(0, H - 1, 3))
    start = np.stack([u.ravel(), v.ravel(), np.full(9, 0.8)], -1)
    traj = np.full((9, steps, 3), -np.inf)
    for t in range(moving):
        traj[:, t] = start + np.array([2.0 * t, 0.0, 0.0])
    np.savez(
        ep / "samples" / f"{name}_{frame}.npz",
        traj=traj,
        valid_steps=np.arange(steps) < moving,
        keypoints=start[:, :2],
        frame_index=np.array([frame]),
        image_path=np.array(f"images/{name}_{frame}.png"),
    )
    if depth == "raw":
        d = np.full((H, W), 0.8, np.float32)
        d[0, 0] = np.nan
        np.savez(ep / "depth" / f"{name}_{frame}_raw.npz", depth=d)
    elif depth == "png":
        Image.fromarray(np.full((H, W), 8000, np.uint16)).save(ep / "depth" / f"{name}_{frame}.png")
    K = np.stack([np.array([[50.0 + i, 0, 20], [0, 50.0 + i, 15], [0, 0, 1]]) for i in range(frames)])
    np.savez(ep / f"{name}.npz", intrinsics=K)
    text = instructions if instructions is not None else {"instruction_2": "b", "instruction_1": "a"}
    (ep / released.INSTRUCTIONS_FILE).write_text(json.dumps(text))
    return ep


def test_sample_is_read_by_the_documented_rules(tmp_path):
    ep = write_episode(tmp_path)
    s = released.read_sample(released.sample_files(ep)[0], SPEC.num_steps)
    assert s.num_valid == 5 and s.has_depth and s.frame == 1
    np.testing.assert_allclose(s.uvz[-1, 4], [(39 + 8) / W, 29 / H, 0.8], rtol=1e-6)
    np.testing.assert_array_equal(s.uvz[:, 5:], np.repeat(s.uvz[:, 4:5], 2, axis=1))  # padding = last step
    assert s.K is not None and s.K[0, 0] == 51.0  # the query frame's intrinsics (frame_index 1)
    assert s.depth is not None and s.depth[0, 0] == 0.0 and s.depth[1, 1] == pytest.approx(0.8)


def test_depth_png_is_tenths_of_millimetres(tmp_path):
    ep = write_episode(tmp_path, depth="png")
    depth = released.read_depth(ep, "vid_1", (W, H))
    assert depth is not None and depth.mean() == pytest.approx(0.8)
    with pytest.raises(InputError, match="depth is"):
        released.read_depth(ep, "vid_1", (W + 1, H))


def test_instruction_formats(tmp_path):
    assert released.read_instructions(write_episode(tmp_path / "a")) == ["a", "b"]
    assert released.read_instructions(write_episode(tmp_path / "b", instructions=[" x ", 3, ""])) == ["x"]
    with pytest.raises(InputError, match="instruction_1"):
        released.read_instructions(write_episode(tmp_path / "c", instructions="just text"))


def test_non_finite_values_end_the_valid_steps(tmp_path):
    traj = np.tile(np.array([1.0, 1.0, 0.5]), (4, 8, 1))
    traj[2, 3, 0] = np.nan  # one point of step 3 -> steps 0..2 valid
    uvz, num_valid, has_depth = released.to_uvz(traj, np.ones(8, bool), 10, 10, 6)
    assert num_valid == 3 and has_depth and np.isfinite(uvz).all()
    traj[:, 0] = -np.inf
    uvz, num_valid, has_depth = released.to_uvz(traj, np.ones(8, bool), 10, 10, 6)
    assert num_valid == 0 and not has_depth and np.isfinite(uvz).all()
    flat = np.ones((4, 8, 3))
    flat[..., 2] = 0.0  # a z channel without depth
    uvz, num_valid, has_depth = released.to_uvz(flat, np.arange(8) < 4, 10, 10, 6)
    assert num_valid == 4 and not has_depth and (uvz[..., 2] == 0).all()


def test_episode_detection(tmp_path):
    write_episode(tmp_path / "root", "b")
    write_episode(tmp_path / "root", "a")
    (tmp_path / "root" / "only_samples" / "samples").mkdir(parents=True)
    assert [p.name for p in released.episodes(tmp_path / "root")] == ["a", "b"]
    assert released.episodes(tmp_path / "root" / "a") == [tmp_path / "root" / "a"]
    with pytest.raises(InputError, match="images/ and samples/"):
        released.episodes(tmp_path / "root" / "only_samples")


def test_forge_and_training_read_the_same_sample(tmp_path):
    """Both packages see the same trace, depth, intrinsics and instructions for one released sample."""
    pytest.importorskip("cv2")
    from tracegen.forge.sources.released import read_released_samples
    from tracegen.train.config import FilterConfig
    from tracegen.train.sources import AuthorsSource, FilterReport

    ep = write_episode(tmp_path / "root")
    (forged,) = read_released_samples(ep, SPEC, "src", "vid")
    source = AuthorsSource(tmp_path / "root", SPEC, FilterConfig(min_valid_steps=2))
    report = FilterReport()
    (ref,) = source.index(0, report)
    raw = source.load(ref)
    assert forged.trace is not None
    np.testing.assert_array_equal(forged.trace.uvz, raw.uvz)
    np.testing.assert_array_equal(forged.trace.valid, raw.valid)
    np.testing.assert_array_equal(forged.trace.meta.K, raw.K)
    np.testing.assert_array_equal(forged.depth, raw.depth)
    assert forged.trace.has_depth == raw.has_depth and raw.instructions == released.read_instructions(ep)
