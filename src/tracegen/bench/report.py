"""The benchmark's outputs: ``results.json`` (every number), ``report.md`` and a self-contained
``report.html`` (inline CSS, plots and overlays as base64 PNG data URLs, no scripts, nothing fetched).

Plots: per experiment, success bars per (task, condition) with Wilson 95 % error bars and the paper's
rate as a black tick; learning curves (training loss per step) of the experiment's training runs.
"""

from __future__ import annotations

import base64
import html
import io
from pathlib import Path
from typing import Any

import numpy as np

from tracegen.io import atomic_write_bytes, atomic_write_text

PLOT_DPI = 100
BAR_FIGSIZE = (9.0, 3.2)
CURVE_FIGSIZE = (6.0, 3.0)
CSS = (
    "body{font-family:sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#222}"
    "table{border-collapse:collapse;margin:0.6em 0}"
    "td,th{border:1px solid #ccc;padding:3px 8px;font-size:13px}th{background:#f2f2f2}"
    "img{max-width:100%}h2{border-bottom:1px solid #ddd}.note{color:#555;font-size:13px}"
)


def _pct(value: float | None) -> str:
    return "" if value is None else f"{100 * value:g}%"


def success_table(rows: list[dict[str, Any]]) -> tuple[list[str], list[list[str]]]:
    """Header and cells of a success table (per-subtask rates where a task has several steps)."""
    header = ["condition", "task", "success", "rate", "Wilson 95 %", "paper"]
    cells = []
    for r in rows:
        if "successes" not in r:
            continue
        lo, hi = r["wilson95"]
        paper = _pct(r.get("paper"))
        if r.get("paper_subtasks"):
            paper = " / ".join(f"{x:.1f}" for x in r["paper_subtasks"])
        rate = f"{r['rate']:.2f}"
        if r.get("subtask_rates"):
            rate += " (steps " + " / ".join(f"{x:.2f}" for x in r["subtask_rates"]) + ")"
        cells.append(
            [
                r["condition"],
                r.get("task", "all"),
                f"{r['successes']}/{r['episodes']}",
                rate,
                f"[{lo:.2f}, {hi:.2f}]",
                paper,
            ]
        )
    return header, cells


def _png(fig: Any) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=PLOT_DPI)
    return buf.getvalue()


def success_bars_png(rows: list[dict[str, Any]], title: str) -> bytes | None:
    """Grouped bars: tasks on x, one bar per condition, Wilson 95 % error bars, paper rate as a tick."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    rows = [r for r in rows if "successes" in r and r["episodes"]]
    if not rows:
        return None
    tasks = list(dict.fromkeys(r["task"] for r in rows))
    conditions = list(dict.fromkeys(r["condition"] for r in rows))
    fig = Figure(figsize=BAR_FIGSIZE)
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    width = 0.8 / len(conditions)
    by = {(r["task"], r["condition"]): r for r in rows}
    for j, cond in enumerate(conditions):
        xs, ys, err, paper_x, paper_y = [], [], [[], []], [], []
        for i, task in enumerate(tasks):
            r = by.get((task, cond))
            if r is None:
                continue
            x = i - 0.4 + width * (j + 0.5)
            xs.append(x)
            ys.append(r["rate"])
            # the interval's bounds can miss the rate by a rounding error (0/10: 1e-17 above 0)
            err[0].append(max(0.0, r["rate"] - r["wilson95"][0]))
            err[1].append(max(0.0, r["wilson95"][1] - r["rate"]))
            if r.get("paper") is not None:
                paper_x.append(x)
                paper_y.append(r["paper"])
        ax.bar(xs, ys, width * 0.9, yerr=np.array(err), capsize=2, label=cond)
        if paper_x:
            ax.scatter(paper_x, paper_y, marker="_", s=200, color="black", zorder=3)
    ax.set_xticks(range(len(tasks)), tasks)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("success rate")
    ax.set_title(f"{title} (bars: ours, Wilson 95 %; black ticks: paper)", fontsize=9)
    ax.legend(fontsize=7, ncol=min(4, len(conditions)), loc="upper right")
    fig.tight_layout()
    return _png(fig)


def learning_curves_png(runs: dict[str, str]) -> bytes | None:
    """Training loss per step of each run (log scale), one line per run."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from tracegen.errors import InputError
    from tracegen.viz.training import read_log

    curves = {}
    for label, run in runs.items():
        try:
            train, _ = read_log(run)
        except InputError:
            continue
        points = [(r["step"], r["loss"]) for r in train if "loss" in r]
        if points:
            curves[label] = points
    if not curves:
        return None
    fig = Figure(figsize=CURVE_FIGSIZE)
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    for label, points in curves.items():
        ax.plot([p[0] for p in points], [p[1] for p in points], "o-" if len(points) < 4 else "-", label=label)
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("training loss")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return _png(fig)


def _md_table(header: list[str], rows: list[list[Any]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return lines


def _html_table(header: list[str], rows: list[list[Any]]) -> str:
    head = "".join(f"<th>{html.escape(str(h))}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in row) + "</tr>" for row in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def _data_url(png: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


def _stages_line(stages: list[dict[str, Any]]) -> str:
    """The compute the results rest on: a resumed run reuses stages, so its own wall time says little."""
    total = sum(float(st.get("seconds") or 0.0) for st in stages)
    fresh = sum(float(st.get("seconds") or 0.0) for st in stages if not st.get("reused"))
    reused = sum(1 for st in stages if st.get("reused"))
    return (
        f"Stages: {len(stages)}, {total:.0f} s of their own time in all; {reused} reused from earlier runs, "
        f"{fresh:.0f} s run by this command."
    )


def _cpu_line(machine: dict[str, Any]) -> str:
    """What the CPU was and which precision that meant (older results lack the fields)."""
    if "bf16_native" not in machine:
        return "CPU: not recorded."
    precision = "bf16 autocast" if machine["bf16_native"] else "fp32 (no native bf16 on this CPU)"
    name, level = machine.get("cpu_model") or "unknown", machine.get("cpu_capability", "?")
    return f"CPU: {name} ({level}); models ran in {precision}."


def write_reports(out: Path, results: dict[str, Any]) -> tuple[Path, Path]:
    """``report.md`` (plots as PNG files under ``plots/``) and ``report.html`` (everything inline)."""
    plots = out / "plots"
    plots.mkdir(exist_ok=True)
    md = [
        "# tracegen bench",
        "",
        f"Budget `{results['budget']}`, experiments {', '.join(e['name'] for e in results['experiments'])}; "
        f"{results['seconds']:.0f} s wall; tracegen {results['versions']['tracegen']}; config digest "
        f"`{results['config_digest']}`; {results['machine']['cpus']} CPU(s), load average "
        f"{results['machine']['load_average_start']:.1f} at the start and "
        f"{results['machine']['load_average_end']:.1f} at the end.",
        "",
        _stages_line(results.get("stages", [])),
        "",
        _cpu_line(results["machine"]),
        "",
        f"Training seeds: {len(results['config']['train_seeds'])} ({results['config']['train_seeds']}); "
        f"rollouts per task and condition (and seed): {results['config']['rollouts']}; evaluation seeds "
        f"{results['config']['eval_seed']}.. (unseen layouts, kept away from every warm-up demonstration).",
        "",
    ]
    parts = [
        f"<h1>tracegen bench</h1><p>{html.escape(md[2])}</p><p>{html.escape(md[4])}</p>",
    ]
    for exp in results["experiments"]:
        name = exp["name"]
        md += [f"## {exp['title']}", "", exp["measures"], ""]
        parts.append(f"<h2>{html.escape(exp['title'])}</h2><p>{html.escape(exp['measures'])}</p>")
        header, cells = success_table(exp["rows"])
        if cells:
            md += [*_md_table(header, cells), ""]
            parts.append(_html_table(header, cells))
        if exp["overall"] and len({r["task"] for r in exp["rows"]}) > 1:
            oh, oc = success_table([{**o, "task": "all"} for o in exp["overall"]])
            md += ["Overall (all tasks):", "", *_md_table(oh, oc), ""]
            parts.append("<p>Overall (all tasks):</p>" + _html_table(oh, oc))
        for table in exp["tables"]:
            md += [f"{table['title']}:", "", *_md_table(table["header"], table["rows"]), ""]
            parts.append(
                f"<p>{html.escape(table['title'])}:</p>" + _html_table(table["header"], table["rows"])
            )
        bars = success_bars_png(exp["rows"], exp["title"])
        if bars:
            atomic_write_bytes(plots / f"{name}_success.png", bars)
            md += [f"![success]({'plots'}/{name}_success.png)", ""]
            parts.append(f'<img alt="success" src="{_data_url(bars)}">')
        curves = learning_curves_png(exp["runs"])
        if curves:
            atomic_write_bytes(plots / f"{name}_curves.png", curves)
            md += ["Learning curves (training loss):", "", f"![learning curves](plots/{name}_curves.png)", ""]
            parts.append(
                f'<p>Learning curves (training loss):</p><img alt="curves" src="{_data_url(curves)}">'
            )
        if exp["overlays"]:
            md += ["Predicted (left) and ground-truth (right) traces on unseen layouts:", ""]
            parts.append("<p>Predicted (left) and ground-truth (right) traces on unseen layouts:</p>")
            for i, path in enumerate(exp["overlays"]):
                data = Path(path).read_bytes()
                atomic_write_bytes(plots / f"{name}_overlay_{i}.png", data)
                md += [f"![overlay](plots/{name}_overlay_{i}.png)", ""]
                parts.append(f'<img alt="overlay" src="{_data_url(data)}" style="max-width:48%">')
        for note in exp["notes"]:
            md += [f"*{note}*", ""]
            parts.append(f'<p class="note">{html.escape(note)}</p>')
    md_path, html_path = out / "report.md", out / "report.html"
    atomic_write_text(md_path, "\n".join(md) + "\n")
    page = (
        f"<!doctype html><html><head><meta charset='utf-8'><title>tracegen bench</title><style>{CSS}</style>"
    )
    atomic_write_text(html_path, page + "</head><body>" + "".join(parts) + "</body></html>\n")
    return md_path, html_path


__all__ = ["learning_curves_png", "success_bars_png", "success_table", "write_reports"]
