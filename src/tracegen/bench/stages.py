"""The benchmark's cached stages: data (corpus, human -> robot split, sorting demos, forged datasets),
training (pretraining, warm-ups) and closed-loop rollouts. Each method returns a
:class:`tracegen.bench.cache.StageOutput` whose key holds every setting it depends on (see
:mod:`tracegen.bench.cache`); each reuses the library functions of its part (``sim.corpus``,
``sim.generate``, ``forge``, ``train``, ``sim.eval``, ``control.policy``).

Records (what ``stage.json`` keeps): forged datasets ``{"dataset": path, "samples": int}``; training runs
``{"checkpoint": path, "steps", "train_loss", "samples_per_s", "seconds"}``; rollouts
``{"policy", "task", "seeds", "successes", "subtasks", "frames", "seconds", "overlays"}``.
"""

from __future__ import annotations

import json
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from tracegen.bench.cache import StageCache, StageOutput
from tracegen.bench.config import BenchConfig
from tracegen.errors import InputError

ROBOT_EMBODIMENTS = ("fr3", "ur5e", "small_arm", "bimanual")
HAND_EMBODIMENTS = ("hand",)
SOURCE_EMBODIMENTS = {"hand": HAND_EMBODIMENTS, "robots": ROBOT_EMBODIMENTS}
SORTING_FORGE = ("chunking.use_events=true",)  # one window per labelled event (the subtasks' motions)
PRETRAIN_WARMUP_MAX = 100  # lr warm-up steps of pretraining: a tenth of the run, at most this
FINETUNE_WARMUP_MAX = 20  # ... of a warm-up: a fifth of it, at most this
# The parts of tracegen's source each kind of stage depends on (hashed into its key: tracegen.bench.cache).
SHARED_CODE = ("trace.py", "geometry.py", "units.py", "dataset_format.py", "io.py")
SIM_CODE = ("sim", "robots", *SHARED_CODE)
FORGE_CODE = ("forge", *SHARED_CODE)
TRAIN_CODE = ("model", "train", *SHARED_CODE)
ROLLOUT_CODE = ("control", "sim", "robots", "model", *SHARED_CODE)


def _bar(total: int, desc: str, progress: bool):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="ep", disable=not progress, leave=False)


def _samples(dataset: Path) -> int:
    from tracegen.dataset_format import read_card

    if not (dataset / "dataset.json").is_file():
        return 0
    return int(read_card(dataset).get("counts", {}).get("samples", 0))


@dataclass
class Stages:
    """Builds and caches every stage of one benchmark run (``config``) under ``cache.root``."""

    cache: StageCache
    config: BenchConfig
    progress: bool = False
    log: Callable[[str], None] = print
    _models: dict[str, Any] = field(default_factory=dict)

    # ----- configs shared by the stages

    def sim_config(self) -> Any:
        from tracegen.sim.config import sim_config

        return sim_config("default", list(self.config.sim_overrides))

    def forge_config(self, extra: tuple[str, ...] = ()) -> Any:
        from tracegen.forge.config import resolve_config

        return resolve_config("default", [*self.config.forge_overrides, *extra])

    def sim_key(self) -> dict[str, Any]:
        """The resolved sim config (so a changed default in the suite is a changed key)."""
        from tracegen.config import to_dict

        return to_dict(self.sim_config())

    def forge_key(self, extra: tuple[str, ...] = ()) -> dict[str, Any]:
        """The resolved TraceForge config."""
        from tracegen.config import to_dict

        return to_dict(self.forge_config(extra))

    # ----- data

    def corpus(self) -> StageOutput:
        """The cross-embodiment corpus (``tracegen sim corpus``); held-out checked."""
        from tracegen.config import to_dict
        from tracegen.sim.corpus.config import corpus_config

        c = self.config
        key = {
            "episodes": c.corpus_episodes,
            "config": to_dict(corpus_config(c.corpus_preset, list(c.corpus_overrides))),
        }

        def build(folder: Path) -> dict[str, Any]:
            from tracegen.sim.corpus.checks import check_corpus
            from tracegen.sim.corpus.config import corpus_config
            from tracegen.sim.corpus.generate import generate_corpus

            cfg = corpus_config(c.corpus_preset, list(c.corpus_overrides))
            res = generate_corpus(folder / "episodes", c.corpus_episodes, cfg, c.workers, self.progress)
            problems = check_corpus(folder / "episodes")
            if problems:
                raise InputError(f"{folder}: the corpus breaks the held-out rules: {problems[0]}")
            return {"written": res.written, "dropped": res.dropped, "planned": res.planned}

        return self.cache.run("corpus", key, build, code=SIM_CODE)

    def split(self) -> StageOutput:
        """The human -> robot split: hand videos (hand-held camera, restyled scene) and FR3 warm-up demos
        at layouts away from the evaluation seeds, ``max(demo_counts)`` per task."""
        c = self.config
        sim = self.sim_config()
        key = {
            "tasks": list(c.tasks),
            "human": c.human_videos,
            "robot": max(c.demo_counts),
            "eval_seeds": c.split_eval_seeds,
            "resolution": [sim.render.width, sim.render.height],
            "sim": self.sim_key(),
        }

        def build(folder: Path) -> dict[str, Any]:
            from tracegen.sim.corpus.config import SplitConfig
            from tracegen.sim.corpus.split import build_split

            cfg = SplitConfig(
                tasks=tuple(c.tasks),
                human_videos=c.human_videos,
                robot_demos=max(c.demo_counts),
                eval_seed_count=c.split_eval_seeds,
                resolution=(sim.render.width, sim.render.height),
            )
            card = build_split(folder, cfg, progress=self.progress)
            return {"human": {t: len(v) for t, v in card["human"].items()}}

        return self.cache.run("split", key, build, code=SIM_CODE)

    def sorting_demos(self) -> StageOutput:
        """FR3 expert demonstrations of the 4-step sort (seeds ``sorting_seed ..``)."""
        c = self.config
        # "subtask_words": episodes whose subtask events carry the subtask's instructions (2026-12-22)
        key = {"episodes": c.sorting_demos, "seed": c.sorting_seed, "sim": self.sim_key(), "subtask_words": 1}

        def build(folder: Path) -> dict[str, Any]:
            from tracegen.sim.generate import generate

            res = generate(
                "sorting",
                c.sorting_demos,
                c.sorting_seed,
                folder,
                self.sim_config(),
                c.workers,
                progress=False,
            )
            return {"written": res.written + res.skipped, "expert_failures": res.failed_expert}

        return self.cache.run("sorting_demos", key, build, code=SIM_CODE)

    def forged(
        self,
        name: str,
        upstream: StageOutput,
        root: str,
        select: Callable[[Path], bool] | None = None,
        selection: dict[str, Any] | None = None,
        extra_forge: tuple[str, ...] = (),
    ) -> StageOutput:
        """TraceForge on the episodes under ``upstream.path / root`` picked by ``select`` (described by
        ``selection`` in the key) -> ``{"dataset": folder/dataset, "samples": n}``."""
        key = {
            "upstream": upstream.digest,
            "root": root,
            "selection": selection or {},
            "forge": self.forge_key(extra_forge),
        }

        def build(folder: Path) -> dict[str, Any]:
            from tracegen.forge.pipeline import run_forge
            from tracegen.forge.sources import discover

            refs = discover(upstream.path / root, source=f"bench_{name}")
            if select is not None:
                refs = [r for r in refs if select(Path(r.path))]
            if not refs:
                raise InputError(f"{upstream.path / root}: no episodes for the {name} dataset")
            dataset = folder / "dataset"
            summary = run_forge(
                refs,
                dataset,
                self.forge_config(extra_forge),
                workers=self.config.workers,
                progress=self.progress,
            )
            samples = _samples(dataset)
            if samples == 0:
                why = f"{len(summary.failed)} episode(s) failed"
                if summary.failed:
                    why += f", e.g. {summary.failed[0][0]}: {summary.failed[0][1]}"
                rejected = ", ".join(f"{k}={v}" for k, v in summary.rejected.items()) or "none"
                raise InputError(
                    f"{dataset}: forging produced no samples for the {name} dataset "
                    f"({why}; rejected: {rejected})"
                )
            return {"dataset": str(dataset), "samples": samples, "episodes": len(refs)}

        return self.cache.run(f"forged_{name}", key, build, code=FORGE_CODE)

    def corpus_dataset(self, source: str) -> StageOutput:
        """The forged corpus restricted to ``source`` (``hand`` or ``robots``)."""
        embodiments = SOURCE_EMBODIMENTS[source]

        def select(path: Path) -> bool:
            meta = json.loads((path / "meta.json").read_text())
            return meta.get("corpus", {}).get("embodiment") in embodiments

        return self.forged(
            f"corpus_{source}", self.corpus(), "episodes", select, {"embodiments": list(embodiments)}
        )

    def robot_demos(self, count: int) -> StageOutput:
        """The first ``count`` FR3 warm-up demonstrations per task of the split, forged."""
        return self.forged(
            f"robot{count}", self.split(), "robot_warmup", _first_per_task(count), {"per_task": count}
        )

    def human_videos(self) -> StageOutput:
        """The split's hand-stand-in videos (hand-held camera), forged."""
        return self.forged("human", self.split(), "human")

    def sorting_dataset(self) -> StageOutput:
        return self.forged("sorting", self.sorting_demos(), ".", extra_forge=SORTING_FORGE)

    # ----- training

    def pretrain(self, sources: tuple[str, ...], seed: int) -> StageOutput:
        """The ``tiny`` model trained from random weights on the forged corpus of ``sources``."""
        from tracegen.train.config import load_train_config

        c = self.config
        data = [self.corpus_dataset(s) for s in sources]
        paths = [d.record["dataset"] for d in data]
        overrides = [
            f"data.paths={paths!r}",
            "data.val_fraction=0.0",
            "val.every=0",
            f"steps={c.pretrain_steps}",
            f"batch_size={c.batch_size}",
            f"schedule.warmup_steps={max(1, min(PRETRAIN_WARMUP_MAX, c.pretrain_steps // 10))}",
            f"seed={seed}",
            *c.train_overrides,
        ]
        if c.model_overrides:
            overrides.append(f"model_overrides={list(c.model_overrides)}")
        config = load_train_config("tiny", overrides)
        key = {"data": [d.digest for d in data], "config": train_key(config)}

        def build(folder: Path) -> dict[str, Any]:
            return _train(folder / "run", config)

        return self.cache.run(f"pretrain_{'+'.join(sources)}", key, build, code=TRAIN_CODE)

    def warmup(
        self,
        init: StageOutput | None,
        arch: StageOutput,
        data: list[StageOutput],
        seed: int,
        robot: bool = False,
    ) -> StageOutput:
        """Warm-up (``tracegen.train.warmup``) from ``init``'s checkpoint, or from random weights with
        ``arch``'s architecture when ``init`` is None, on the forged ``data``. ``robot``: the data are
        FR3 demonstrations with the end-effector's track, warmed up with ``robot_objective`` for
        ``robot_warmup_steps`` (else the whole loss for ``warmup_steps``)."""
        from tracegen.train.warmup import warmup_config

        c = self.config
        end_effector = robot and c.robot_objective == "end_effector"
        steps = c.robot_warmup_steps if robot else c.warmup_steps
        overrides: tuple[str, ...] = (
            f"steps={steps}",
            f"batch_size={c.batch_size}",
            f"schedule.warmup_steps={max(1, min(FINETUNE_WARMUP_MAX, steps // 5))}",
            "val.every=0",
            f"seed={seed}",
            *c.train_overrides,
        )
        if end_effector:
            overrides += ("objective=end_effector",)
            if c.robot_model_overrides:
                overrides += (f"model_overrides={list(c.robot_model_overrides)}",)
        overrides += c.warmup_overrides
        source = init.record["checkpoint"] if init is not None else "scratch"
        config = warmup_config(
            source,
            tuple(d.record["dataset"] for d in data),
            model=None if init is not None else arch.record["checkpoint"],
            overrides=overrides,
        )
        key = {
            "init": init.digest if init is not None else "scratch",
            "arch": arch.digest,
            "data": [d.digest for d in data],
            "config": train_key(config),
        }

        def build(folder: Path) -> dict[str, Any]:
            return _train(folder / "run", config)

        label = "pretrained" if init is not None else "scratch"
        return self.cache.run(f"warmup_{label}", key, build, code=TRAIN_CODE)

    # ----- rollouts

    def rollouts(
        self,
        task: str,
        policy: str,
        checkpoint: StageOutput | None = None,
        episodes: int | None = None,
        overlays: bool = False,
    ) -> StageOutput:
        """Closed-loop episodes (seeds ``eval_seed ..``) of ``policy`` (``tracegen`` with ``checkpoint``'s
        model, or a reference: ``expert``, ``gt_trace``, ``no_motion``) on ``task``; resumable per episode.
        ``overlays``: draw the first ``config.overlays`` episodes' predicted and ground-truth traces."""
        c = self.config
        n = episodes or c.rollouts
        key = {
            "task": task,
            "policy": policy,
            "checkpoint": checkpoint.digest if checkpoint is not None else None,
            "seeds": [c.eval_seed, n],
            "sim": self.sim_key(),
            "predict": [c.samples, c.steps, c.sampler] if checkpoint is not None else None,
            "overlays": c.overlays if checkpoint is not None and overlays else 0,
        }
        name = f"rollouts_{task}_{policy}"

        def build(folder: Path) -> dict[str, Any]:
            return self._roll(folder, task, policy, checkpoint, n, key["overlays"])

        return self.cache.run(name, key, build, code=ROLLOUT_CODE)

    def model(self, checkpoint: StageOutput) -> Any:
        """The checkpoint's model (eval mode), kept while the same checkpoint is asked for."""
        if checkpoint.digest not in self._models:
            from tracegen.model import TraceGen

            model = TraceGen.from_pretrained(checkpoint.record["checkpoint"])
            model.eval()
            self._models = {checkpoint.digest: model}  # one model in memory at a time
        return self._models[checkpoint.digest]

    def _roll(
        self,
        folder: Path,
        task: str,
        policy: str,
        checkpoint: StageOutput | None,
        episodes: int,
        overlays_wanted: int,
    ) -> dict[str, Any]:
        from tracegen.control.policy import ExpertTracePredictor, ModelPredictor, PolicyConfig, TracePolicy
        from tracegen.io import atomic_write_text
        from tracegen.sim.eval import evaluate_episode

        c = self.config
        sim = self.sim_config()
        done_dir = folder / "episodes"
        done_dir.mkdir(exist_ok=True)
        made: list[TracePolicy] = []

        if policy == "tracegen":
            if checkpoint is None:
                raise InputError(f"rollouts {task}: the tracegen policy needs a checkpoint")
            model = self.model(checkpoint)

            def factory() -> TracePolicy:
                pred = ModelPredictor(model, c.samples, c.steps, c.sampler, guidance=None, seed=0)
                made.append(TracePolicy(pred, PolicyConfig(), name="tracegen"))
                return made[-1]

            spec: Any = factory
        elif policy == "gt_trace":

            def spec() -> TracePolicy:
                return TracePolicy(ExpertTracePredictor(), PolicyConfig(), name="gt_trace")
        else:
            spec = policy
        start = time.perf_counter()
        bar = _bar(episodes, f"{task} {policy}", self.progress)
        overlays: list[str] = []
        rows = []
        for seed in range(c.eval_seed, c.eval_seed + episodes):
            path = done_dir / f"{seed:06d}.json"
            if path.is_file():
                rows.append(json.loads(path.read_text()))
                bar.update()
                continue
            made.clear()
            _, ok, subtasks, frames = evaluate_episode(task, spec, seed, sim, render=policy != "no_motion")
            row = {
                "seed": seed,
                "success": bool(ok),
                "subtasks": [bool(s) for s in subtasks],
                "frames": frames,
            }
            if made and made[0].history and len(overlays) < overlays_wanted:
                overlays.append(_save_overlay(folder, task, seed, made[0], sim, ok))
            atomic_write_text(path, json.dumps(row))
            rows.append(row)
            bar.update()
        bar.close()
        overlays = sorted(str(p) for p in (folder / "overlays").glob("*.png"))
        return {
            "policy": policy,
            "task": task,
            "seeds": [r["seed"] for r in rows],
            "successes": [r["success"] for r in rows],
            "subtasks": [r["subtasks"] for r in rows],
            "frames": [r["frames"] for r in rows],
            "seconds": round(time.perf_counter() - start, 1),
            "overlays": overlays,
        }


LATER_TRAIN_FIELDS = {"optim": {"lr_scales": ()}}
"""Training-config fields added after the bench's stage keys were first written, with their defaults: a
field at its default is left out of the key, so stages cached before it existed stay valid."""


def train_key(config: Any) -> dict[str, Any]:
    """The training config as a stage key: :func:`tracegen.config.to_dict` without the
    :data:`LATER_TRAIN_FIELDS` that hold their defaults."""
    from tracegen.config import to_dict

    key = to_dict(config)
    for section, fields in LATER_TRAIN_FIELDS.items():
        for name, default in fields.items():
            if tuple(getattr(getattr(config, section), name)) == default:
                key[section].pop(name, None)
    return key


def _first_per_task(count: int) -> Callable[[Path], bool]:
    """Select the first ``count`` episode folders (``<task>_<seed>``, by seed) of every task."""
    chosen: dict[Path, set[str]] = {}

    def select(path: Path) -> bool:
        parent = path.parent
        if parent not in chosen:
            by_task: dict[str, list[str]] = {}
            for p in sorted(q for q in parent.iterdir() if (q / "meta.json").is_file()):
                by_task.setdefault(p.name.rsplit("_", 1)[0], []).append(p.name)
            chosen[parent] = {n for names in by_task.values() for n in names[:count]}
        return path.name in chosen[parent]

    return select


def _train(run_dir: Path, config: Any) -> dict[str, Any]:
    """Train ``config`` into ``run_dir``, continuing from its last checkpoint if one exists."""
    from tracegen.train.checkpoint import latest_checkpoint
    from tracegen.train.trainer import train

    resume = run_dir.is_dir() and latest_checkpoint(run_dir) is not None
    if run_dir.exists() and not resume:
        shutil.rmtree(run_dir)  # an unfinished run without a checkpoint: start it again
    start = time.perf_counter()
    res = train(config, run_dir, resume=resume)
    if res.final_dir is None:
        raise InputError(f"{run_dir}: training finished without a final checkpoint")
    return {
        "checkpoint": str(res.final_dir),
        "run": str(run_dir),
        "steps": res.step,
        "train_loss": res.train_loss,
        "samples_per_s": res.samples_per_s,
        "seconds": round(time.perf_counter() - start, 1),
    }


def _save_overlay(folder: Path, task: str, seed: int, policy: Any, sim: Any, success: bool) -> str:
    """Predicted (left) beside ground-truth (right) trace on the first observation, one PNG."""
    import numpy as np

    from tracegen.control.policy import expert_ground_truth_traces
    from tracegen.viz import render_overlay
    from tracegen.viz.overlay import save_png

    first = policy.history[0]
    obs = first["observation"]
    verdict = "success" if success else "failure"
    left = render_overlay(obs.rgb, first["trace"], title=f"{task} {seed}: predicted ({verdict})")
    gt = expert_ground_truth_traces(task, seed, sim)[0]
    right = render_overlay(obs.rgb, gt, title="ground truth")
    (folder / "overlays").mkdir(exist_ok=True)
    return str(
        save_png(folder / "overlays" / f"{task}_{seed:06d}.png", np.concatenate([left, right], axis=1))
    )


def config_record(config: BenchConfig) -> dict[str, Any]:
    """The config as JSON-able data."""
    return json.loads(json.dumps(asdict(config)))


__all__ = ["HAND_EMBODIMENTS", "ROBOT_EMBODIMENTS", "Stages", "config_record"]
