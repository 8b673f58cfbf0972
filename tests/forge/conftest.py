"""Tiny synthetic inputs with known answers for the TraceForge tests (all made in tmp folders)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tracegen.forge.config import tiny_config
from tracegen.forge.synthetic import make_scene, write_rgbd_episode

REAL = Path(__file__).resolve().parents[3] / "shared" / "data" / "real"
if not REAL.is_dir():
    REAL = Path("/work/shared/data/real")

SIZE = (96, 72)
FRAMES = 16


def write_video(path: Path, frames: np.ndarray, fps: int = 10, codec: str = "mpeg4") -> Path:
    """Encode RGB frames (T, H, W, 3) with PyAV."""
    import av

    path.parent.mkdir(parents=True, exist_ok=True)
    with av.open(str(path), "w") as container:
        stream = container.add_stream(codec, rate=fps)
        stream.width, stream.height = frames.shape[2], frames.shape[1]
        stream.pix_fmt = "yuv420p"
        for rgb in frames:
            for packet in stream.encode(
                av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24")
            ):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    return path


def render_frames(scene) -> np.ndarray:
    return np.stack([scene.render(t)[0] for t in range(scene.num_frames)])


@pytest.fixture(scope="session")
def scenes():
    return {
        "fixed": make_scene(num_frames=FRAMES, size=SIZE, camera="fixed", seed=0),
        "handheld": make_scene(num_frames=FRAMES, size=SIZE, camera="handheld", seed=1),
    }


@pytest.fixture(scope="session")
def rgbd_root(tmp_path_factory, scenes) -> Path:
    """A folder with two tracegen.rgbd episodes (fixed and hand-held camera), poses included."""
    root = tmp_path_factory.mktemp("rgbd")
    for name, scene in scenes.items():
        write_rgbd_episode(scene, root / name, extra_meta={"camera": name})
    return root


@pytest.fixture(scope="session")
def video_file(tmp_path_factory, scenes) -> Path:
    return write_video(tmp_path_factory.mktemp("video") / "slide.mp4", render_frames(scenes["handheld"]))


@pytest.fixture(scope="session")
def lerobot_root(tmp_path_factory, scenes) -> Path:
    """A LeRobot v3.0 dataset: 2 episodes concatenated in one MP4, Parquet metadata."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    root = tmp_path_factory.mktemp("lerobot")
    frames = np.concatenate([render_frames(scenes["fixed"]), render_frames(scenes["handheld"])])
    key = "observation.images.front"
    write_video(root / "videos" / key / "chunk-000" / "file-000.mp4", frames, fps=10)
    info = {
        "codebase_version": "v3.0",
        "fps": 10,
        "robot_type": "so100",
        "total_episodes": 2,
        "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4",
        "features": {
            key: {
                "dtype": "video",
                "shape": [SIZE[1], SIZE[0], 3],
                "names": ["height", "width", "channels"],
                "info": {"video.height": SIZE[1], "video.width": SIZE[0], "video.fps": 10},
            }
        },
    }
    (root / "meta").mkdir(parents=True)
    (root / "meta" / "info.json").write_text(json.dumps(info))
    rows = []
    for i, task in enumerate(["slide the card right", "slide the card while filming"]):
        rows.append(
            {
                "episode_index": i,
                "tasks": [task],
                "length": FRAMES,
                f"videos/{key}/chunk_index": 0,
                f"videos/{key}/file_index": 0,
                f"videos/{key}/from_timestamp": i * FRAMES / 10.0,
                f"videos/{key}/to_timestamp": (i + 1) * FRAMES / 10.0,
            }
        )
    (root / "meta" / "episodes" / "chunk-000").mkdir(parents=True)
    pq.write_table(pa.Table.from_pylist(rows), root / "meta" / "episodes" / "chunk-000" / "file-000.parquet")
    return root


@pytest.fixture()
def config():
    return tiny_config()
