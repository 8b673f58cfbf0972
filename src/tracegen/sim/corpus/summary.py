"""Summary tables of a corpus folder: episode counts by embodiment, camera and task (read from disk)."""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import Any

from tracegen.errors import InputError
from tracegen.io import atomic_write_text, read_json


def corpus_episodes(root: str | Path) -> list[tuple[Path, dict[str, Any]]]:
    """(folder, meta) of every finished episode directly under ``root`` (hidden partial folders skipped)."""
    root = Path(root)
    if not root.is_dir():
        raise InputError(f"{root}: corpus folder not found")
    out = []
    for folder in sorted(root.iterdir()):
        meta_path = folder / "meta.json"
        if folder.is_dir() and not folder.name.startswith(".") and meta_path.is_file():
            meta = read_json(meta_path, "episode metadata")
            if not isinstance(meta, dict):
                raise InputError(f"{meta_path}: episode metadata must be a JSON object")
            out.append((folder, meta))
    return out


def count_table(metas: list[dict[str, Any]]) -> dict[str, Counter]:
    """Counters by embodiment, camera, task, and embodiment x camera."""

    def key(m, k):
        return str(m.get("corpus", {}).get(k, m.get(k, "?")))

    return {
        "embodiment": Counter(key(m, "embodiment") for m in metas),
        "camera": Counter(key(m, "camera") for m in metas),
        "task": Counter(str(m.get("task", "?")) for m in metas),
        "embodiment x camera": Counter(f"{key(m, 'embodiment')} / {key(m, 'camera')}" for m in metas),
    }


def format_summary(metas: list[dict[str, Any]]) -> str:
    """Markdown tables of the counts (and expert success, frames) of ``metas``."""
    lines = [f"# Corpus summary: {len(metas)} episodes", ""]
    frames = sum(int(m.get("num_frames", 0)) for m in metas)
    ok = sum(bool(m.get("success")) for m in metas)
    lines += [f"frames: {frames}; expert success: {ok}/{len(metas)}", ""]
    for title, counter in count_table(metas).items():
        lines += [f"| {title} | episodes | share |", "|---|---:|---:|"]
        for name, n in sorted(counter.items()):
            lines.append(f"| {name} | {n} | {n / max(len(metas), 1):.1%} |")
        lines.append("")
    return "\n".join(lines)


def write_summary(root: str | Path) -> str:
    """Write ``summary.md`` in ``root`` from its episodes; returns the text."""
    text = format_summary([m for _, m in corpus_episodes(root)])
    atomic_write_text(Path(root) / "summary.md", text)
    return text
