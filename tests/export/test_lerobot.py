"""tracegen export lerobot: LeRobot v3.0 layout, and a round trip through tracegen's own LeRobot reader."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from tracegen import cli
from tracegen.errors import InputError
from tracegen.export import LeRobotExportConfig, export_lerobot, read_lerobot_traces
from tracegen.export.lerobot import IMAGE_KEY, UVZ_KEY
from tracegen.forge.sources import discover, open_episode
from tracegen.forge.writer import iter_samples

# meta/info.json keys of LeRobot's published v3.0 format, and the five index features every dataset has
INFO_KEYS = {
    "codebase_version", "robot_type", "total_episodes", "total_frames", "total_tasks", "chunks_size",
    "data_files_size_in_mb", "video_files_size_in_mb", "fps", "splits", "data_path", "video_path", "features",
}  # fmt: skip
DEFAULT_FEATURES = {"timestamp": "float32", "frame_index": "int64", "episode_index": "int64"}
DEFAULT_FEATURES |= {"index": "int64", "task_index": "int64"}


@pytest.fixture(scope="module")
def exported(forged_root, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("lerobot") / "ds"
    summary = export_lerobot(forged_root, out)
    assert summary.out == out and summary.frames > 0
    return out


def _by_episode(forged_root):
    episodes: dict[str, list] = {}
    for sample in iter_samples(forged_root):
        episodes.setdefault(sample.episode_id, []).append(sample)
    return [sorted(v, key=lambda s: s.trace.meta.query_frame) for v in episodes.values()]


def test_layout_and_info_follow_the_v3_spec(exported, forged_root):
    info = json.loads((exported / "meta" / "info.json").read_text())
    assert set(info) == INFO_KEYS and info["codebase_version"] == "v3.0"
    samples = sum(len(e) for e in _by_episode(forged_root))
    assert info["total_frames"] == samples and info["total_episodes"] == 2
    assert info["splits"] == {"train": "0:2"}
    feats = info["features"]
    for key, dtype in DEFAULT_FEATURES.items():
        assert feats[key] == {"dtype": dtype, "shape": [1], "names": None}
    video = feats[IMAGE_KEY]
    assert video["dtype"] == "video" and video["shape"] == [72, 96, 3]
    assert video["info"]["video.fps"] == info["fps"] and video["info"]["video.codec"] == "h264"
    data = exported / info["data_path"].format(chunk_index=0, file_index=0)
    table = pq.read_table(data)
    assert set(table.column_names) == {k for k, f in feats.items() if f["dtype"] != "video"}
    assert table.num_rows == samples
    assert (exported / info["video_path"].format(video_key=IMAGE_KEY, chunk_index=0, file_index=0)).is_file()
    rows = table.to_pylist()
    assert [r["index"] for r in rows] == list(range(samples))
    for r in rows:
        assert r["timestamp"] == pytest.approx(r["frame_index"] / info["fps"])
        assert np.asarray(r[UVZ_KEY]).shape == tuple(feats[UVZ_KEY]["shape"])


def test_episodes_metadata_points_at_contiguous_rows_and_video_spans(exported):
    info = json.loads((exported / "meta" / "info.json").read_text())
    episodes = pq.read_table(exported / "meta" / "episodes" / "chunk-000" / "file-000.parquet").to_pylist()
    assert [e["episode_index"] for e in episodes] == [0, 1]
    start = 0
    for e in episodes:
        assert e["dataset_from_index"] == start and e["dataset_to_index"] == start + e["length"]
        span = e[f"videos/{IMAGE_KEY}/to_timestamp"] - e[f"videos/{IMAGE_KEY}/from_timestamp"]
        assert span == pytest.approx(e["length"] / info["fps"])
        assert e[f"videos/{IMAGE_KEY}/from_timestamp"] == pytest.approx(start / info["fps"])
        start = e["dataset_to_index"]
    tasks = pq.read_table(exported / "meta" / "tasks.parquet")
    pandas_meta = json.loads(tasks.schema.metadata[b"pandas"])
    assert pandas_meta["index_columns"] == ["task"]  # pandas (LeRobot) reads the task strings as the index
    assert set(tasks.column("task").to_pylist()) == {t for e in episodes for t in e["tasks"]}


def test_round_trip_through_tracegens_lerobot_reader(exported, forged_root):
    import cv2

    refs = discover(exported)
    assert [r.kind for r in refs] == ["lerobot", "lerobot"]
    for ref, samples in zip(refs, _by_episode(forged_root), strict=True):
        episode = open_episode(ref)
        frames = [f.rgb for f in episode.reader()]
        assert len(frames) == episode.num_frames == len(samples)
        assert episode.image_size == (96, 72)
        assert samples[0].instructions[0] in episode.instructions
        for frame, sample in zip(frames, samples, strict=True):
            luma = [cv2.cvtColor(x, cv2.COLOR_RGB2GRAY).astype(int) for x in (frame, sample.rgb)]
            assert np.abs(luma[0] - luma[1]).mean() < 3.0  # H.264 at crf 18, full range kept
            bias = (frame.astype(int) - sample.rgb.astype(int)).mean()
            assert abs(bias) < 3.0, "colour range lost (full-range RGB read as limited-range video)"


def test_traces_depth_and_intrinsics_round_trip_exactly(exported, forged_root):
    from tracegen.forge.writer import decode_png

    forged = [s for e in _by_episode(forged_root) for s in e]
    back = list(read_lerobot_traces(exported))
    assert len(back) == len(forged)
    for (_, _, trace), sample in zip(back, forged, strict=True):
        np.testing.assert_array_equal(trace.uvz, sample.trace.uvz)
        np.testing.assert_array_equal(trace.visible, sample.trace.visible)
        np.testing.assert_array_equal(trace.valid, sample.trace.valid)
        np.testing.assert_array_equal(trace.meta.K, sample.trace.meta.K)
        np.testing.assert_allclose(trace.meta.T_world_cam, sample.trace.meta.T_world_cam)
        assert trace.meta.query_frame == sample.trace.meta.query_frame
    row = pq.read_table(exported / "data" / "chunk-000" / "file-000.parquet").to_pylist()[0]
    depth = decode_png(row["observation.depth"]["bytes"])
    assert depth.dtype == np.uint16
    np.testing.assert_allclose(depth * 0.001, forged[0].depth, atol=1e-6)


def test_stats_cover_every_numeric_feature(exported, forged_root):
    info = json.loads((exported / "meta" / "info.json").read_text())
    stats = json.loads((exported / "meta" / "stats.json").read_text())
    numeric = {k for k, f in info["features"].items() if f["dtype"] not in ("string",)}
    assert numeric == set(stats)  # a LeRobot policy normalises every observation feature by these
    assert np.asarray(stats[UVZ_KEY]["std"]).shape == (64, 9, 3)
    # images: per channel over all pixels, RGB in [0, 1] as LeRobot computes them
    pixels = np.concatenate([s.rgb.reshape(-1, 3) / 255.0 for s in iter_samples(forged_root)])
    np.testing.assert_allclose(np.asarray(stats[IMAGE_KEY]["mean"]).ravel(), pixels.mean(0), rtol=1e-9)
    np.testing.assert_allclose(np.asarray(stats[IMAGE_KEY]["std"]).ravel(), pixels.std(0), rtol=1e-6)
    assert np.asarray(stats["observation.depth"]["max"]).shape == (1, 1, 1)


def test_forge_runs_on_the_export(exported, tmp_path):
    from tracegen.forge.config import tiny_config
    from tracegen.forge.pipeline import run_forge

    summary = run_forge(discover(exported), tmp_path / "again", tiny_config())
    assert not summary.failed


def test_fps_option_sets_timestamps(forged_root, tmp_path, capsys):
    summary = export_lerobot(forged_root, tmp_path / "ds", LeRobotExportConfig(fps=5))
    info = json.loads((tmp_path / "ds" / "meta" / "info.json").read_text())
    assert summary.fps == info["fps"] == 5
    assert cli.main(["export", "lerobot", str(forged_root), "-o", str(tmp_path / "cli"), "--fps", "4"]) == 0
    assert "at 4 fps" in capsys.readouterr().out
    # the old positional OUT still works, with a deprecation line
    assert cli.main(["export", "lerobot", str(forged_root), str(tmp_path / "old"), "--fps", "4"]) == 0
    assert "deprecated; use -o/--out" in capsys.readouterr().err and (tmp_path / "old").is_dir()


def test_existing_output_and_bad_input_are_one_line_errors_without_output(forged_root, tmp_path, capsys):
    out = tmp_path / "ds"
    out.mkdir()
    with pytest.raises(InputError, match="already exists"):
        export_lerobot(forged_root, out)
    assert cli.main(["export", "lerobot", str(tmp_path / "nope"), "-o", str(tmp_path / "o")]) == 1
    err = capsys.readouterr().err
    assert "not a forged dataset" in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")], "no temporary folder left"


def test_unknown_codec_is_one_clear_error_without_output(forged_root, tmp_path, capsys):
    argv = ["export", "lerobot", str(forged_root), "-o", str(tmp_path / "o"), "--codec", "nope"]
    assert cli.main(argv) == 1
    assert "codec 'nope': not available" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []
