"""End to end: the forged dataset follows docs/data-format.md §3; failures, resume, workers, engines."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from tracegen.cli import main
from tracegen.errors import BackendUnavailableError, InputError
from tracegen.forge.config import tiny_config, with_overrides
from tracegen.forge.forger import EpisodeForger
from tracegen.forge.pipeline import run_forge
from tracegen.forge.sources import discover, open_episode
from tracegen.forge.writer import DatasetWriter, iter_samples, read_card, read_dataset_rows

from .conftest import REAL

EXPECTED_TYPES = {
    "sample_id": pa.string(),
    "episode_id": pa.string(),
    "source": pa.string(),
    "embodiment": pa.string(),
    "query_frame": pa.int32(),
    "image_png": pa.binary(),
    "depth_png": pa.binary(),
    "width": pa.int32(),
    "height": pa.int32(),
    "K": pa.list_(pa.float64()),
    "num_points": pa.int32(),
    "num_steps": pa.int32(),
    "uvz": pa.list_(pa.float32()),
    "valid": pa.list_(pa.bool_()),
    "visible": pa.list_(pa.bool_()),
    "has_depth": pa.bool_(),
    "instructions": pa.list_(pa.string()),
    "meta_json": pa.string(),
}


BAD_INPUTS = ("badsize", "badunit", "broken", "cut", "empty")


@pytest.fixture(scope="module")
def mixed_root(tmp_path_factory, rgbd_root, video_file):
    """Two RGB-D episodes and one RGB-only video beside five bad inputs: a corrupt, an empty and a
    truncated video, depth in the wrong unit and depth of the wrong size."""
    root = tmp_path_factory.mktemp("mixed", numbered=False)
    shutil.copytree(rgbd_root, root / "rgbd")
    shutil.copy(video_file, root / "clip.mp4")
    (root / "broken.mp4").write_bytes(b"\x00\x01garbage" * 50)
    (root / "empty.mp4").write_bytes(b"")
    data = video_file.read_bytes()
    (root / "cut.mp4").write_bytes(data[: len(data) // 2])
    shutil.copytree(rgbd_root / "fixed", root / "badunit")
    meta = json.loads((root / "badunit" / "meta.json").read_text())
    (root / "badunit" / "meta.json").write_text(json.dumps({**meta, "depth_unit_m": 1.0}))
    shutil.copytree(rgbd_root / "fixed", root / "badsize")
    import cv2

    cv2.imwrite(str(root / "badsize" / "depth" / "000005.png"), np.full((8, 8), 900, np.uint16))
    return root


@pytest.fixture(scope="module")
def forged(tmp_path_factory, mixed_root):
    out = tmp_path_factory.mktemp("forged") / "ds"
    summary = run_forge(discover(mixed_root), out, tiny_config())
    return out, summary


def test_dataset_matches_the_documented_schema_and_card(forged):
    out, summary = forged
    card = read_card(out)
    assert card["format"] == "tracegen.forged" and card["schema_version"] == 1
    assert card["trace_spec"]["grid_size"] == 8 and card["trace_spec"]["horizon"] == 8
    assert {"sources", "counts", "shards", "created_by", "forge_config"} <= set(card)
    for shard in card["shards"]:
        schema = pq.read_schema(out / shard["file"])
        assert {f.name: f.type for f in schema} == EXPECTED_TYPES
    rows = read_dataset_rows(out)
    assert card["counts"]["samples"] == len(rows) == summary.samples > 0
    assert len({r["sample_id"] for r in rows}) == len(rows)
    for row in rows:
        assert row["sample_id"] == f"{row['episode_id']}/{row['query_frame']:06d}"
        assert len(row["uvz"]) == row["num_points"] * row["num_steps"] * 3
        assert len(row["visible"]) == row["num_points"] * row["num_steps"]
        assert row["instructions"]


def test_rgb_only_video_gives_2d_traces_and_rgbd_gives_3d(forged):
    out, _ = forged
    samples = list(iter_samples(out))
    by_kind = {}
    for s in samples:
        by_kind.setdefault(s.trace.meta.extra["kind"], []).append(s)
    assert all(not s.trace.has_depth and s.depth is None and s.trace.meta.K is None for s in by_kind["video"])
    rgbd = by_kind["rgbd"]
    assert all(s.trace.has_depth and s.depth is not None for s in rgbd)
    assert all(s.trace.meta.K is not None and s.trace.meta.T_world_cam is not None for s in rgbd)
    # Depth PNGs are millimetres: the query depth decodes back to metres near the trace's z at step 0.
    s = rgbd[0]
    assert abs(float(np.median(s.depth[s.depth > 0])) - 1.9) < 0.4
    assert s.trace.visible.shape == (64, 9) and s.trace.visible.any()


def test_each_bad_input_fails_alone_with_one_line_and_no_rows(forged):
    out, summary = forged
    failed = dict(summary.failed)
    assert sorted(failed) == [f"mixed.{name}" for name in BAD_INPUTS]
    assert all("\n" not in text for text in failed.values())
    assert "broken.mp4" in failed["mixed.broken"] and "empty" in failed["mixed.empty"]
    assert "depth unit" in failed["mixed.badunit"] and "8x8" in failed["mixed.badsize"]
    card = read_card(out)
    assert sorted(f["episode"] for f in card["failed"]) == sorted(failed)
    written = {r["episode_id"] for r in read_dataset_rows(out, ["episode_id"])}
    assert not written & set(failed)  # no partial rows of an episode that failed midway (badsize)
    assert summary.episodes_written == 3
    assert any("failed mixed.broken" in line for line in summary.lines())


def test_hand_held_compensation_keeps_static_background_constant(rgbd_root, scenes):
    """A camera moving past a static wall: with camera-motion compensation the wall's (u, v, z) stay put."""
    config = with_overrides(
        tiny_config(), tracking={"window_frames": 16}, depth_pose={"backend": "rgbd-odometry"}
    )
    ref = next(r for r in discover(rgbd_root) if r.name == "handheld")
    forger = EpisodeForger(config)
    result = forger.forge(ref)
    assert result.error is None and result.rows
    from tracegen.forge.writer import row_to_sample

    trace = row_to_sample(result.rows[0]).trace
    scene = scenes["handheld"]
    gt, _ = scene.ground_truth(trace.meta.query_frame, trace.to_pixels()[:, 0], 2)
    on_wall = np.abs(gt[:, 0, 2] - trace.uvz[:, 0, 2]) < 0.05
    static = on_wall & (np.abs(gt[:, 0, 2] - 2.0) < 0.2) & trace.visible.all(axis=1)
    assert static.sum() > 10
    pix = trace.to_pixels()[static][:, trace.valid]
    drift = np.abs(pix - pix[:, :1]).max(axis=(1, 2))  # per point, pixels, over the whole valid trace
    assert np.median(drift) < 0.3 and np.percentile(drift, 80) < 1.0  # (LK may slip at the card's edge)

    raw = with_overrides(config, lift={"compensate_camera": False})
    trace_raw = row_to_sample(EpisodeForger(raw).forge(ref).rows[0]).trace
    pix_raw = trace_raw.to_pixels()[static][:, trace_raw.valid]
    assert np.median(np.abs(pix_raw - pix_raw[:, :1]).max(axis=(1, 2))) > 3.0


def test_resume_after_an_interruption_writes_each_episode_once(tmp_path, mixed_root, forged, monkeypatch):
    src = tmp_path / "mixed"
    shutil.copytree(mixed_root / "rgbd", src / "rgbd")
    shutil.copy(mixed_root / "clip.mp4", src / "clip.mp4")
    shutil.copy(mixed_root / "broken.mp4", src / "broken.mp4")
    refs = discover(src)
    config = replace(tiny_config(), writer=replace(tiny_config().writer, rows_per_shard=1))
    out = tmp_path / "ds"
    original = EpisodeForger.forge
    calls = {"n": 0}

    def dies_on_third(self, ref):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt  # the run is killed midway
        return original(self, ref)

    monkeypatch.setattr(EpisodeForger, "forge", dies_on_third)
    with pytest.raises(KeyboardInterrupt):
        run_forge(refs, out, config)
    monkeypatch.setattr(EpisodeForger, "forge", original)
    first = read_card(out)
    assert [r.name for r in refs[:2]] == ["broken", "clip"]  # call 1 fails, call 2 is written, call 3 dies
    assert first["counts"]["episodes"] == 1 and [f["episode"] for f in first["failed"]] == ["mixed.broken"]
    # A shard written but not yet in the card (killed between rename and card update) is an orphan.
    (out / "shards" / "part-00099.parquet").write_bytes(b"partial")
    summary = run_forge(refs, out, config)
    assert summary.episodes_resumed == 1 and len(summary.failed) == 1  # the failed episode is retried
    assert not (out / "shards" / "part-00099.parquet").exists()
    rows = read_dataset_rows(out, ["sample_id", "episode_id"])
    reference = read_dataset_rows(forged[0], ["sample_id"])
    assert sorted(r["sample_id"] for r in rows) == sorted(r["sample_id"] for r in reference)
    assert len(rows) == len({r["sample_id"] for r in rows})
    episodes = [e for s in read_card(out)["shards"] for e in s["episodes"]]
    assert len(episodes) == len(set(episodes)) == 3
    again = run_forge(refs, out, config)  # a third run has nothing left but the failed episode
    assert again.episodes_resumed == 3 and again.samples == 0


@pytest.mark.slow
def test_two_worker_processes_give_the_same_samples(tmp_path, rgbd_root, forged):
    summary = run_forge(discover(rgbd_root), tmp_path / "mp", tiny_config(), workers=2)
    assert summary.workers == 2 and not summary.failed
    run_forge(discover(rgbd_root), tmp_path / "seq", tiny_config(), workers=1)
    got = read_dataset_rows(tmp_path / "mp", ["sample_id", "uvz"])
    want = read_dataset_rows(tmp_path / "seq", ["sample_id", "uvz"])
    assert sorted(r["sample_id"] for r in got) == sorted(r["sample_id"] for r in want)
    by_id = {r["sample_id"]: r["uvz"] for r in want}
    assert all(np.allclose(r["uvz"], by_id[r["sample_id"]]) for r in got)


def test_first_query_frame_only_gives_one_window_per_chunk(tmp_path, rgbd_root, forged):
    """tracking.max_queries_per_chunk=1: only windows from each chunk's first frame (how a policy queries)."""
    base = tiny_config()
    config = replace(base, tracking=replace(base.tracking, max_queries_per_chunk=1))
    run_forge(discover(rgbd_root), tmp_path / "first", config)
    run_forge(discover(rgbd_root), tmp_path / "all", base)
    first = read_dataset_rows(tmp_path / "first", ["sample_id", "episode_id"])
    every = read_dataset_rows(tmp_path / "all", ["sample_id", "episode_id"])
    assert len(every) > len(first) >= 1
    assert len({r["episode_id"] for r in first}) == len(first)  # one window per episode (one chunk each)
    assert {r["sample_id"] for r in first} <= {r["sample_id"] for r in every}


def test_ray_engine_without_ray_is_a_clear_error(tmp_path, rgbd_root, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "ray", None)  # as if Ray were not installed
    with pytest.raises(BackendUnavailableError, match="pip install"):
        run_forge(discover(rgbd_root), tmp_path / "ray", tiny_config(), engine="ray")
    assert not (tmp_path / "ray" / "shards").exists()
    assert not (tmp_path / "ray" / "dataset.json").exists()  # no card: a rerun is not refused


def test_writer_refuses_duplicates_and_a_different_trace_spec(tmp_path):
    from tracegen.trace import TraceSpec

    writer = DatasetWriter(tmp_path, TraceSpec(grid_size=4, horizon=4))
    writer.add("a", [], {"too_few_valid_steps": 2})
    with pytest.raises(InputError, match="duplicate"):
        writer.add("a", [])
    writer.close()
    assert read_card(tmp_path)["episodes_without_samples"] == ["a"]
    with pytest.raises(InputError, match="trace_spec"):
        DatasetWriter(tmp_path, TraceSpec(grid_size=5, horizon=4))
    with pytest.raises(InputError, match="already holds"):
        DatasetWriter(tmp_path, TraceSpec(grid_size=4, horizon=4), resume=False)


def test_events_split_chunks_and_label_instructions(tmp_path, rgbd_root):
    ep = tmp_path / "ep"
    shutil.copytree(rgbd_root / "fixed", ep)
    meta = json.loads((ep / "meta.json").read_text())
    meta["instructions"] = []
    meta["events"] = [
        {"label": "reach", "start": 0, "end": 8},
        {"label": "slide card", "start": 8, "end": 16},
    ]
    (ep / "meta.json").write_text(json.dumps(meta))
    result = EpisodeForger(tiny_config()).forge(discover(ep)[0])
    chunks = {json.loads(r["meta_json"])["extra"]["chunk"]: r for r in result.rows}
    assert set(chunks) <= {"reach", "slide card"} and chunks
    for row in result.rows:
        extra = json.loads(row["meta_json"])["extra"]
        start, end = (0, 8) if extra["chunk"] == "reach" else (8, 16)
        assert start <= min(extra["frames"]) and max(extra["frames"]) < end  # windows stay inside their chunk
        assert row["instructions"][0] == ("Reach." if extra["chunk"] == "reach" else "Slide card.")


def test_windows_inside_a_subtask_get_that_subtasks_instructions(tmp_path, rgbd_root):
    """A multi-step episode (a sort) says one thing overall and another per subtask: the rows forged inside
    a ``subtask:`` event carry that subtask's instructions, the rest the episode's."""
    ep = tmp_path / "ep"
    shutil.copytree(rgbd_root / "fixed", ep)
    meta = json.loads((ep / "meta.json").read_text())
    meta["instructions"] = ["sort the cards by colour"]
    meta["events"] = [
        {"label": "reach", "start": 0, "end": 8},  # the chunk (the subtask's span is trimmed away behind it)
        {"label": "subtask:card", "start": 0, "end": 8, "instructions": ["slide the card to the right"]},
        {"label": "slide", "start": 8, "end": 16},
    ]
    (ep / "meta.json").write_text(json.dumps(meta))
    result = EpisodeForger(tiny_config()).forge(discover(ep)[0])  # tiny chunks by events
    said: dict[bool, set[str]] = {}
    for row in result.rows:
        frames = json.loads(row["meta_json"])["extra"]["frames"]
        said.setdefault(max(frames) < 8, set()).add(row["instructions"][0].rstrip(".").lower())
    assert said.get(True) == {"slide the card to the right"}, said
    assert said.get(False, {"sort the cards by colour"}) == {"sort the cards by colour"}, said


def test_malformed_events_are_one_clear_error(tmp_path, rgbd_root):
    ep = tmp_path / "ep"
    shutil.copytree(rgbd_root / "fixed", ep)
    meta = json.loads((ep / "meta.json").read_text())
    meta["events"] = [{"label": "subtask:red", "start": 0, "end": 8, "instructions": [3]}]
    (ep / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(InputError, match="instructions must be strings"):
        open_episode(discover(ep)[0])
    meta["events"] = [{"label": "reach", "start": "soon", "end": 8}]
    (ep / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(InputError, match="start and end must be frame numbers"):
        open_episode(discover(ep)[0])


@pytest.mark.slow
def test_monocular_depth_backend_with_a_tiny_random_depth_anything(tmp_path, video_file):
    from transformers import DepthAnythingConfig, DepthAnythingForDepthEstimation, Dinov2Config

    backbone = Dinov2Config(
        hidden_size=32,
        num_hidden_layers=2,
        num_attention_heads=2,
        intermediate_size=64,
        image_size=56,
        patch_size=14,
        out_features=["stage1", "stage2"],
        reshape_hidden_states=False,
    )
    model_cfg = DepthAnythingConfig(
        backbone_config=backbone,
        reassemble_hidden_size=32,
        neck_hidden_sizes=[16, 32],
        fusion_hidden_size=16,
        head_hidden_size=8,
        reassemble_factors=[2, 1],
        depth_estimation_type="metric",
        max_depth=5,
    )
    DepthAnythingForDepthEstimation(model_cfg).save_pretrained(tmp_path / "da")
    config = with_overrides(
        tiny_config(),
        depth_pose={"backend": "monocular"},
        lift={"min_valid_steps": 1},
        sampling={"max_frames": 8},
    )
    config = replace(
        config,
        depth_pose=replace(
            config.depth_pose,
            monocular=replace(config.depth_pose.monocular, model=str(tmp_path / "da"), input_side=56),
        ),
    )
    result = EpisodeForger(config).forge(discover(video_file)[0])
    assert result.error is None and result.rows
    assert all(r["has_depth"] and r["depth_png"] is not None for r in result.rows)
    assert json.loads(result.rows[0]["meta_json"])["extra"]["K_assumed"] is True


def test_monocular_missing_model_is_a_clear_error(tmp_path, video_file):
    config = with_overrides(tiny_config(), depth_pose={"backend": "monocular"})
    config = replace(
        config,
        depth_pose=replace(
            config.depth_pose, monocular=replace(config.depth_pose.monocular, model="nobody/not-a-model")
        ),
    )
    with pytest.raises(BackendUnavailableError, match="cannot be loaded"):
        EpisodeForger(config).forge(discover(video_file)[0])


def test_cli_forges_and_reports_bad_input_in_one_line(tmp_path, rgbd_root, capsys):
    assert (
        main(
            [
                "forge",
                str(rgbd_root),
                "-o",
                str(tmp_path / "ds"),
                "--config",
                "tiny",
                "--previews",
                "2",
                "--quiet",
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "2 episode(s) written" in out and "previews: 2" in out
    assert len(list((tmp_path / "ds" / "previews").glob("*.png"))) == 2
    assert main(["forge", str(tmp_path / "missing"), "-o", str(tmp_path / "x")]) == 1
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "no such file" in err
    assert main(["forge", str(rgbd_root), "-o", str(tmp_path / "y"), "--set", "tracking.nope=1"]) == 1


def test_configured_depth_range_refuses_implausible_depth(tmp_path, rgbd_root, capsys):
    far_only = ["--set", "depth_pose.depth_range_m=[10.0, 20.0]"]
    assert (
        main(["forge", str(rgbd_root), "-o", str(tmp_path / "z"), "--config", "tiny", "--quiet", *far_only])
        == 1
    )
    assert "outside the plausible range [10.0, 20.0] m" in capsys.readouterr().out  # per-episode failure


@pytest.mark.skipif(not (REAL / "human_teddy_handheld.mp4").is_file(), reason="real data folder absent")
def test_real_hand_held_human_video_gives_2d_traces(tmp_path):
    config = replace(tiny_config(), sampling=replace(tiny_config().sampling, max_frames=30))
    result = EpisodeForger(config).forge(discover(REAL / "human_teddy_handheld.mp4")[0])
    assert result.error is None and result.rows
    assert not any(r["has_depth"] for r in result.rows)
    assert json.loads(result.rows[0]["meta_json"])["extra"]["pose_source"] == "homography"


KILL_SCRIPT = """
import sys, time
from dataclasses import replace
from tracegen.forge.config import tiny_config
from tracegen.forge.forger import EpisodeForger
from tracegen.forge.pipeline import run_forge
from tracegen.forge.sources import discover
original = EpisodeForger.forge
def slow(self, ref):
    result = original(self, ref)
    time.sleep(1.0)
    return result
EpisodeForger.forge = slow
config = replace(tiny_config(), writer=replace(tiny_config().writer, rows_per_shard=1))
run_forge(discover(sys.argv[1]), sys.argv[2], config)
"""


@pytest.mark.slow
def test_a_killed_process_resumes_without_duplicates(tmp_path, rgbd_root):
    """SIGKILL a real forge process once its first shard is on disk, then resume."""
    import os
    import signal
    import subprocess
    import sys
    import time

    src = tmp_path / "src"
    for i in range(4):
        shutil.copytree(rgbd_root / ("fixed" if i % 2 else "handheld"), src / f"ep{i}")
    out = tmp_path / "ds"
    proc = subprocess.Popen([sys.executable, "-c", KILL_SCRIPT, str(src), str(out)])
    deadline = time.time() + 60
    while time.time() < deadline and proc.poll() is None:
        if (out / "dataset.json").is_file() and read_card(out)["shards"]:
            break
        time.sleep(0.05)
    assert proc.poll() is None, "the run finished before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    done_before = read_card(out)["counts"]["episodes"]
    assert 1 <= done_before < 4
    config = replace(tiny_config(), writer=replace(tiny_config().writer, rows_per_shard=1))
    summary = run_forge(discover(src), out, config)
    assert summary.episodes_resumed == done_before
    card = read_card(out)
    episodes = [e for s in card["shards"] for e in s["episodes"]]
    assert sorted(episodes) == [f"src.ep{i}" for i in range(4)]
    ids = [r["sample_id"] for r in read_dataset_rows(out, ["sample_id"])]
    assert len(ids) == len(set(ids)) == card["counts"]["samples"]


def test_training_reader_accepts_the_forged_dataset(forged):
    """Interoperability with the trainer's reader (issue 7), which is written against data-format §3."""
    import tracegen.train.sources as sources
    from tracegen.trace import TraceSpec
    from tracegen.train.config import FilterConfig

    out, summary = forged
    source = sources.open_source(out, TraceSpec(grid_size=8, horizon=8), FilterConfig(min_point_motion=0.0))
    report = sources.FilterReport()
    refs = source.index(0, report)
    assert report.rows == summary.samples and not report.corrupt
    sample = source.load(refs[0])
    assert sample.uvz.shape == (64, 9, 3)


def test_vlm_instructions_reach_the_rows(tmp_path, rgbd_root):
    from .test_instructions import GOOD, ScriptedServer, chat

    ep = tmp_path / "ep"
    shutil.copytree(rgbd_root / "fixed", ep)
    meta = json.loads((ep / "meta.json").read_text())
    (ep / "meta.json").write_text(json.dumps({**meta, "instructions": []}))
    with ScriptedServer([chat(json.dumps(GOOD))] * 4) as server:
        config = with_overrides(
            tiny_config(),
            instructions={"backend": "vlm", "base_url": server.url},
            chunking={"by_motion": False},
        )
        result = EpisodeForger(config, cache_dir=tmp_path / "cache").forge(discover(ep)[0])
        assert len(server.requests) == 1  # one chunk, one request
        images = [p for p in server.requests[0][1]["messages"][0]["content"] if p["type"] == "image_url"]
        assert len(images) == 3
    assert result.rows and all(r["instructions"] == list(GOOD.values()) for r in result.rows)
    assert result.instruction_sources == {"vlm": 1}


def test_long_videos_are_streamed_with_a_bounded_frame_buffer(monkeypatch, scenes):
    """At most about one window of frames is alive at any time, however long the episode."""
    import weakref

    from tracegen.forge import forger as forger_module
    from tracegen.forge.episode import Episode, EpisodeRef, Frame

    rgb = [scenes["handheld"].render(t)[0] for t in range(scenes["handheld"].num_frames)]
    alive: list[weakref.ref] = []
    peak = {"frames": 0}

    def reader():
        for i in range(120):
            frame = Frame(index=i, rgb=rgb[(i // 8) % len(rgb)].copy())
            alive.append(weakref.ref(frame.rgb))  # the pipeline keeps this array (no resize at 96 px)
            peak["frames"] = max(peak["frames"], sum(r() is not None for r in alive))
            yield frame

    episode = Episode("long.video", "long", "video", 10.0, (96, 72), None, False, reader)
    monkeypatch.setattr(forger_module, "open_episode", lambda ref: episode)
    config = with_overrides(tiny_config(), chunking={"by_motion": False})
    result = EpisodeForger(config).forge(EpisodeRef("video", "long.mp4", "long", "video"))
    assert result.error is None and result.frames == 120 and result.windows > 20
    assert config.tracking.window_frames <= peak["frames"] <= config.tracking.window_frames + 2


class FakeRay:
    """Just enough of Ray's task API (init, remote, wait, get), run synchronously, to exercise the
    Ray engine's scheduling and result handling where Ray itself is not installed."""

    def __init__(self):
        self.initialized = None
        self.submitted = 0

    def is_initialized(self):
        return self.initialized is not None

    def init(self, **kwargs):
        self.initialized = kwargs
        self.in_flight = self.max_in_flight = 0

    def shutdown(self):
        self.shut_down = True

    def put(self, value):
        return value

    def remote(self, **options):
        fake = self

        def wrap(fn):
            class Remote:
                @staticmethod
                def remote(*args):
                    fake.submitted += 1
                    fake.in_flight += 1
                    fake.max_in_flight = max(fake.max_in_flight, fake.in_flight)
                    return FakeRef(fn(*args))

            return Remote

        return wrap

    def wait(self, pending, num_returns=1):
        return pending[:num_returns], pending[num_returns:]

    def get(self, ref):
        self.in_flight -= 1
        return ref.value


class FakeRef:
    """A hashable handle, as Ray's ObjectRef is."""

    def __init__(self, value):
        self.value = value


def test_ray_engine_schedules_every_episode_through_ray_tasks(tmp_path, rgbd_root, monkeypatch):
    import sys

    fake = FakeRay()
    monkeypatch.setitem(sys.modules, "ray", fake)
    summary = run_forge(discover(rgbd_root), tmp_path / "ray", tiny_config(), engine="ray", workers=2)
    assert fake.initialized == {"address": "local", "num_cpus": 2, "include_dashboard": False}
    assert fake.submitted == 2 and fake.shut_down  # the run started this instance, so it stops it
    assert summary.episodes_written == 2 and summary.engine == "ray"
    run_forge(discover(rgbd_root), tmp_path / "seq", tiny_config())
    got = sorted(r["sample_id"] for r in read_dataset_rows(tmp_path / "ray", ["sample_id"]))
    assert got == sorted(r["sample_id"] for r in read_dataset_rows(tmp_path / "seq", ["sample_id"]))


def test_resuming_with_other_settings_is_refused(tmp_path, rgbd_root):
    config = tiny_config()
    run_forge(discover(rgbd_root), tmp_path / "ds", config)
    run_forge(discover(rgbd_root), tmp_path / "ds", config)  # same settings: resumes (nothing to do)
    other = with_overrides(config, tracking={"window_frames": config.tracking.window_frames + 4})
    with pytest.raises(InputError, match=r"other settings \(tracking\.window_frames: "):
        run_forge(discover(rgbd_root), tmp_path / "ds", other)
