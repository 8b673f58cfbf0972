"""Checks of a generated corpus: no held-out layout, task or object appears (see ``families.held_out``)."""

from __future__ import annotations

from pathlib import Path

from tracegen.io import read_json
from tracegen.sim.corpus.summary import corpus_episodes
from tracegen.sim.families.held_out import violations


def check_corpus(root: str | Path) -> list[str]:
    """One line per episode layout under ``root`` that breaks the hold-out rules (empty: the corpus is clean).

    Reads every episode's ``meta.json`` (task) and ``sim/scene.json`` (layout, with its ``objects``
    summary); the human -> robot split (evaluation tasks on purpose) lives elsewhere and is not checked.
    """
    problems = []
    for folder, meta in corpus_episodes(root):
        scene_path = folder / "sim" / "scene.json"
        if not scene_path.is_file():
            problems.append(f"{folder.name}: no sim/scene.json")
            continue
        scene = read_json(scene_path, "scene")
        layout = scene.get("layout", {}) if isinstance(scene, dict) else {}
        problems += [f"{folder.name}: {p}" for p in violations(str(meta.get("task", "")), layout)]
    return problems
