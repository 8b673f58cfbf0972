"""A self-contained HTML report of a forged dataset: counts, rejections, instructions, trace overlays.

One file (inline CSS, overlays as base64 PNG data URLs, no scripts, nothing fetched), written by
``tracegen forge --report`` to ``OUTPUT/report.html``. Counts and rejection reasons come from the
dataset card (all runs so far); instruction sources from the run's summary when given (they are not
stored per row); everything else from the rows themselves. Only the overlaid samples' images are decoded.
"""

from __future__ import annotations

import base64
import html
import io
import json
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tracegen.io import atomic_write_text

LIGHT_COLUMNS = (
    "sample_id",
    "episode_id",
    "source",
    "embodiment",
    "num_points",
    "num_steps",
    "uvz",
    "valid",
    "has_depth",
    "instructions",
)
"""Columns read for the statistics (no images)."""


@dataclass(frozen=True)
class ReportConfig:
    """overlays: samples drawn (most motion first), at most ``per_episode`` per episode.
    top_instructions: rows of the most frequent instructions.  thumb_px: overlay width on the page."""

    overlays: int = 24
    per_episode: int = 2
    top_instructions: int = 12
    thumb_px: int = 320


CSS = """
body{font-family:system-ui,sans-serif;margin:2em;color:#222;background:#fafafa}
h1{font-size:1.5em}h2{font-size:1.15em;margin-top:1.6em;border-bottom:1px solid #ddd}
table{border-collapse:collapse;margin:.5em 0}td,th{border:1px solid #ccc;padding:.25em .6em;text-align:left}
th{background:#eee}.num{text-align:right}.bar{background:#4a90d9;height:.8em;display:inline-block}
.grid{display:flex;flex-wrap:wrap;gap:10px}
.grid figure{margin:0;background:#fff;border:1px solid #ddd;padding:4px}
figcaption{font-size:.75em;max-width:%dpx;word-wrap:break-word}.muted{color:#777}
"""


def _motion(row: dict[str, Any]) -> float:
    """Largest 2D path length (image fractions) of any point: how much the sample shows."""
    uvz = np.asarray(row["uvz"], np.float32).reshape(int(row["num_points"]), int(row["num_steps"]), 3)
    return float(np.abs(np.diff(uvz[..., :2], axis=1)).sum(axis=(1, 2)).max())


def _table(header: list[str], rows: list[list[Any]]) -> str:
    head = "".join(f"<th>{html.escape(str(h))}</th>" for h in header)
    body = "".join(
        "<tr>"
        + "".join(
            f'<td class="num">{v}</td>' if isinstance(v, (int, float)) else f"<td>{html.escape(str(v))}</td>"
            for v in row
        )
        + "</tr>"
        for row in rows
    )
    return f"<table><tr>{head}</tr>{body}</table>"


def _bars(counter: Counter, label: str) -> str:
    total = max(sum(counter.values()), 1)
    rows = []
    for key in sorted(counter):
        share = counter[key] / total
        bar = f'<span class="bar" style="width:{share * 200:.0f}px"></span>'
        rows.append(
            f"<tr><td>{html.escape(str(key))}</td><td class='num'>{counter[key]}</td><td>{bar}</td></tr>"
        )
    return f"<table><tr><th>{html.escape(label)}</th><th>samples</th><th></th></tr>{''.join(rows)}</table>"


def _png_data_url(rgb: np.ndarray) -> str:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, format="PNG", optimize=True)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def _overlays(root: Path, picks: list[str], config: ReportConfig) -> str:
    from tracegen.forge.writer import iter_rows, row_to_sample
    from tracegen.viz.overlay import render_overlay

    wanted = set(picks)
    figures: dict[str, str] = {}
    for row in iter_rows(root):
        if row["sample_id"] not in wanted:
            continue
        sample = row_to_sample(row)
        image = render_overlay(sample.rgb, sample.trace)
        kind = "3D" if sample.trace.has_depth else "2D"
        caption = (
            f"{sample.sample_id} · {kind} · {sample.trace.num_valid} steps<br>"
            f"{html.escape(sample.instructions[0] if sample.instructions else '')}"
        )
        figures[sample.sample_id] = (
            f'<figure><img src="{_png_data_url(image)}" width="{config.thumb_px}" '
            f'alt="{html.escape(sample.sample_id)}"><figcaption>{caption}</figcaption></figure>'
        )
    return '<div class="grid">' + "".join(figures[p] for p in picks if p in figures) + "</div>"


def build_report(root: str | Path, summary: Any = None, config: ReportConfig | None = None) -> str:
    """The report page of the forged dataset at ``root`` as one HTML string.

    summary: the :class:`tracegen.forge.pipeline.ForgeSummary` of the run that just finished, if any.
    """
    from tracegen.dataset_format import read_card
    from tracegen.forge.writer import iter_rows

    config = config or ReportConfig()
    root = Path(root)
    card = read_card(root)
    counts = card.get("counts", {})
    by_source: Counter = Counter()
    with_depth: Counter = Counter()
    valid_steps: Counter = Counter()
    n_instructions: Counter = Counter()
    instructions: Counter = Counter()
    best: dict[str, list[tuple[float, str]]] = {}
    for row in iter_rows(root, LIGHT_COLUMNS):
        key = (row["source"], row["embodiment"])
        by_source[key] += 1
        with_depth[key] += bool(row["has_depth"])
        valid_steps[sum(bool(v) for v in row["valid"])] += 1
        n_instructions[len(row["instructions"])] += 1
        instructions.update(row["instructions"][:1])
        bucket = best.setdefault(row["episode_id"], [])
        bucket.append((_motion(row), row["sample_id"]))
        bucket.sort(key=lambda item: -item[0])
        del bucket[config.per_episode :]
    picks = [s for _, s in sorted((i for b in best.values() for i in b), key=lambda i: -i[0])][
        : config.overlays
    ]

    parts = [
        "<!DOCTYPE html><html><head><meta charset='utf-8'>",
        f"<title>forged dataset {html.escape(root.name)}</title>",
        f"<style>{CSS % config.thumb_px}</style></head><body>",
        f"<h1>Forged dataset <code>{html.escape(str(root))}</code></h1>",
        f"<p class='muted'>{html.escape(str(card.get('created_by', '')))} · schema "
        f"{card.get('schema_version')} · trace spec "
        f"{html.escape(json.dumps(card.get('trace_spec', {})))}</p>",
        "<h2>Counts</h2>",
        _table(
            ["episodes", "samples", "with depth", "episodes without samples", "failed episodes"],
            [
                [
                    int(counts.get("episodes", 0)),
                    int(counts.get("samples", 0)),
                    int(counts.get("samples_with_depth", 0)),
                    len(card.get("episodes_without_samples", [])),
                    len(card.get("failed", [])),
                ]
            ],
        ),
        _table(
            ["source", "embodiment", "samples", "with depth"],
            [[s, e, n, with_depth[(s, e)]] for (s, e), n in sorted(by_source.items())],
        ),
        "<h2>Rejected windows</h2>",
    ]
    skipped = counts.get("skipped", {})
    parts.append(
        _table(["reason", "windows"], [[k, int(v)] for k, v in sorted(skipped.items())])
        if skipped
        else "<p>None.</p>"
    )
    if card.get("failed"):
        parts += [
            "<h2>Failed episodes</h2>",
            _table(["episode", "error"], [[f["episode"], f["error"]] for f in card["failed"]]),
        ]
    parts.append("<h2>Instructions</h2>")
    backend = card.get("forge_config", {}).get("instructions", {}).get("backend", "")
    parts.append(f"<p>Backend: <code>{html.escape(str(backend) or 'unknown')}</code>.</p>")
    if summary is not None and getattr(summary, "instruction_sources", None):
        parts.append(
            "<p>Where this run's instructions came from (per chunk: chunks get the instructions):</p>"
        )
        parts.append(
            _table(
                ["source", "chunks"], [[k, int(v)] for k, v in sorted(summary.instruction_sources.items())]
            )
        )
    else:
        parts.append(
            "<p class='muted'>Per-run instruction sources are printed by <code>tracegen forge</code>; "
            "they are not stored in the dataset.</p>"
        )
    parts.append(_bars(n_instructions, "instructions per sample"))
    parts.append(
        _table(
            ["first instruction", "samples"],
            [[k, v] for k, v in instructions.most_common(config.top_instructions)],
        )
    )
    parts += ["<h2>Valid steps per trace</h2>", _bars(valid_steps, "valid steps")]
    parts += [
        f"<h2>Overlays ({len(picks)} samples with the most motion, "
        f"up to {config.per_episode} per episode)</h2>",
        "<p class='muted'>Tracks coloured by time (start → end); moving points thick, static ones faint.</p>",
        _overlays(root, picks, config) if picks else "<p>No samples.</p>",
        "</body></html>",
    ]
    return "\n".join(parts)


def write_report(
    root: str | Path, path: str | Path, summary: Any = None, config: ReportConfig | None = None
) -> Path:
    """Write :func:`build_report` to ``path`` atomically. Returns the path."""
    path = Path(path)
    atomic_write_text(path, build_report(root, summary, config))
    return path
