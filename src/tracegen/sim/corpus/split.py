"""The named human -> robot split of the paper's §5 experiment, for the four evaluation tasks.

``OUT/human/``: per task ``human_videos`` successful videos of the hand stand-in doing the evaluation task
(its scripted expert, moved with human-like irregularity; failed takes are redrawn) seen by a
hand-held camera in a *restyled* scene (other backdrop, floor and table colours and a few background
props: the "different background").
``OUT/robot_warmup/``: per task ``robot_demos`` FR3 expert demonstrations with the fixed camera whose
layouts differ from every evaluation layout (seeds ``[0, eval_seed_count)`` of ``tracegen sim eval``)
by at least ``min_layout_distance_m`` (:func:`layout_distance`). ``split.json`` lists both.
"""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from tracegen.errors import InputError
from tracegen.io import atomic_write_text
from tracegen.sim.corpus.config import SplitConfig
from tracegen.sim.tasks.base import SuccessResult, Task

SPLIT_NAME = "human_to_robot"
BACKDROP_COLORS = (
    (0.55, 0.42, 0.3),
    (0.3, 0.38, 0.3),
    (0.85, 0.82, 0.7),
    (0.35, 0.35, 0.45),
    (0.6, 0.3, 0.3),
)
FLOOR_COLORS = ((0.5, 0.38, 0.25), (0.6, 0.6, 0.6), (0.25, 0.2, 0.18), (0.7, 0.65, 0.55))
TABLE_COLORS = ((0.88, 0.88, 0.86), (0.35, 0.25, 0.18), (0.55, 0.55, 0.52), (0.7, 0.55, 0.4))
NUM_PROPS = 4


def _numbers(value: Any) -> list[float]:
    if isinstance(value, dict):
        return [x for k in sorted(value) for x in _numbers(value[k])]
    if isinstance(value, (list, tuple)):
        return [x for v in value for x in _numbers(v)]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return []
    return [float(value)]


def _skeleton(value: Any) -> Any:
    """A layout with its numbers blanked: what two layouts must share to be compared number by number."""
    if isinstance(value, dict):
        return {k: _skeleton(value[k]) for k in sorted(value)}
    if isinstance(value, (list, tuple)):
        return [_skeleton(x) for x in value]
    return None if isinstance(value, (int, float)) and not isinstance(value, bool) else value


def layout_distance(a: dict[str, Any], b: dict[str, Any]) -> float:
    """Largest absolute difference between the numbers of two layouts (inf when their structure differs;
    a layout whose non-numeric choices, e.g. colours, differ counts as different: inf)."""
    if _skeleton(a) != _skeleton(b):
        return float("inf")
    na, nb = np.asarray(_numbers(a)), np.asarray(_numbers(b))
    return float(np.abs(na - nb).max()) if na.size else 0.0


class LayoutIndex:
    """Layouts grouped by structure, their numbers stacked: :meth:`nearest` is :func:`layout_distance` to
    the closest of them, vectorised (a warm-up split compares thousands of candidates with 1000 layouts)."""

    def __init__(self, layouts: list[dict[str, Any]]) -> None:
        groups: dict[str, list[list[float]]] = {}
        for layout in layouts:
            groups.setdefault(self._key(layout), []).append(_numbers(layout))
        self.groups = {key: np.asarray(rows, dtype=float) for key, rows in groups.items()}

    @staticmethod
    def _key(layout: dict[str, Any]) -> str:
        return json.dumps(_skeleton(layout), sort_keys=True, default=str)

    def nearest(self, layout: dict[str, Any]) -> float:
        """Distance (:func:`layout_distance`) from ``layout`` to the closest indexed layout (inf: none
        shares its structure)."""
        rows = self.groups.get(self._key(layout))
        if rows is None:
            return float("inf")
        if rows.shape[1] == 0:
            return 0.0
        return float(np.abs(rows - np.asarray(_numbers(layout), dtype=float)).max(axis=1).min())


def task_layout(task: Task, seed: int) -> dict[str, Any]:
    """The layout ``SimEnv(task, seed)`` draws (the same generator derivation, without building a scene)."""
    from tracegen.sim.env import task_rng

    return task.sample_layout(task_rng(task.name, seed))


def evaluation_layouts(task_name: str, count: int) -> list[dict[str, Any]]:
    """Layouts of evaluation seeds ``0..count-1`` of ``task_name``."""
    from tracegen.sim.tasks import make_task

    task = make_task(task_name)
    return [task_layout(task, s) for s in range(count)]


def warmup_seeds(task_name: str, config: SplitConfig, eval_layouts=None) -> list[int]:
    """``config.robot_demos`` seeds from ``seed_offset`` up with layouts far from every evaluation layout."""
    from tracegen.sim.tasks import make_task

    task = make_task(task_name)
    evals = LayoutIndex(
        eval_layouts if eval_layouts is not None else evaluation_layouts(task_name, config.eval_seed_count)
    )
    seeds, s = [], config.seed_offset
    limit = config.seed_offset + config.max_candidates_per_demo * config.robot_demos
    while len(seeds) < config.robot_demos:
        if s >= limit:
            raise InputError(
                f"split: cannot find {config.robot_demos} {task_name} layouts at least "
                f"{config.min_layout_distance_m} m from every evaluation layout among "
                f"{limit - config.seed_offset} candidates (found {len(seeds)}); lower "
                "min_layout_distance_m or raise max_candidates_per_demo"
            )
        if s >= config.eval_seed_count:
            if evals.nearest(task_layout(task, s)) >= config.min_layout_distance_m:
                seeds.append(s)
        s += 1
    return seeds


class RestyledTask(Task):
    """Wraps a task and restyles the scene around it (backdrop, floor, table colours, background props)."""

    def __init__(self, inner: Task, style_seed: int) -> None:
        self.inner = inner
        self.name = inner.name
        self.starts_grasped = inner.starts_grasped
        self.subtask_names = inner.subtask_names
        self.settle_s = inner.settle_s
        self.expert_max_calls = inner.expert_max_calls
        rng = np.random.default_rng(np.random.SeedSequence([int(style_seed), 0x57]))
        self.style = {
            "backdrop": BACKDROP_COLORS[int(rng.integers(len(BACKDROP_COLORS)))],
            "floor": FLOOR_COLORS[int(rng.integers(len(FLOOR_COLORS)))],
            "table": TABLE_COLORS[int(rng.integers(len(TABLE_COLORS)))],
            "props": [
                {
                    "pos": [
                        float(rng.uniform(-1.4, -0.9)),
                        float(rng.uniform(-1.2, 1.2)),
                        float(rng.uniform(-0.3, 0.6)),
                    ],
                    "half": [float(x) for x in rng.uniform(0.05, 0.25, 3)],
                    "rgb": [float(x) for x in rng.uniform(0.1, 0.9, 3)],
                }
                for _ in range(NUM_PROPS)
            ],
        }

    def sample_layout(self, rng):
        return self.inner.sample_layout(rng)

    def build(self, spec, layout):
        import mujoco

        for geom, key in (("backdrop", "backdrop"), ("floor", "floor"), ("table", "table")):
            spec.geom(geom).rgba = [*self.style[key], 1.0]
        for k, prop in enumerate(self.style["props"]):
            spec.worldbody.add_geom(
                name=f"style/prop{k}",
                type=mujoco.mjtGeom.mjGEOM_BOX,
                size=prop["half"],
                pos=prop["pos"],
                rgba=[*prop["rgb"], 1.0],
                contype=0,
                conaffinity=0,
            )
        return self.inner.build(spec, layout)

    def reset(self, env) -> None:
        self.inner.reset(env)

    def instructions(self, layout, rng):
        return self.inner.instructions(layout, rng)

    def subtask_instructions(self, layout, subtask, instructions):
        return self.inner.subtask_instructions(layout, subtask, instructions)

    def before_subtask(self, env, subtask: int) -> None:
        self.inner.before_subtask(env, subtask)

    def expert(self, env, subtask: int):
        return self.inner.expert(env, subtask)

    def success(self, env) -> SuccessResult:
        return self.inner.success(env)

    def subtask_success(self, env, subtask: int) -> bool:
        return self.inner.subtask_success(env, subtask)


def _sim(config: SplitConfig):
    from dataclasses import replace

    from tracegen.sim.config import sim_config

    base = sim_config(config.sim_preset)
    w, h = config.resolution
    return replace(base, render=replace(base.render, width=w, height=h))


def human_episode(task_name: str, seed: int, out: Path, config: SplitConfig) -> dict[str, Any]:
    """One hand-stand-in video of an evaluation task (hand-held camera, restyled scene)."""
    from tracegen.robots.hand import HandBuilder
    from tracegen.sim.cameras_extra import HandheldCameraRig
    from tracegen.sim.episode import episode_done, write_episode
    from tracegen.sim.hand_env import HandEnv
    from tracegen.sim.policy import ExpertPolicy, rollout
    from tracegen.sim.tasks import make_task

    folder = out / f"{task_name}_{seed:08d}"
    if episode_done(folder):
        return {"episode": folder.name, "skipped": True}
    builder = HandBuilder.sample(np.random.default_rng(np.random.SeedSequence([seed, 0xE3])))
    task = RestyledTask(make_task(task_name), seed)
    with HandEnv(task, seed, _sim(config), camera=HandheldCameraRig(), robot=builder) as env:
        result = rollout(env, ExpertPolicy())
        if not result.success:  # a botched human video is redrawn, not kept
            return {"episode": folder.name, "success": False, "written": False}
        extra = {"split": {"name": SPLIT_NAME, "part": "human", "style": task.style}}
        write_episode(env, folder, result, extra)
    return {"episode": folder.name, "success": True}


def robot_episode(
    task_name: str, seed: int, out: Path, config: SplitConfig, distance: float
) -> dict[str, Any]:
    """One FR3 warm-up demonstration (fixed camera) of an evaluation task at a non-evaluation layout."""
    from tracegen.sim.env import SimEnv
    from tracegen.sim.episode import episode_done, write_episode
    from tracegen.sim.policy import ExpertPolicy, rollout
    from tracegen.sim.tasks import make_task

    folder = out / f"{task_name}_{seed:08d}"
    if episode_done(folder):
        return {"episode": folder.name, "skipped": True}
    with SimEnv(make_task(task_name), seed, _sim(config)) as env:
        result = rollout(env, ExpertPolicy())
        extra = {"split": {"name": SPLIT_NAME, "part": "robot_warmup", "min_distance_to_eval_m": distance}}
        write_episode(env, folder, result, extra)
    return {"episode": folder.name, "success": bool(result.success)}


def build_split(out: str | Path, config: SplitConfig | None = None, progress: bool = True) -> dict[str, Any]:
    """Write the split under ``out`` (resumable: finished episodes kept); returns the ``split.json`` card."""
    from tqdm import tqdm

    config = config or SplitConfig()
    out = Path(out)
    (out / "human").mkdir(parents=True, exist_ok=True)
    (out / "robot_warmup").mkdir(parents=True, exist_ok=True)
    card: dict[str, Any] = {"name": SPLIT_NAME, "config": asdict(config), "human": {}, "robot_warmup": {}}
    total = len(config.tasks) * (config.human_videos + config.robot_demos)
    bar = tqdm(total=total, desc="sim corpus split", unit="ep", disable=not progress)
    for task_name in config.tasks:
        evals = evaluation_layouts(task_name, config.eval_seed_count)
        seeds = warmup_seeds(task_name, config, evals)
        rows = []
        for s in seeds:
            distance = min(layout_distance(task_layout_by_name(task_name, s), e) for e in evals)
            rows.append(robot_episode(task_name, s, out / "robot_warmup", config, distance))
            bar.update()
        card["robot_warmup"][task_name] = rows
        # Seeds in order; a seed whose (human-like, noisy) demonstration fails is skipped, up to 3x the count.
        card["human"][task_name] = []
        kept, s = 0, config.seed_offset + 500_000
        while kept < config.human_videos and s < config.seed_offset + 500_000 + 3 * config.human_videos:
            row = human_episode(task_name, s, out / "human", config)
            if row.get("written", True):
                card["human"][task_name].append(row)
                kept += 1
                bar.update()
            s += 1
    bar.close()
    atomic_write_text(out / "split.json", json.dumps(card, indent=1))
    return card


def task_layout_by_name(task_name: str, seed: int) -> dict[str, Any]:
    from tracegen.sim.tasks import make_task

    return task_layout(make_task(task_name), seed)
