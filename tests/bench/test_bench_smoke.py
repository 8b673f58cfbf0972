"""``tracegen bench paper --config smoke`` end to end (the CI's run): every experiment, honest reference
rows from the same seeds, the paper's figures beside ours, reports, and a resume that redoes only what a
changed setting touches."""

from __future__ import annotations

import json

import pytest

pytest.importorskip("mujoco")
pytest.importorskip("mink")


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    import torch

    from tracegen import cli

    # one thread: the suite runs two test processes on two cores, and spinning OpenMP threads (torch is
    # imported before OMP_WAIT_POLICY can apply) made this test 4x slower under load
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    out = tmp_path_factory.mktemp("bench") / "out"
    try:
        assert cli.main(["bench", "paper", "--config", "smoke", "--out", str(out)]) == 0
        yield out, json.loads((out / "results.json").read_text())
    finally:
        torch.set_num_threads(threads)


def test_paper_runs_every_experiment_with_references_that_discriminate(smoke):
    _out, results = smoke
    names = [e["name"] for e in results["experiments"]]
    assert names == ["warmup", "human", "ablation", "sorting", "forge", "speed"]
    by = {e["name"]: e for e in results["experiments"]}
    for name in ("warmup", "human", "ablation", "sorting"):
        rates = {r["condition"]: r["rate"] for r in by[name]["rows"]}
        # the references run on the same seeds as the model rows, so a model row means something
        assert rates["expert"] == 1.0 and rates["gt_trace"] == 1.0 and rates["no_motion"] == 0.0, name
        seeds = {tuple(r["seeds"]) for r in by[name]["rows"]}
        assert len(seeds) == 1, f"{name}: rows from different seeds"
    conditions = {r["condition"] for r in by["warmup"]["rows"]}
    assert {
        "1 demos, pretrained",
        "1 demos, scratch",
        "2 demos, pretrained",
        "2 demos, scratch",
    } <= conditions
    assert {r["condition"] for r in by["ablation"]["rows"]} >= {"none", "hand", "robots", "full"}
    paper = {r["condition"]: r["paper"] for r in by["ablation"]["rows"]}
    assert paper["full"] == 0.8 and paper["none"] == 0.0  # the paper's block figures beside ours
    sorting = next(r for r in by["sorting"]["rows"] if r["condition"] == "pretrained")
    assert len(sorting["subtask_rates"]) == 4 and sorting["paper_subtasks"] == [0.8] * 4
    forge = {r["condition"]: r for r in by["forge"]["rows"]}
    assert set(forge) == {"fixed", "handheld"} and all(len(r["mean_cm"]) == 3 for r in forge.values())
    assert by["speed"]["rows"][0]["seconds_per_prediction"] > 0
    assert results["versions"]["tracegen"] and results["config"]["train_seeds"] == [0]


def test_reports_show_tables_bars_curves_and_overlays(smoke):
    out, _ = smoke
    md = (out / "report.md").read_text()
    for title in ("paper Table 1", "paper §5.3", "paper Table 2", "paper Table 3", "paper appendix", "Speed"):
        assert title in md
    assert "| full | block | 0/1 |" in md or "| full | block | 1/1 |" in md
    assert "paper (9 real episodes)" in md and "Wilson 95 %" in md
    for plot in ("warmup_success.png", "warmup_curves.png", "warmup_overlay_0.png", "sorting_success.png"):
        assert (out / "plots" / plot).stat().st_size > 1000 and plot in md
    html = (out / "report.html").read_text()
    assert html.count("data:image/png;base64,") >= 8 and 'src="plots' not in html


def test_resume_with_one_changed_setting_redoes_only_the_stages_it_touches(smoke, capsys):
    from tracegen import cli

    out, _ = smoke
    argv = ["bench", "human", "--config", "smoke", "--out", str(out)]
    assert cli.main(argv) == 1  # an existing run needs --resume or --overwrite
    assert "--resume" in capsys.readouterr().err
    assert cli.main([*argv, "--resume", "--set", "warmup_steps=3"]) == 0
    assert "warmup_steps: 2 -> 3" in capsys.readouterr().err
    stages = json.loads((out / "results.json").read_text())["stages"]
    reused = {s["stage"]: s["reused"] for s in stages}
    assert reused["corpus"] and reused["split"] and reused["forged_human"] and reused["pretrain_hand+robots"]
    assert reused["rollouts_block_expert"] and reused["rollouts_block_no_motion"]
    assert not reused["warmup_pretrained"] and not reused["warmup_scratch"]
    assert not reused["rollouts_block_tracegen"]
