"""tracegen.bench.experiments / report: pooled success rows with Wilson intervals, self-contained reports."""

from __future__ import annotations

import pytest

from tracegen.bench.experiments import overall_rows, success_row
from tracegen.bench.report import success_table, write_reports


def _record(flags, subtasks=None):
    return {
        "successes": flags,
        "subtasks": subtasks or [[f] for f in flags],
        "seeds": list(range(len(flags))),
    }


def test_success_rows_pool_training_seeds_and_carry_wilson_and_paper():
    row = success_row("5 demos, pretrained", "block", [_record([True, False]), _record([True, True])], 0.8)
    assert (row["successes"], row["episodes"], row["rate"]) == (3, 4, 0.75)
    lo, hi = row["wilson95"]
    assert 0.2 < lo < 0.75 < hi <= 1.0 and row["paper"] == 0.8


def test_sorting_rows_have_per_step_rates():
    subtasks = [[True, True, False, False], [True, False, False, False]]
    row = success_row("pretrained", "sorting", [_record([False, False], subtasks)])
    assert row["subtask_rates"] == [1.0, 0.5, 0.0, 0.0]


def test_overall_rows_sum_over_tasks_per_condition():
    rows = [success_row("a", "block", [_record([True])]), success_row("a", "ball", [_record([False, False])])]
    (o,) = overall_rows(rows, {"a": 0.7})
    assert (o["successes"], o["episodes"], o["paper"]) == (1, 3, 0.7)
    assert o["rate"] == pytest.approx(1 / 3)


def _experiment(rows, **fields):
    """A success experiment of ``rows`` as ``run_bench`` records it (``fields`` replace entries)."""
    exp = {
        "name": "warmup",
        "title": "t",
        "measures": "success",
        "rows": rows,
        "overall": overall_rows(rows, {}),
    }
    return exp | {"tables": [], "runs": {}, "overlays": [], "notes": []} | fields


def _results(exp, **fields):
    """results.json of one experiment (``fields`` replace entries)."""
    results = {
        "budget": "smoke",
        "experiments": [exp],
        "seconds": 1.0,
        "versions": {"tracegen": "0"},
        "config_digest": "abc",
        "machine": {"cpus": 2, "load_average_start": 1.0, "load_average_end": 1.0},
        "config": {"train_seeds": [0], "rollouts": 2, "eval_seed": 0},
    }
    return results | fields


def test_reports_hold_the_tables_and_an_html_page_that_fetches_nothing(tmp_path):
    rows = [
        success_row("5 demos, pretrained", "block", [_record([True, False])], 0.8),
        success_row("expert", "block", [_record([True, True])]),
    ]
    exp = _experiment(
        rows,
        title="Few-shot warm-up (paper Table 1)",
        tables=[{"title": "Speed", "header": ["what", "rate"], "rows": [["predict", "10/min"]]}],
        notes=["a note"],
    )
    machine = {"cpus": 2, "load_average_start": 1.0, "load_average_end": 1.0, "cpu_model": "AMD EPYC"}
    results = _results(
        exp,
        machine=machine | {"cpu_capability": "AVX2", "bf16_native": False},
        stages=[{"stage": "corpus", "reused": True, "seconds": 100.0}, {"stage": "x", "seconds": 30.0}],
    )
    md, page = write_reports(tmp_path, results)
    text = md.read_text()
    assert "| 5 demos, pretrained | block | 1/2 | 0.50 |" in text and "| 80% |" in text
    assert "plots/warmup_success.png" in text and (tmp_path / "plots" / "warmup_success.png").is_file()
    assert "CPU: AMD EPYC (AVX2); models ran in fp32 (no native bf16" in text
    assert "Stages: 2, 130 s of their own time in all; 1 reused from earlier runs, 30 s run by" in text
    html = page.read_text()
    assert "data:image/png;base64," in html and "http" not in html.replace("<!doctype html>", "")
    assert "<script" not in html and "a note" in html
    header, cells = success_table(rows)
    assert header[-1] == "paper" and cells[1][-1] == ""


def test_success_bars_draw_rows_at_0_and_100_percent(tmp_path):
    """A row of 10/10 (the expert) and one of 0/10 draw without matplotlib refusing their error bars."""
    rows = [
        success_row("scripted expert", "block", [_record([True] * 10)]),
        success_row("no motion", "block", [_record([False] * 10)]),
    ]
    results = _results(_experiment(rows), budget="full")
    md, _ = write_reports(tmp_path, results)
    assert "| scripted expert | block | 10/10 |" in md.read_text()
