"""tracegen demo (smoke preset): the whole loop runs end to end and reports honest numbers."""

import json

import pytest

pytest.importorskip("mujoco")
pytest.importorskip("mink")


def test_demo_smoke_runs_the_whole_loop_and_writes_the_report(tmp_path):
    from tracegen.demo import demo_config, run_demo

    lines = []
    result = run_demo(tmp_path, demo_config("smoke"), log=lines.append)
    policies = {(r["task"], r["policy"]) for r in result.rows}
    expected = ("tracegen", "expert", "gt_trace", "no_motion", "mean_trace", "nearest")
    assert policies == {("block", p) for p in expected}
    rates = {r["policy"]: r["rate"] for r in result.rows}
    assert rates["expert"] == 1.0 and rates["gt_trace"] == 1.0  # the references discriminate ...
    assert rates["no_motion"] == 0.0  # ... so the model's row means something
    assert set(result.timings_s) == {"simulate", "forge", "train", "evaluate"}
    report = (tmp_path / "report.md").read_text()
    assert "| block | tracegen |" in report and "Verdict" in report
    assert "| block | nearest |" in report and "| block | mean_trace |" in report
    assert (tmp_path / "training_curves.png").stat().st_size > 1000 and "training_curves.png" in report
    assert "nearest_ade_px_moving" in result.training["validation"]  # validation ran beside the baselines
    assert list((tmp_path / "overlays").glob("*_pred.png")) and list((tmp_path / "overlays").glob("*_gt.png"))
    saved = json.loads((tmp_path / "results.json").read_text())
    assert saved["rows"] == result.rows
    if rates["tracegen"] < 0.5:  # a 2-step model: the verdict must say it fails
        assert "FAILS MOST TASKS" in result.verdict
    assert any("success" in line or "tracegen" in line for line in lines)


def test_verdict_says_which_tasks_beat_the_baselines():
    from tracegen.demo import _verdict

    def row(task, policy, rate):
        return {"task": task, "policy": policy, "rate": rate}

    rows = [row("ball", "tracegen", 0.7), row("ball", "nearest", 0.2), row("ball", "mean_trace", 0.4)]
    rows += [row("block", "tracegen", 0.2), row("block", "nearest", 0.3), row("block", "mean_trace", 0.1)]
    text = _verdict(rows, 100)
    assert "beats the best of the mean_trace, nearest baselines on 1 of 2 task(s) (ball)" in text
    assert "It fails most episodes of: block." in text
    allfail = [r if r["policy"] != "tracegen" else {**r, "rate": 0.0} for r in rows]
    assert "FAILS MOST TASKS: with 100 simulated episodes per task" in _verdict(allfail, 100)
