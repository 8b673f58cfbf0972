"""The six experiments of ``tracegen bench`` (paper Tables 1-3, §5.3, the appendix, speed).

Each ``run_<name>(stages)`` builds (or reuses) its stages through :class:`tracegen.bench.stages.Stages`
and returns an :class:`Experiment`: success rows per (condition, task) pooled over training seeds, with
Wilson 95 % intervals, the scripted expert / ground-truth-trace / no-motion rows from the same seeds, the
paper's figure beside each, training runs (for learning curves) and overlay pictures.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from tracegen.bench import paper_figures as paper
from tracegen.bench.cache import StageOutput
from tracegen.bench.config import INITS
from tracegen.bench.stages import FORGE_CODE, SIM_CODE, Stages
from tracegen.sim.eval import wilson_interval

FULL_CORPUS = ("hand", "robots")
ABLATION_CORPUS = {"hand": ("hand",), "robots": ("robots",), "full": FULL_CORPUS}
ABLATION_DEMOS = 5  # the paper's warm-up size for the ablation (the nearest configured count is used)
SORTING_TASK = "sorting"


@dataclass
class Experiment:
    """One experiment's results (JSON-able except nothing: plain lists, dicts and numbers).

    rows: per (condition, task) ``{"condition", "task", "successes", "episodes", "rate", "wilson95",
        "paper", "subtask_rates"}``; overall: per condition, the same over tasks; tables: other tables
        (``{"title", "header", "rows"}``); runs: training run folders (learning curves); overlays: PNGs.
    """

    name: str
    title: str
    measures: str
    rows: list[dict[str, Any]] = field(default_factory=list)
    overall: list[dict[str, Any]] = field(default_factory=list)
    tables: list[dict[str, Any]] = field(default_factory=list)
    runs: dict[str, str] = field(default_factory=dict)
    overlays: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    seconds: float = 0.0


def success_row(
    condition: str, task: str, records: list[dict[str, Any]], paper_rate: float | None = None
) -> dict[str, Any]:
    """Pool rollout records (several training seeds) into one row with a Wilson 95 % interval."""
    flags = [s for r in records for s in r["successes"]]
    subtasks = [s for r in records for s in r["subtasks"]]
    k, n = sum(flags), len(flags)
    lo, hi = wilson_interval(k, n)
    steps = len(subtasks[0]) if subtasks else 0
    sub = [sum(s[i] for s in subtasks) / len(subtasks) for i in range(steps)] if steps > 1 else []
    return {
        "condition": condition,
        "task": task,
        "successes": k,
        "episodes": n,
        "rate": k / n if n else 0.0,
        "wilson95": [lo, hi],
        "paper": paper_rate,
        "subtask_rates": sub,
        "seeds": sorted({s for r in records for s in r["seeds"]}),
    }


def overall_rows(rows: list[dict[str, Any]], paper_overall: dict[str, float]) -> list[dict[str, Any]]:
    """Per condition: successes and episodes summed over tasks, with the paper's overall rate."""
    out: dict[str, dict[str, Any]] = {}
    for r in rows:
        o = out.setdefault(r["condition"], {"condition": r["condition"], "successes": 0, "episodes": 0})
        o["successes"] += r["successes"]
        o["episodes"] += r["episodes"]
    for o in out.values():
        o["rate"] = o["successes"] / o["episodes"] if o["episodes"] else 0.0
        o["wilson95"] = list(wilson_interval(o["successes"], o["episodes"]))
        o["paper"] = paper_overall.get(o["condition"])
    return list(out.values())


def _rate(count: int | None) -> float | None:
    return None if count is None else count / paper.TRIALS


def _references(stages: Stages, task: str, episodes: int | None = None) -> list[dict[str, Any]]:
    return [
        success_row(ref, task, [stages.rollouts(task, ref, episodes=episodes).record])
        for ref in stages.config.references
    ]


def _model_rows(
    stages: Stages,
    condition: str,
    checkpoints: list[StageOutput],
    paper_by_task: Callable[[str], float | None],
    exp: Experiment,
    overlays: bool = False,
) -> None:
    for task in stages.config.tasks:
        records = [stages.rollouts(task, "tracegen", ck, overlays=overlays).record for ck in checkpoints]
        exp.rows.append(success_row(condition, task, records, paper_by_task(task)))
        for r in records:
            exp.overlays += r.get("overlays", [])[: stages.config.overlays]


def _warmups(
    stages: Stages,
    sources: tuple[str, ...],
    data: Callable[[], list[StageOutput]],
    init: str,
    robot: bool = True,
):
    """One warm-up per training seed (from the pretraining on ``sources``, or from random weights);
    ``robot``: the data are FR3 demonstrations (:meth:`Stages.warmup`)."""
    out = []
    for seed in stages.config.train_seeds:
        pre = stages.pretrain(sources, seed)
        out.append(stages.warmup(pre if init == "pretrained" else None, pre, data(), seed, robot=robot))
    return out


def _robot_warmup_note(c: Any) -> str:
    """What the FR3 warm-ups trained: the objective, its steps and model settings."""
    if c.robot_objective == "end_effector":
        settings = f" with {', '.join(c.robot_model_overrides)}" if c.robot_model_overrides else ""
        return (
            f"FR3 warm-ups: {c.robot_warmup_steps} steps of the end-effector objective (the goal net and the "
            f"end-effector head, whose track the controller follows; the trace decoder stays as "
            f"initialised){settings}."
        )
    return f"FR3 warm-ups: {c.robot_warmup_steps} steps of the whole loss."


def _with_references(stages: Stages, exp: Experiment) -> None:
    for task in stages.config.tasks:
        exp.rows += _references(stages, task)


def run_warmup(stages: Stages) -> Experiment:
    """Table 1: warm-up on N FR3 demos per task, from the pretrained checkpoint and from random weights."""
    c = stages.config
    exp = Experiment(
        "warmup",
        "Few-shot warm-up (paper Table 1)",
        f"Closed-loop success on unseen FR3 layouts after warming up on "
        f"{', '.join(map(str, c.demo_counts))} FR3 demonstrations per task, from the checkpoint "
        "pretrained on the forged cross-embodiment corpus and from random initialisation (same "
        "architecture, same warm-up).",
    )
    for count in c.demo_counts:
        for init in INITS:
            ws = _warmups(stages, FULL_CORPUS, lambda n=count: [stages.robot_demos(n)], init)
            cond = f"{count} demos, {init}"
            paper_rate = lambda t, k=(count, init): _rate(paper.WARMUP.get(k, {}).get(t))  # noqa: E731
            _model_rows(stages, cond, ws, paper_rate, exp, overlays=init == "pretrained")
            exp.runs[cond] = ws[0].record["run"]
    exp.runs["pretraining (full corpus)"] = stages.pretrain(FULL_CORPUS, c.train_seeds[0]).record["run"]
    exp.notes.append(_robot_warmup_note(c))
    _with_references(stages, exp)
    paper_overall = {f"{n} demos, {i}": v for (n, i), v in paper.WARMUP_OVERALL.items()}
    exp.overall = overall_rows(exp.rows, paper_overall)
    return exp


def run_human(stages: Stages) -> Experiment:
    """§5.3: warm-up on hand-stand-in videos from a hand-held camera only, executed on the FR3."""
    c = stages.config
    exp = Experiment(
        "human",
        "Human -> robot (paper §5.3)",
        f"Closed-loop FR3 success after warming up only on {c.human_videos} hand-stand-in videos per task, "
        "filmed by a hand-held camera in a restyled scene and forged by TraceForge (no FR3 data).",
    )
    for init in INITS:
        ws = _warmups(stages, FULL_CORPUS, lambda: [stages.human_videos()], init, robot=False)
        cond = f"human videos, {init}"
        _model_rows(stages, cond, ws, lambda t: None, exp, overlays=init == "pretrained")
        exp.runs[cond] = ws[0].record["run"]
    _with_references(stages, exp)
    exp.overall = overall_rows(exp.rows, {f"human videos, {k}": v for k, v in paper.HUMAN_OVERALL.items()})
    return exp


def run_ablation(stages: Stages) -> Experiment:
    """Table 2: pretraining source (none / hand only / robots only / full corpus), same warm-up."""
    c = stages.config
    count = min(c.demo_counts, key=lambda n: abs(n - ABLATION_DEMOS))
    exp = Experiment(
        "ablation",
        "Pretraining source (paper Table 2)",
        f"Closed-loop success after the same {count}-demo FR3 warm-up from checkpoints pretrained on: "
        "nothing (random init.), the corpus's hand episodes only, its robot episodes only, the whole corpus.",
    )
    for source in ("none", "hand", "robots", "full"):
        sources = ABLATION_CORPUS.get(source, FULL_CORPUS)
        ws = _warmups(
            stages,
            sources,
            lambda: [stages.robot_demos(count)],
            "scratch" if source == "none" else "pretrained",
        )
        paper_rate = lambda t, s=source: _rate(paper.ABLATION[s].get(t))  # noqa: E731
        _model_rows(stages, source, ws, paper_rate, exp, overlays=source == "full")
        exp.runs[source] = ws[0].record["run"]
    exp.notes.append(
        "paper sources: "
        + ", ".join(f"{k} = {v}" for k, v in paper.ABLATION_SOURCES_IN_PAPER.items())
        + "; the paper measured ball and block only."
    )
    exp.notes.append(_robot_warmup_note(c))
    _with_references(stages, exp)
    exp.overall = overall_rows(exp.rows, paper.ABLATION_OVERALL)
    return exp


def run_sorting(stages: Stages) -> Experiment:
    """Table 3: per-step success of the 4-step sort after warming up on sorting demonstrations."""
    c = stages.config
    exp = Experiment(
        "sorting",
        "Long-horizon sorting (paper Table 3)",
        f"Per-step success of the 4-step sort (left trash, pink block, blue block, right trash) over "
        f"{c.sorting_rollouts} unseen layouts, after warming up on {c.sorting_demos} FR3 sorting "
        "demonstrations (one forged window per labelled motion); the grasps are scripted, as in the "
        "paper's protocol.",
    )
    for init in INITS:
        ws = _warmups(stages, FULL_CORPUS, lambda: [stages.sorting_dataset()], init)
        records = [
            stages.rollouts(
                SORTING_TASK, "tracegen", w, c.sorting_rollouts, overlays=init == "pretrained"
            ).record
            for w in ws
        ]
        row = success_row(init, SORTING_TASK, records)
        row["paper_subtasks"] = list(paper.SORTING[init])
        exp.rows.append(row)
        exp.runs[init] = ws[0].record["run"]
        for r in records:
            exp.overlays += r.get("overlays", [])[: c.overlays]
    exp.notes.append(_robot_warmup_note(c))
    exp.rows += _references(stages, SORTING_TASK, c.sorting_rollouts)
    exp.overall = overall_rows(exp.rows, {})
    return exp


def run_forge(stages: Stages) -> Experiment:
    """Appendix: TraceForge's end-effector end-point error on fixed and hand-held cameras (cm per axis)."""
    from tracegen.bench.forge_error import endpoint_error_cm, summarize
    from tracegen.errors import InputError

    c = stages.config
    exp = Experiment(
        "forge",
        "TraceForge end-point error (paper appendix)",
        f"Per-axis |error| (cm, query camera) of the end-effector point's displacement in the first forged "
        f"window of {c.forge_episodes} simulated FR3 block episode(s) per camera kind, against forward "
        "kinematics, through the same TraceForge settings as the model's training data.",
    )
    rows = []
    for camera in ("fixed", "handheld"):
        episodes = stages.cache.run(
            f"forge_episodes_{camera}",
            {
                "camera": camera,
                "episodes": c.forge_episodes,
                "seed": c.forge_seed,
                "sim": stages.sim_key(),
            },
            lambda folder, cam=camera: _generate_block(stages, folder, cam),
            code=SIM_CODE,
        )

        def measure(folder, ep=episodes) -> dict[str, Any]:
            cfg = stages.forge_config()
            errors, rejected = [], 0
            for d in sorted(p for p in ep.path.iterdir() if (p / "meta.json").is_file()):
                e = endpoint_error_cm(d, cfg)
                if e is None:
                    rejected += 1
                else:
                    errors.append(e)
            return {**summarize(errors), "rejected": rejected, "per_episode": [e.tolist() for e in errors]}

        rec = stages.cache.run(
            f"forge_error_{camera}",
            {"episodes": episodes.digest, "forge": stages.forge_key()},
            measure,
            code=(*FORGE_CODE, "bench/forge_error.py"),
        ).record
        if rec["windows"] == 0:
            raise InputError(
                f"{episodes.path}: TraceForge rejected every window; no end-point error to report"
            )
        rows.append(
            [
                camera,
                rec["windows"],
                *[f"{m:.2f} ({s:.2f})" for m, s in zip(rec["mean_cm"], rec["std_cm"], strict=True)],
            ]
        )
        exp.rows.append({"condition": camera, "task": "block", **rec})
    rows.append(
        [
            "paper (9 real episodes)",
            9,
            *[f"{m:.2f} ({s:.2f})" for m, s in zip(paper.FORGE_MEAN_CM, paper.FORGE_STD_CM, strict=True)],
        ]
    )
    exp.tables.append(
        {
            "title": "End-point error, mean (std) cm",
            "header": ["camera", "windows", "x", "y", "z"],
            "rows": rows,
        }
    )
    return exp


def _generate_block(stages: Stages, folder, camera: str) -> dict[str, Any]:
    from tracegen.sim.generate import generate

    c = stages.config
    res = generate(
        "block", c.forge_episodes, c.forge_seed, folder, stages.sim_config(), c.workers, camera, False
    )
    return {"written": res.written + res.skipped}


def run_speed(stages: Stages) -> Experiment:
    """Predictions per minute of the benchmark's model and the training samples per second measured."""
    import torch

    from tracegen.control.policy import ModelPredictor
    from tracegen.sim.env import SimEnv
    from tracegen.sim.tasks import make_task

    c = stages.config
    exp = Experiment(
        "speed",
        "Speed on this machine",
        f"Wall-clock predictions per minute of the pretrained model ({c.samples} sample(s), {c.steps} "
        f"{c.sampler} steps, {torch.get_num_threads()} torch thread(s)) on a {c.tasks[0]} observation, and "
        "the training throughput of the runs above (samples per second, from the trainer).",
    )
    pre = stages.pretrain(FULL_CORPUS, c.train_seeds[0])
    model = stages.model(pre)
    with SimEnv(make_task(c.tasks[0]), c.eval_seed, stages.sim_config()) as env:
        obs = env.observe()
    predictor = ModelPredictor(model, c.samples, c.steps, c.sampler, guidance=None, seed=0)
    predictor.predict(obs)  # warm-up call
    start = time.perf_counter()
    for _ in range(c.speed_predictions):
        predictor.predict(obs)
    per = (time.perf_counter() - start) / c.speed_predictions
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    rows = [["prediction (observation -> trace)", f"{60.0 / per:.1f} per minute", f"{per:.3f} s each"]]
    for kind in ("pretrain", "warmup"):
        runs = [
            o.record
            for o in stages.cache.outputs
            if o.name.startswith(kind) and o.record.get("samples_per_s")
        ]
        if runs:
            rates = sorted(r["samples_per_s"] for r in runs)
            steps = sum(r.get("steps") or 0 for r in runs)
            seconds = sum(r.get("seconds") or 0 for r in runs)
            rows.append(
                [
                    f"training: {'pretraining' if kind == 'pretrain' else 'warm-up'} ({len(runs)} run(s))",
                    f"{rates[len(rates) // 2]:.2f} samples/s (median; {rates[0]:.2f}-{rates[-1]:.2f})",
                    f"{steps} steps of batch {c.batch_size} in {seconds:.0f} s",
                ]
            )
    exp.tables.append({"title": "Speed", "header": ["what", "rate", "detail"], "rows": rows})
    exp.rows.append(
        {"condition": "predict", "task": c.tasks[0], "seconds_per_prediction": per, "load_average": load}
    )
    exp.notes.append(f"load average (1 min) while timing: {load:.2f}; paper: {paper.SPEED_NOTE}")
    return exp


EXPERIMENT_RUNNERS: dict[str, Callable[[Stages], Experiment]] = {
    "warmup": run_warmup,
    "human": run_human,
    "ablation": run_ablation,
    "sorting": run_sorting,
    "forge": run_forge,
    "speed": run_speed,
}

__all__ = ["EXPERIMENT_RUNNERS", "Experiment", "overall_rows", "success_row"]
