"""``tracegen demo``: the whole loop end to end, offline, on a laptop CPU.

1. **simulate**: scripted-expert episodes of the FR3 tasks (``tracegen sim generate``), RGB-D + poses;
2. **forge**: TraceForge turns them into a forged dataset (sensor depth and poses, LK point tracking);
3. **train**: the ``tiny`` TraceGen model from scratch on that dataset (bf16 on CPU);
4. **predict + execute**: on *unseen* layouts (held-out seeds), the trained model predicts a trace from
   the first RGB-D frame and the instruction; ``tracegen.control`` turns it into joint commands
   (depth rescaling, end-effector path, timing, mink IK, gripper events), which the simulator runs;
5. **report**: a success table (with the scripted expert, the ground-truth trace executed through the
   same controller, a no-motion policy and the mean-trace and nearest-neighbour baselines fitted on the
   training set as references, each with a Wilson 95 % interval), ``report.md`` with the training
   curves (loss; moving-point ADE on held-out layouts against the baselines) and overlays of predicted
   vs ground-truth traces. The verdict in the report is computed from the numbers; it says plainly when
   the tiny model fails.

Validation uses its own layouts (``val_seed ..``), disjoint from training and evaluation.

Presets: ``default`` (200 training layouts per task; the whole loop from scratch in under 20 minutes on
the 2-core CPU, docs/control.md) and ``smoke`` (seconds; what the test runs). 600 training steps: with the
end-point head, 1500 steps gave 6/30 successes and 600 gave 10/30 (docs/control.md).
"""

from __future__ import annotations

import json
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tracegen.config import resolve
from tracegen.errors import ConfigError, InputError
from tracegen.io import atomic_write_text

REFERENCE_POLICIES = ("expert", "gt_trace", "no_motion", "mean_trace", "nearest")
DEMO_RENDER = ("render.width=128", "render.height=128")
"""Sim overrides of the demo's data: 128 px renders (``tracegen bench`` uses the same data path)."""
DEMO_FORGE = (
    "sampling.max_side=128",
    "chunking.use_events=false",
    "chunking.by_motion=false",
    "tracking.max_queries_per_chunk=1",
)
"""TraceForge overrides of the demo's data: 128 px, one query (the first frame) per window."""
SMOKE_MODEL = (
    "rgb_primary.image_size=32",
    "rgb_primary.conv_channels=[8,16,32]",
    "depth.image_size=32",
    "depth.conv_channels=[8,16,16]",
    "fusion.width=64",
    "decoder.num_layers=1",
    "decoder.num_heads=2",
    "decoder.head_dim=64",
    "decoder.time_embed_dim=64",
)
"""Model overrides of the smoke preset: ``tiny``'s architecture, shrunk to run in seconds."""


@dataclass(frozen=True)
class DemoConfig:
    """What the demo runs. Seeds: training episodes use ``train_seed ..``, evaluation ``eval_seed ..``
    (disjoint, so evaluation layouts are unseen).

    sim / forge / train: presets of each part, then their ``*_overrides`` (``key=value``).
    model_overrides: overrides of the ``tiny`` model config.  samples / steps / sampler: prediction.
    track_only: the evaluated policy predicts only the end-effector's track, without the decoder
        (:class:`tracegen.control.policy.ModelPredictor`; needs ``fusion.ee_track``, which ``tiny`` has).
    val_episodes / val_seed / val_every: held-out validation episodes per task, their first seed and the
        steps between validations (the curves of the report; 0 episodes: none).
    baselines: reference policies evaluated on the same seeds (``expert``, ``gt_trace``, ``no_motion``,
        ``mean_trace``, ``nearest``; the last two are fitted on the forged training set).
    overlays_per_task: evaluation episodes per task drawn in the report.
    workers: processes for simulation and forging.
    """

    tasks: tuple[str, ...] = ("block", "ball", "brush")
    train_episodes: int = 200
    eval_episodes: int = 10
    train_seed: int = 0
    eval_seed: int = 100_000
    sim: str = "default"
    sim_overrides: tuple[str, ...] = DEMO_RENDER
    forge: str = "default"
    forge_overrides: tuple[str, ...] = DEMO_FORGE
    train_steps: int = 600
    batch_size: int = 8
    train_overrides: tuple[str, ...] = ("save_every=100000",)
    model_overrides: tuple[str, ...] = ()
    val_episodes: int = 5
    val_seed: int = 50_000
    val_every: int = 150
    samples: int = 4
    steps: int = 10
    sampler: str = "heun"
    track_only: bool = False
    replan_every_frames: int = 0
    baselines: tuple[str, ...] = ("expert", "gt_trace", "no_motion", "mean_trace", "nearest")
    overlays_per_task: int = 2
    workers: int = 2

    def __post_init__(self) -> None:
        if not self.tasks:
            raise ConfigError("demo.tasks: name at least one task")
        if min(self.train_episodes, self.eval_episodes, self.train_steps, self.batch_size, self.samples) < 1:
            raise ConfigError("demo: episode counts, train_steps, batch_size and samples must be >= 1")
        unknown = set(self.baselines) - set(REFERENCE_POLICIES)
        if unknown:
            raise ConfigError(f"demo.baselines: unknown {sorted(unknown)} ({', '.join(REFERENCE_POLICIES)})")
        if self.val_episodes < 0 or self.val_every < 0 or self.workers < 1:
            raise ConfigError("demo: val_episodes and val_every must be >= 0 and workers >= 1")


def _smoke() -> DemoConfig:
    return DemoConfig(
        tasks=("block",),
        train_episodes=2,
        eval_episodes=1,
        sim_overrides=("render.width=64", "render.height=64"),
        forge_overrides=(
            "sampling.max_side=64",
            "chunking.use_events=false",
            "chunking.by_motion=false",
            "tracking.query_stride=8",
            "tracking.max_queries_per_chunk=1",
        ),
        train_steps=2,
        batch_size=2,
        train_overrides=("val.max_batches=1", "save_every=100000", "progress=false"),
        val_episodes=1,
        val_every=0,
        model_overrides=SMOKE_MODEL,
        samples=2,
        steps=2,
        sampler="euler",
        baselines=("expert", "gt_trace", "no_motion", "mean_trace", "nearest"),
        overlays_per_task=1,
        workers=1,
    )


DEMO_PRESETS: dict[str, Callable[[], DemoConfig]] = {"default": DemoConfig, "smoke": _smoke}


def resolve_config(name_or_path: str = "default", overrides: tuple[str, ...] | list[str] = ()) -> DemoConfig:
    """A preset (``default``, ``smoke``) or YAML file, then ``key=value`` overrides."""
    return resolve(DemoConfig, DEMO_PRESETS, name_or_path, list(overrides))


@dataclass
class DemoResult:
    """What the demo measured: per-policy success tables, stage timings, training summary, files."""

    rows: list[dict[str, Any]] = field(default_factory=list)
    timings_s: dict[str, float] = field(default_factory=dict)
    training: dict[str, Any] = field(default_factory=dict)
    dataset: dict[str, Any] = field(default_factory=dict)
    verdict: str = ""
    report: Path | None = None
    resumed: list[str] = field(default_factory=list)

    def table(self) -> str:
        """The success table as plain text."""
        lines = [f"{'task':<8} {'policy':<10} {'success':>8} {'rate':>6}  wilson95"]
        for r in self.rows:
            lines.append(
                f"{r['task']:<8} {r['policy']:<10} {r['successes']:>3}/{r['episodes']:<4} {r['rate']:>6.2f}  "
                f"[{r['wilson95'][0]:.2f}, {r['wilson95'][1]:.2f}]"
            )
        return "\n".join(lines)


def _stage(timings: dict[str, float], name: str, start: float, log: Callable[[str], None]) -> None:
    timings[name] = round(time.perf_counter() - start, 1)
    log(f"[demo] {name}: {timings[name]:.1f} s")


def _print(line: str) -> None:
    print(line, flush=True)


def run_demo(
    out_dir: str | Path = "outputs/demo",
    config: DemoConfig | None = None,
    log: Callable[[str], None] = _print,
) -> DemoResult:
    """Run the whole loop into ``out_dir`` (see the module docstring); resumes finished stages."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    # OpenMP threads that sleep instead of spinning when they wait: on a shared 2-core machine a training
    # step measured 5.4 s instead of 38 s with it (no effect once torch is already imported).
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    cfg = config or DemoConfig()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    from tracegen.sim.config import sim_config
    from tracegen.sim.tasks import make_task

    for task in cfg.tasks:
        make_task(task)  # unknown names fail before any work
    sim_cfg = sim_config(cfg.sim, list(cfg.sim_overrides))
    result = DemoResult()
    timings = result.timings_s

    # 1. simulate
    start = time.perf_counter()
    from tracegen.sim.generate import generate

    episodes_dir = out / "episodes"
    failed = 0
    bars = sys.stderr.isatty()
    for task in cfg.tasks:
        gen = generate(
            task, cfg.train_episodes, cfg.train_seed, episodes_dir, sim_cfg, cfg.workers, progress=bars
        )
        failed += gen.failed_expert
        if gen.written == 0:
            result.resumed.append(f"simulate/{task}")
        log(
            f"[demo] {task}: {gen.written} episode(s) written, {gen.skipped} already there, "
            f"{gen.failed_expert} expert failure(s)"
        )
    val_episodes_dir = out / "episodes_val"
    if cfg.val_episodes:
        for task in cfg.tasks:
            generate(
                task, cfg.val_episodes, cfg.val_seed, val_episodes_dir, sim_cfg, cfg.workers, progress=bars
            )
    log(
        f"[demo] simulated {cfg.train_episodes} training and {cfg.val_episodes} validation expert episode(s) "
        f"per task for {', '.join(cfg.tasks)}"
    )
    _stage(timings, "simulate", start, log)

    # 2. forge
    start = time.perf_counter()
    from tracegen.forge.config import resolve_config as resolve_forge_config
    from tracegen.forge.pipeline import run_forge
    from tracegen.forge.sources import discover

    dataset_dir = out / "dataset"
    forge_cfg = resolve_forge_config(cfg.forge, list(cfg.forge_overrides))
    refs = discover(episodes_dir, source="demo_sim")
    summary = run_forge(refs, dataset_dir, forge_cfg, workers=cfg.workers, progress=bars)
    for line in summary.lines():
        log(f"[demo] {line}")
    if summary.episodes_resumed and not summary.episodes_written:
        result.resumed.append("forge")
    result.dataset = {
        "episodes": len(refs),
        "samples": summary.samples + _existing_samples(dataset_dir, summary),
        "expert_failures": failed,
    }
    if result.dataset["samples"] == 0:
        raise InputError(f"{dataset_dir}: forging produced no samples; nothing to train on")
    val_dir = None
    if cfg.val_episodes:
        val_dir = out / "dataset_val"
        val_refs = discover(val_episodes_dir, source="demo_sim")
        run_forge(val_refs, val_dir, forge_cfg, workers=cfg.workers, progress=bars)
    _stage(timings, "forge", start, log)

    # 3. train
    start = time.perf_counter()
    checkpoint = _train(cfg, dataset_dir, val_dir, out / "run", result, log)
    _stage(timings, "train", start, log)

    # 4. predict + execute on unseen layouts, with the reference policies on the same seeds
    start = time.perf_counter()
    import torch

    from tracegen.model import TraceGen

    torch.set_num_threads(max(1, os.cpu_count() or 1))
    model = TraceGen.from_pretrained(checkpoint)
    model.eval()
    baselines = None
    if {"mean_trace", "nearest"} & set(cfg.baselines):
        from tracegen.bench.baselines import TrainingSetBaselines
        from tracegen.train.config import DataConfig
        from tracegen.train.datasets import open_datasets

        data = DataConfig(
            paths=(str(dataset_dir),), val_fraction=0.0, image_size=model.config.rgb_primary.image_size
        )
        baselines = TrainingSetBaselines.fit(open_datasets(data, model.config.trace).train)
    examples = _evaluate(cfg, model, sim_cfg, result, log, baselines)
    _stage(timings, "evaluate", start, log)

    # 5. report
    result.verdict = _verdict(result.rows, cfg.train_episodes)
    result.report = _write_report(out, cfg, result, examples)
    log("")
    log(result.table())
    log("")
    log(result.verdict)
    log(f"[demo] report: {result.report}")
    atomic_write_text(out / "results.json", json.dumps(_jsonable(result), indent=1) + "\n")
    return result


def _existing_samples(dataset_dir: Path, summary: Any) -> int:
    """Samples already in a resumed dataset (its card counts them)."""
    if not summary.episodes_resumed:
        return 0
    card = json.loads((dataset_dir / "dataset.json").read_text())
    return int(card.get("counts", {}).get("samples", 0)) - summary.samples


def _train(
    cfg: DemoConfig, dataset_dir: Path, val_dir: Path | None, run_dir: Path, result: DemoResult, log
) -> Path:
    from tracegen.train.config import load_train_config
    from tracegen.train.trainer import train

    final = run_dir / "final"
    if (final / "model.safetensors").is_file() and (run_dir / "demo_done.json").is_file():
        result.training = json.loads((run_dir / "demo_done.json").read_text())
        result.resumed.append("train")
        log(f"[demo] reusing the trained checkpoint {final}")
        return final
    overrides = [
        f"data.paths=[{str(dataset_dir)!r}]",
        f"steps={cfg.train_steps}",
        f"batch_size={cfg.batch_size}",
        f"schedule.warmup_steps={max(1, min(100, cfg.train_steps // 10))}",
        f"val.every={cfg.val_every}",
        *cfg.train_overrides,
    ]
    if val_dir is not None:
        overrides.append(f"data.val_paths=[{str(val_dir)!r}]")
    else:
        overrides += ["data.val_fraction=0.0"]
    if cfg.model_overrides:
        overrides.append(f"model_overrides={list(cfg.model_overrides)}")
    train_cfg = load_train_config("tiny", overrides)
    log(f"[demo] training the tiny model for {cfg.train_steps} steps (batch {cfg.batch_size})")
    res = train(train_cfg, run_dir)
    if res.final_dir is None:
        raise InputError(f"{run_dir}: training finished without a final checkpoint")
    result.training = {
        "steps": res.step,
        "train_loss": res.train_loss,
        "samples_per_s": res.samples_per_s,
        "validation": res.last_val,
        "checkpoint": str(res.final_dir),
    }
    atomic_write_text(run_dir / "demo_done.json", json.dumps(_jsonable(result.training), indent=1))
    return Path(res.final_dir)


def _evaluate(
    cfg: DemoConfig, model: Any, sim_cfg: Any, result: DemoResult, log, baselines: Any = None
) -> list[dict[str, Any]]:
    from tracegen.bench.baselines import BaselinePredictor
    from tracegen.control.policy import ExpertTracePredictor, ModelPredictor, PolicyConfig, TracePolicy
    from tracegen.sim.eval import evaluate

    policy_cfg = PolicyConfig(replan_every_frames=cfg.replan_every_frames)
    examples: list[dict[str, Any]] = []
    for task in cfg.tasks:
        made: dict[str, list[TracePolicy]] = {"tracegen": [], "gt_trace": []}

        def model_policy(made=made) -> TracePolicy:
            predictor = ModelPredictor(
                model, cfg.samples, cfg.steps, cfg.sampler, guidance=None, seed=0, track_only=cfg.track_only
            )
            made["tracegen"].append(TracePolicy(predictor, policy_cfg, name="tracegen"))
            return made["tracegen"][-1]

        def gt_policy(made=made) -> TracePolicy:
            made["gt_trace"].append(TracePolicy(ExpertTracePredictor(), policy_cfg, name="gt_trace"))
            return made["gt_trace"][-1]

        def baseline_policy(kind: str):
            grid = model.config.trace.grid_size
            return lambda: TracePolicy(BaselinePredictor(baselines, kind, grid), policy_cfg, name=kind)

        factories: list[tuple[str, Any]] = [("tracegen", model_policy)]
        for name in cfg.baselines:
            if name == "gt_trace":
                factories.append((name, gt_policy))
            elif name in ("mean_trace", "nearest"):
                factories.append((name, baseline_policy(name)))
            else:
                factories.append((name, name))
        for name, factory in factories:
            ev = evaluate(
                task, factory, cfg.eval_episodes, cfg.eval_seed, sim_cfg, progress=sys.stderr.isatty()
            )
            lo, hi = ev.interval
            result.rows.append(
                {
                    "task": task,
                    "policy": name,
                    "successes": int(sum(ev.successes)),
                    "episodes": len(ev.successes),
                    "rate": ev.rate,
                    "wilson95": [lo, hi],
                    "per_episode": [bool(s) for s in ev.successes],
                }
            )
            log(f"[demo] {task:<8} {name:<10} {int(sum(ev.successes))}/{len(ev.successes)}")
        for i, (pol, gt) in enumerate(
            zip(made["tracegen"], made["gt_trace"] or [None] * len(made["tracegen"]), strict=False)
        ):
            if i >= cfg.overlays_per_task or not pol.history:
                break
            examples.append(
                {
                    "task": task,
                    "seed": cfg.eval_seed + i,
                    "observation": pol.history[0]["observation"],
                    "predicted": pol.history[0]["trace"],
                    "report": pol.history[0]["plan"].report,
                    "ground_truth": gt.history[0]["trace"] if gt is not None and gt.history else None,
                    "success": result.rows[-len(factories)]["per_episode"][i],
                }
            )
    return examples


def _verdict(rows: list[dict[str, Any]], train_episodes: int = 0) -> str:
    """One honest paragraph computed from the table (``train_episodes`` per task, for the wording)."""
    by = {(r["task"], r["policy"]): r for r in rows}
    tasks = sorted({r["task"] for r in rows})
    model = [by[(t, "tracegen")]["rate"] for t in tasks]
    mean_model = sum(model) / len(model)
    parts = [f"TraceGen (tiny, trained here) succeeds on {mean_model:.0%} of unseen episodes on average"]
    if all((t, "expert") in by for t in tasks):
        mean_expert = sum(by[(t, "expert")]["rate"] for t in tasks) / len(tasks)
        parts.append(f"against {mean_expert:.0%} for the scripted expert")
    if all((t, "gt_trace") in by for t in tasks):
        mean_gt = sum(by[(t, "gt_trace")]["rate"] for t in tasks) / len(tasks)
        parts.append(f"and {mean_gt:.0%} for ground-truth traces executed by the same controller")
    text = ", ".join(parts) + "."
    learned = [p for p in ("no_motion", "mean_trace", "nearest") if all((t, p) in by for t in tasks)]
    if learned:
        best = {t: max(by[(t, p)]["rate"] for p in learned) for t in tasks}
        beats = [t for t, m in zip(tasks, model, strict=True) if m > best[t]]
        names = ", ".join(learned)
        text += f" It beats the best of the {names} baselines on {len(beats)} of {len(tasks)} task(s)"
        text += f" ({', '.join(beats)})." if beats else "."
    failing = [t for t, m in zip(tasks, model, strict=True) if m < 0.5]
    data = f"{train_episodes} simulated episodes per task" if train_episodes else "a few simulated episodes"
    if len(failing) == len(tasks):
        text += (
            f" The tiny demo model FAILS MOST TASKS: with {data} and minutes of CPU training it does not "
            "yet predict traces the controller can use; the gap to the ground-truth row is the model's, "
            "not the controller's. Train longer / on more data (see docs/control.md) for real numbers."
        )
    elif failing:
        text += f" It fails most episodes of: {', '.join(failing)}."
    else:
        text += " It solves every task in at least half of the episodes."
    return text


def _write_report(out: Path, cfg: DemoConfig, result: DemoResult, examples: list[dict[str, Any]]) -> Path:
    from tracegen.viz import render_overlay
    from tracegen.viz.overlay import save_png

    pictures = out / "overlays"
    pictures.mkdir(exist_ok=True)
    lines = [
        "# tracegen demo: simulate -> forge -> train -> predict -> execute",
        "",
        f"Tasks: {', '.join(cfg.tasks)}; {cfg.train_episodes} training episodes per task (seeds "
        f"{cfg.train_seed}..), {cfg.eval_episodes} unseen evaluation episodes per task "
        f"(seeds {cfg.eval_seed}..).",
        f"Dataset: {result.dataset.get('samples', 0)} forged triplets from "
        f"{result.dataset.get('episodes', 0)} episodes. "
        f"Training: {result.training.get('steps')} steps of the tiny model "
        f"(final train loss {_fmt(result.training.get('train_loss'))}).",
        "",
        "## Success (Wilson 95 % interval)",
        "",
        "| task | policy | success | rate | Wilson 95 % |",
        "|---|---|---|---|---|",
    ]
    for r in result.rows:
        lo, hi = r["wilson95"]
        count = f"{r['successes']}/{r['episodes']}"
        lines.append(f"| {r['task']} | {r['policy']} | {count} | {r['rate']:.2f} | [{lo:.2f}, {hi:.2f}] |")
    lines += [
        "",
        "Policies: `tracegen` = the model trained above, its trace executed by `tracegen.control`; "
        "`expert` = the scripted expert (privileged); `gt_trace` = the exact ground-truth trace of the "
        "expert's episode executed by the same controller (isolates control from prediction); "
        "`no_motion` = does nothing; `mean_trace` / `nearest` = the training set's mean trace / the trace "
        "of the training image nearest to the observation, executed by the same controller.",
        "",
        f"**Verdict.** {result.verdict}",
        "",
        *_training_section(out, result),
        "## Stage timings",
        "",
        "| stage | seconds |",
        "|---|---|",
        *[f"| {k} | {v:.1f} |" for k, v in result.timings_s.items()],
        "",
        *(
            [f"Reused from an earlier run in this folder (not timed here): {', '.join(result.resumed)}.", ""]
            if result.resumed
            else []
        ),
        "## Predicted (left) and ground-truth (right) traces on unseen layouts",
        "",
    ]
    for i, ex in enumerate(examples):
        obs = ex["observation"]
        name = f"{ex['task']}_{ex['seed']}"
        save_png(pictures / f"{name}_pred.png", render_overlay(obs.rgb, ex["predicted"], title="predicted"))
        cells = f"![predicted](overlays/{name}_pred.png)"
        if ex["ground_truth"] is not None:
            save_png(
                pictures / f"{name}_gt.png", render_overlay(obs.rgb, ex["ground_truth"], title="ground truth")
            )
            cells += f" ![ground truth](overlays/{name}_gt.png)"
        rep = ex["report"]
        lines += [
            f"### {ex['task']}, seed {ex['seed']}: {'success' if ex['success'] else 'failure'}",
            "",
            f"*{obs.instruction}*",
            "",
            cells,
            "",
            f"Execution: {rep['selection']} selection ({rep['selected_points']} points), path "
            f"{rep['path_length_m']:.3f} m over {rep['duration_s']:.1f} s, "
            f"{rep['unreachable_samples']} unreachable sample(s), gripper events: "
            f"{', '.join(e['action'] for e in rep['gripper_events']) or 'none'}.",
            "",
        ]
        if i + 1 >= len(examples):
            break
    path = out / "report.md"
    atomic_write_text(path, "\n".join(lines) + "\n")
    return path


def _training_section(out: Path, result: DemoResult) -> list[str]:
    """Training curves and the last held-out metrics beside the baselines (report lines)."""
    from tracegen.viz.training import save_training_curves

    run_dir = out / "run"
    lines = ["## Training", ""]
    if (run_dir / "log.jsonl").is_file():
        save_training_curves(run_dir, out / "training_curves.png")
        lines += ["![training curves](training_curves.png)", ""]
    val = result.training.get("validation") or {}
    if val:
        lines += [
            "Held-out validation layouts (own seeds), px at 256, last validation:",
            "",
            "| predictor | moving-point ADE | moving-point FDE | ADE (all points) |",
            "|---|---|---|---|",
            f"| TraceGen | {_fmt(val.get('ade_px_moving'))} | {_fmt(val.get('fde_px_moving'))} | "
            f"{_fmt(val.get('ade_px'))} |",
        ]
        for key in ("zero_motion", "mean_trace", "nearest"):
            if f"{key}_ade_px_moving" in val:
                cells = [_fmt(val.get(f"{key}_{m}")) for m in ("ade_px_moving", "fde_px_moving", "ade_px")]
                lines.append(f"| {key} | " + " | ".join(cells) + " |")
        lines += [
            "",
            f"Static-point drift {_fmt(val.get('static_drift_px'))} px; conditioning sensitivity "
            f"{_fmt(val.get('sensitivity_px'))} px (the ground truth's: "
            f"{_fmt(val.get('gt_sensitivity_px'))} px).",
            "",
        ]
    return lines


def _fmt(value: Any) -> str:
    return "n/a" if value is None else f"{value:.4g}"


def _jsonable(result: DemoResult) -> dict[str, Any]:
    def clean(v: Any) -> Any:
        if isinstance(v, dict):
            return {str(k): clean(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [clean(x) for x in v]
        if isinstance(v, Path):
            return str(v)
        if hasattr(v, "item"):
            return v.item()
        return v

    if isinstance(result, DemoResult):
        return clean({**result.__dict__})
    return clean(result)


demo_config = resolve_config
"""The older name of :func:`resolve_config` (every part's preset resolver has that one name)."""

__all__ = ["DEMO_PRESETS", "DemoConfig", "DemoResult", "demo_config", "resolve_config", "run_demo"]
