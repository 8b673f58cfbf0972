"""TraceForge on a real local Ray instance (one per module, 2 CPUs): the same dataset as the local engine,
row for row; a killed worker is retried without a duplicate or missing episode; bounded tasks in flight."""

from __future__ import annotations

import threading
import time
from dataclasses import replace

import pytest

from tracegen.cli import main
from tracegen.forge.config import tiny_config
from tracegen.forge.pipeline import run_forge
from tracegen.forge.ray_engine import RayRunStats
from tracegen.forge.sources import discover
from tracegen.forge.synthetic import make_scene, write_rgbd_episode
from tracegen.forge.synthetic_sources import synthetic_refs, write_released_episode
from tracegen.forge.writer import read_card, read_dataset_rows
from tracegen.trace import TraceSpec

ray = pytest.importorskip("ray")

CPUS = 2
KILL_POLL_S = 0.005
KILL_TIMEOUT_S = 120.0
LONG_FRAMES = 48  # episodes long enough (seconds) for the test to catch a worker mid-episode


@pytest.fixture(scope="module", autouse=True)
def local_ray():
    """One local Ray instance for the module, stopped at the end (the engine reuses a running one)."""
    if ray.is_initialized():
        ray.shutdown()
    ray.init(address="local", num_cpus=CPUS, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


def rows_by_id(root):
    rows = read_dataset_rows(root)
    ids = [r["sample_id"] for r in rows]
    assert len(ids) == len(set(ids)), "a sample is in the dataset twice"
    return {r["sample_id"]: r for r in rows}


@pytest.fixture(scope="module")
def local_dataset(tmp_path_factory, rgbd_root):
    out = tmp_path_factory.mktemp("local") / "ds"
    run_forge(discover(rgbd_root), out, tiny_config())
    return out


def test_cli_ray_engine_writes_the_local_engines_dataset_row_for_row(tmp_path, rgbd_root, local_dataset):
    out = tmp_path / "ray"
    args = ["forge", str(rgbd_root), "-o", str(out), "--config", "tiny", "--engine", "ray", "--workers", "2"]
    assert main([*args, "--quiet"]) == 0
    want, got = rows_by_id(local_dataset), rows_by_id(out)
    assert sorted(got) == sorted(want) and len(want) > 0
    for sample_id, row in want.items():
        assert got[sample_id] == row, sample_id  # every column, bytes and floats exactly
    assert sorted(read_card(out)["counts"].items()) == sorted(read_card(local_dataset)["counts"].items())


def worker_running(name: str):
    """A Ray worker process currently executing a task of ``name`` (Ray titles it ``ray::<name>``)."""
    import psutil

    for proc in psutil.process_iter(["cmdline"]):
        cmdline = proc.info.get("cmdline") or []
        if cmdline and cmdline[0].startswith(f"ray::{name}"):
            return proc
    return None


@pytest.fixture(scope="module")
def long_episodes(tmp_path_factory):
    """Two RGB-D episodes of 48 frames and their dataset from the local engine."""
    root = tmp_path_factory.mktemp("long")
    for i, camera in enumerate(("fixed", "handheld")):
        scene = make_scene(num_frames=LONG_FRAMES, camera=camera, seed=i)
        write_rgbd_episode(scene, root / camera, extra_meta={"camera": camera})
    out = tmp_path_factory.mktemp("long_local") / "ds"
    run_forge(discover(root), out, tiny_config())
    return root, out


def test_a_killed_worker_is_retried_with_no_duplicate_or_missing_episode(tmp_path, long_episodes):
    root, local_dataset = long_episodes
    out = tmp_path / "killed"
    result: dict = {}

    def forge():
        result["summary"] = run_forge(discover(root), out, tiny_config(), engine="ray", workers=CPUS)

    thread = threading.Thread(target=forge)
    thread.start()
    killed = None
    deadline = time.monotonic() + KILL_TIMEOUT_S
    while killed is None and thread.is_alive() and time.monotonic() < deadline:
        proc = worker_running("_forge_task_parts")
        if proc is not None:
            proc.kill()  # SIGKILL mid-episode: Ray sees a dead worker and reruns the task
            killed = proc.pid
        time.sleep(KILL_POLL_S)
    thread.join(KILL_TIMEOUT_S)
    assert killed is not None, "no worker was caught running an episode"
    summary = result["summary"]
    assert summary.failed == [] and summary.episodes_written == 2
    card = read_card(out)
    listed = [e for shard in card["shards"] for e in shard["episodes"]]
    assert sorted(listed) == sorted({*listed}) and len(listed) == 2  # each episode in one shard, once
    want, got = rows_by_id(local_dataset), rows_by_id(out)
    assert sorted(got) == sorted(want)
    assert all(got[k] == want[k] for k in want)


def test_many_sources_stream_with_bounded_tasks_in_flight(tmp_path):
    folder = write_released_episode(tmp_path / "episode")
    refs = synthetic_refs(folder, 300)
    config = replace(tiny_config(), trace=TraceSpec(grid_size=4, horizon=8))
    config = replace(config, writer=replace(config.writer, rows_per_shard=64))
    stats = RayRunStats()
    summary = run_forge(refs, tmp_path / "ds", config, engine="ray", workers=CPUS, ray_stats=stats)
    assert stats.submitted == 300 and stats.received == 300
    assert 1 <= stats.max_in_flight <= 2 * CPUS  # never more than tasks_per_worker x workers
    assert summary.episodes_written == 300 and summary.failed == []
    episodes = [r["episode_id"] for r in read_dataset_rows(tmp_path / "ds", ["episode_id"])]
    assert sorted(episodes) == sorted(r.episode_id for r in refs)  # each exactly once
    assert len(read_card(tmp_path / "ds")["shards"]) >= 300 // 64  # flushed as it went, not at the end
