"""Episode folders: the data-format §2 layout round-trips, ground truth reloads, generation resumes."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest

from tracegen.cli import main
from tracegen.errors import InputError
from tracegen.sim.episode import read_episode, write_episode
from tracegen.sim.eval import wilson_interval
from tracegen.sim.generate import generate
from tracegen.sim.ground_truth import SimGroundTruth, episode_ground_truth


def test_episode_files_round_trip(recorded_block, tmp_path):
    env, result = recorded_block
    out = write_episode(env, tmp_path / "ep", result)
    ep = read_episode(out)
    rec = env.recording
    assert ep.meta["format"] == "tracegen.rgbd" and ep.meta["version"] == 1
    assert ep.meta["num_frames"] == rec.num_frames == len(ep.rgb)
    assert ep.meta["instructions"] == list(env.instructions) and ep.meta["success"] is True
    assert ep.meta["task"] == "block" and ep.meta["camera"] == "fixed" and ep.meta["embodiment"] == "fr3"
    events = ep.meta["events"]
    assert all(0 <= e["start"] < e["end"] <= rec.num_frames for e in events)
    assert events[0]["start"] == 0 and [e["label"] for e in events[:2]] == ["move", "lower"]
    assert all(a["end"] == b["start"] for a, b in itertools.pairwise(events)), "events tile the video"
    np.testing.assert_array_equal(ep.rgb, np.stack([f.rgb for f in rec.frames]))
    depth = np.stack([f.depth for f in rec.frames])
    assert np.abs(ep.depth - depth).max() <= ep.meta["depth_unit_m"] / 2 + 1e-6
    np.testing.assert_allclose(ep.K, np.stack(rec.K))
    np.testing.assert_allclose(ep.T_world_cam, np.stack(rec.T_world_cam))
    assert (out / "sim" / "model.xml").is_file() and not (tmp_path / ".ep.partial").exists()
    scene = json.loads((out / "sim" / "scene.json").read_text())
    assert scene["robot"]["tcp_site"] == "fr3/tcp"


def test_saved_ground_truth_equals_the_in_memory_one(recorded_block, tmp_path):
    env, result = recorded_block
    out = write_episode(env, tmp_path / "ep", result)
    for q in (0, 7):
        saved = episode_ground_truth(out, q, grid_size=10, horizon=16)
        live = SimGroundTruth.from_env(env).trace(q, grid_size=10, horizon=16)
        # The saved depth is quantised to 0.1 mm, so positions agree to that level.
        np.testing.assert_allclose(saved.uvz, live.uvz, atol=2e-4)
        assert np.mean(saved.visible != live.visible) < 0.005


def test_ground_truth_depth_encoding_round_trips():
    from tracegen.sim.state import SIM_DEPTH_UNIT_M, encode_sim_depth, load_sim_depth

    rng = np.random.default_rng(0)
    depth = rng.uniform(0.0, 6.0, (5, 8, 8)).astype(np.float32)
    depth[2] = 0.0
    state = {"depth_delta": encode_sim_depth(depth), "sim_depth_unit_m": np.array(SIM_DEPTH_UNIT_M)}
    assert np.abs(load_sim_depth(state) - depth).max() <= SIM_DEPTH_UNIT_M / 2 + 1e-6


def test_generated_episode_reads_as_an_ordinary_rgbd_source(recorded_block, tmp_path):
    import tracegen.forge.sources.rgbd as rgbd
    from tracegen.forge.episode import EpisodeRef

    env, result = recorded_block
    folder = write_episode(env, tmp_path / "ep", result)
    episode = rgbd.open_rgbd(EpisodeRef("rgbd", str(folder), "simtest", "ep"))
    assert episode.num_frames == env.recording.num_frames and episode.has_depth
    frames = list(episode.reader())
    np.testing.assert_array_equal(frames[3].rgb, env.recording.frames[3].rgb)
    np.testing.assert_allclose(frames[3].K, env.recording.K[3])
    np.testing.assert_allclose(frames[3].T_world_cam, env.recording.T_world_cam[3])
    assert np.abs(frames[3].depth - env.recording.frames[3].depth).max() < 1e-3


def test_writer_refuses_to_overwrite_and_reader_rejects_other_folders(recorded_block, tmp_path):
    env, result = recorded_block
    write_episode(env, tmp_path / "ep", result)
    with pytest.raises(InputError, match="already exists"):
        write_episode(env, tmp_path / "ep", result)
    with pytest.raises(InputError, match=r"meta\.json"):
        read_episode(tmp_path)
    with pytest.raises(InputError, match="not a simulated episode"):
        SimGroundTruth.load(tmp_path)


def test_generate_resumes_without_duplicates(tiny_config, tmp_path):
    first = generate("block", 1, 5, tmp_path, tiny_config, progress=False)
    assert (first.written, first.skipped, first.failed_expert) == (1, 0, 0)
    second = generate("block", 2, 5, tmp_path, tiny_config, progress=False)
    assert (second.written, second.skipped) == (1, 1)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["block_000005", "block_000006"]


def test_cli_eval_prints_a_success_table(capsys):
    code = main(["sim", "eval", "--task", "block", "--episodes", "2", "--no-render", "--config", "tiny"])
    out = capsys.readouterr().out
    assert code == 0 and "block" in out and "2/2" in out and "wilson95" in out


def test_cli_rejects_unknown_tasks(capsys):
    assert main(["sim", "eval", "--task", "juggling", "--no-render"]) == 1
    assert "unknown task" in capsys.readouterr().err


def test_wilson_interval_known_values():
    lo, hi = wilson_interval(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.2775, abs=1e-4)
    lo, hi = wilson_interval(10, 10)
    assert lo == pytest.approx(0.7225, abs=1e-4) and hi == pytest.approx(1.0)
    lo, hi = wilson_interval(48, 50)
    assert lo == pytest.approx(0.8654, abs=1e-3) and hi == pytest.approx(0.9890, abs=1e-3)
    for n in range(1, 41):  # every interval holds its rate exactly (error bars are never negative)
        for k in (0, n):
            lo, hi = wilson_interval(k, n)
            assert lo <= k / n <= hi


def test_cli_show_draws_a_saved_episode(recorded_block, tmp_path, capsys):
    import cv2

    env, result = recorded_block
    folder = write_episode(env, tmp_path / "ep", result)
    png = tmp_path / "sheet.png"
    assert main(["sim", "show", "--episode", str(folder), "--out", str(png), "--frames", "3"]) == 0
    sheet = cv2.imread(str(png))
    assert sheet.shape == (64, 4 * 64, 3)
    assert "moving points" in capsys.readouterr().out


def test_cli_eval_accepts_a_policy_factory(capsys):
    code = main(
        [
            "sim",
            "eval",
            "--task",
            "ball",
            "--episodes",
            "1",
            "--no-render",
            "--config",
            "tiny",
            "--policy",
            "tracegen.sim.policy:NoMotionPolicy",
        ]
    )
    assert code == 0 and "0/1" in capsys.readouterr().out


def test_success_results_serialise_to_json():
    from tracegen.sim.tasks.base import SuccessResult

    result = SuccessResult(np.bool_(True), (np.bool_(False),), {"err": np.float64(0.1), "pos": np.zeros(2)})
    assert json.loads(json.dumps([result.success, result.subtasks, result.detail])) == [
        True,
        [False],
        {"err": 0.1, "pos": [0.0, 0.0]},
    ]


def test_parallel_eval_matches_serial_eval(tiny_config):
    from tracegen.sim.eval import evaluate

    serial = evaluate("ball", "expert", 2, 7, tiny_config, render=False, progress=False)
    parallel = evaluate("ball", "expert", 2, 7, tiny_config, render=False, progress=False, workers=2)
    assert serial.successes == parallel.successes == [True, True] and serial.frames == parallel.frames


def test_cli_eval_saves_rollouts_as_episodes(tmp_path, capsys):
    code = main(
        [
            "sim",
            "eval",
            "--task",
            "block",
            "--episodes",
            "1",
            "--policy",
            "no_motion",
            "--config",
            "tiny",
            "--save",
            str(tmp_path),
        ]
    )
    assert code == 0 and "0/1" in capsys.readouterr().out
    folder = tmp_path / "block_no_motion_000000"
    ep = read_episode(folder)
    assert ep.meta["policy"] == "no_motion" and ep.meta["success"] is False
    assert episode_ground_truth(folder, 0, grid_size=4, horizon=4).uvz.shape == (16, 5, 3)


def test_robot_state_is_written_read_and_forged_into_the_end_effector_track(recorded_block, tmp_path):
    """robot.npz holds the TCP per frame (the live TCP at the end of the rollout); the RGB-D reader hands it
    to the forger, which stores its projection into the query camera beside each window's trace."""
    import tracegen.forge.sources.rgbd as rgbd
    from tracegen.forge.config import tiny_config
    from tracegen.forge.episode import EpisodeRef
    from tracegen.forge.forger import EpisodeForger

    env, result = recorded_block
    folder = write_episode(env, tmp_path / "ep", result)
    tcp = np.load(folder / "robot.npz")["tcp_world"]
    assert tcp.shape == (env.recording.num_frames, 3)
    np.testing.assert_allclose(tcp[-1], env.tcp_pose()[:3, 3], atol=1e-6)
    ref = EpisodeRef("rgbd", str(folder), "simtest", "ep")
    frames = list(rgbd.open_rgbd(ref).reader())
    np.testing.assert_allclose(frames[5].ee_world, tcp[5])

    forged = EpisodeForger(tiny_config()).forge(ref)
    assert forged.rows, forged.rejected
    for row in forged.rows[:3]:
        meta = json.loads(row["meta_json"])
        ee = np.asarray(meta["extra"]["ee_uvz"])
        assert ee.shape == (row["num_steps"], 3)
        q = row["query_frame"]
        # By hand: the TCP of the query frame through that frame's pose and the row's intrinsics.
        cam = np.linalg.inv(env.recording.T_world_cam[q]) @ np.append(tcp[q], 1.0)
        uv = np.asarray(row["K"]).reshape(3, 3) @ (cam[:3] / cam[2])
        np.testing.assert_allclose(ee[0], [uv[0] / row["width"], uv[1] / row["height"], cam[2]], atol=1e-4)


def test_a_malformed_robot_state_is_one_clear_error(recorded_block, tmp_path):
    import tracegen.forge.sources.rgbd as rgbd
    from tracegen.forge.episode import EpisodeRef

    env, result = recorded_block
    folder = write_episode(env, tmp_path / "ep", result)
    np.savez(folder / "robot.npz", tcp_world=np.zeros((3, 3)))  # three frames for a longer episode
    with pytest.raises(InputError, match=r"robot.npz: tcp_world must be finite \(T, 3\)"):
        rgbd.open_rgbd(EpisodeRef("rgbd", str(folder), "simtest", "ep"))


def test_a_subtasks_span_carries_its_instructions_into_meta_json():
    """Events ``subtask:NAME`` (recorded per subtask of a multi-step task) say that subtask's instructions,
    which TraceForge gives the windows inside; other events stay plain."""
    from types import SimpleNamespace

    from tracegen.sim.episode import _event_json

    def said(layout, k, instructions):
        return [f"{instructions[0]}: step {k} of {layout}"]

    task = SimpleNamespace(subtask_names=("red", "blue"), subtask_instructions=said)
    env = SimpleNamespace(task=task, layout="L", instructions=["sort"])
    assert _event_json(env, "subtask:blue", 10, 20) == {
        "label": "subtask:blue",
        "start": 10,
        "end": 20,
        "instructions": ["sort: step 1 of L"],
    }
    assert _event_json(env, "approach", 0, 5) == {"label": "approach", "start": 0, "end": 5}
    assert "instructions" not in _event_json(env, "subtask:green", 0, 5)  # not one of the task's subtasks
