"""What ``tracegen bench`` runs: one frozen config, three budgets (``smoke``, ``quick``, ``full``).

Every count, step number and size of the benchmark lives here; the stages and experiments read them
from :class:`BenchConfig` and nowhere else. ``resolve_config(budget, overrides)`` resolves a budget (or a
YAML file) and ``key=value`` overrides with :func:`tracegen.config.resolve`.

Seeds: evaluation rollouts use ``eval_seed ..`` (layouts the human -> robot split keeps its FR3 warm-up
demonstrations away from: ``split_eval_seeds``), the corpus its own plan seed, the sorting warm-up
demonstrations ``sorting_seed ..``, TraceForge's accuracy episodes ``forge_seed ..``; training runs one
run per entry of ``train_seeds``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from tracegen.config import resolve
from tracegen.demo import DEMO_FORGE, DEMO_RENDER, SMOKE_MODEL
from tracegen.errors import ConfigError
from tracegen.train.config import END_EFFECTOR_WARMUP_MODEL, END_EFFECTOR_WARMUP_STEPS

EXPERIMENTS = ("warmup", "human", "ablation", "sorting", "forge", "speed")
EVAL_TASKS = ("block", "ball", "brush", "clothes")
REFERENCES = ("expert", "gt_trace", "no_motion")
PRETRAIN_SOURCES = ("none", "hand", "robots", "full")
INITS = ("pretrained", "scratch")
OBJECTIVES = ("trace", "end_effector")


@dataclass(frozen=True)
class BenchConfig:
    """Counts and settings of every stage (see the module docstring for seeds).

    tasks: evaluation tasks of the warm-up, human and ablation experiments.  rollouts: closed-loop
        episodes per task and condition (and per training seed).  demo_counts: FR3 warm-up demonstrations
        per task (paper Table 1: 5 and 15).  human_videos: hand-stand-in videos per task (§5.3).
    corpus_episodes / corpus_preset / corpus_overrides: the cross-embodiment pretraining corpus.
    sim_overrides / forge_overrides: the sim preset ``default`` and forge preset ``default`` overridden.
    pretrain_steps / warmup_steps / batch_size / train_overrides / model_overrides: the ``tiny`` preset
        (and the ``warmup`` preset for warm-ups) overridden; ``model_overrides`` of the architecture.
    warmup_overrides: overrides of the warm-up runs only (after ``train_overrides``), e.g.
        ``optim.lr=3e-4``: the pretraining stages keep their keys and stay cached.
    robot_objective / robot_warmup_steps / robot_model_overrides: warm-ups on FR3 demonstrations (the
        warm-up, ablation and sorting experiments; their episodes log the end-effector) train this
        objective for these steps with these model settings (``end_effector``: only the goal net and the
        end-effector head, which give the track the controller follows, at ~1/6 of the CPU per step;
        ``trace``: the whole loss for ``warmup_steps``). The human -> robot warm-up (hand videos carry no
        end-effector track) always trains the whole loss for ``warmup_steps``.
    samples / steps / sampler: trace prediction (samples per observation, solver steps).
    sorting_demos / sorting_rollouts: the 4-step sort (paper Table 3).
    forge_episodes: simulated FR3 block episodes per camera kind (fixed, handheld) for TraceForge's
        end-point error.  speed_predictions: timed predictions.  overlays: overlay pictures per experiment.
    """

    tasks: tuple[str, ...] = EVAL_TASKS
    rollouts: int = 10
    eval_seed: int = 0
    split_eval_seeds: int = 1000
    demo_counts: tuple[int, ...] = (5, 15)
    human_videos: int = 5
    corpus_episodes: int = 200
    corpus_preset: str = "default"
    corpus_overrides: tuple[str, ...] = ()
    sim_overrides: tuple[str, ...] = DEMO_RENDER
    forge_overrides: tuple[str, ...] = DEMO_FORGE
    pretrain_steps: int = 400
    warmup_steps: int = 300
    batch_size: int = 8
    train_overrides: tuple[str, ...] = ("save_every=250",)
    model_overrides: tuple[str, ...] = ()
    warmup_overrides: tuple[str, ...] = ()
    robot_objective: str = "end_effector"
    robot_warmup_steps: int = END_EFFECTOR_WARMUP_STEPS
    robot_model_overrides: tuple[str, ...] = END_EFFECTOR_WARMUP_MODEL
    train_seeds: tuple[int, ...] = (0,)
    samples: int = 4
    steps: int = 10
    sampler: str = "heun"
    references: tuple[str, ...] = REFERENCES
    sorting_demos: int = 5
    sorting_rollouts: int = 5
    sorting_seed: int = 10_000_000
    forge_episodes: int = 6
    forge_seed: int = 20_000_000
    speed_predictions: int = 10
    overlays: int = 2
    workers: int = 2

    def __post_init__(self) -> None:
        unknown = [t for t in self.tasks if t not in EVAL_TASKS]
        if not self.tasks or unknown:
            raise ConfigError(
                f"bench.tasks: expected evaluation tasks among {list(EVAL_TASKS)}, got {unknown}"
            )
        positive = ("rollouts", "corpus_episodes", "pretrain_steps", "warmup_steps", "batch_size", "samples")
        positive += ("steps", "sorting_demos", "sorting_rollouts", "forge_episodes", "speed_predictions")
        positive += ("workers", "human_videos", "robot_warmup_steps")
        bad = [name for name in positive if getattr(self, name) < 1]
        if bad:
            raise ConfigError(f"bench: {', '.join(bad)} must be >= 1")
        if not self.demo_counts or min(self.demo_counts) < 1:
            raise ConfigError(f"bench.demo_counts: expected counts >= 1, got {list(self.demo_counts)}")
        if not self.train_seeds:
            raise ConfigError("bench.train_seeds: name at least one seed")
        if self.eval_seed < 0 or self.eval_seed + self.rollouts > self.split_eval_seeds:
            raise ConfigError(
                f"bench: evaluation seeds {self.eval_seed}..{self.eval_seed + self.rollouts - 1} must lie in "
                f"[0, {self.split_eval_seeds}), the layouts the warm-up demonstrations are kept away from"
            )
        if self.robot_objective not in OBJECTIVES:
            raise ConfigError(
                f"bench.robot_objective: expected one of {list(OBJECTIVES)}, got {self.robot_objective!r}"
            )
        unknown_refs = set(self.references) - set(REFERENCES)
        if unknown_refs:
            raise ConfigError(f"bench.references: unknown {sorted(unknown_refs)} ({', '.join(REFERENCES)})")
        if self.overlays < 0:
            raise ConfigError("bench.overlays: must be >= 0")


def check_training_overrides(config: BenchConfig) -> None:
    """Resolve ``train_overrides`` on the ``tiny`` preset and, with ``warmup_overrides``, on the ``warmup``
    preset, so a misspelt key fails before any stage runs (not after the corpus and pretraining);
    raises ConfigError naming the key."""
    from tracegen.train.config import resolve_config as train_config

    train_config("tiny", list(config.train_overrides))
    train_config("warmup", [*config.train_overrides, *config.warmup_overrides])


def _smoke() -> BenchConfig:
    """Seconds to a few minutes: what the test and CI run (one task, one rollout, 64-px, 2-step models)."""
    return BenchConfig(
        tasks=("block",),
        rollouts=1,
        demo_counts=(1, 2),
        human_videos=1,
        corpus_episodes=3,
        corpus_preset="tiny",
        sim_overrides=("render.width=64", "render.height=64"),
        forge_overrides=(
            "sampling.max_side=64",
            "chunking.use_events=false",
            "chunking.by_motion=false",
            "tracking.query_stride=8",
            "tracking.max_queries_per_chunk=1",
        ),
        pretrain_steps=2,
        warmup_steps=2,
        robot_warmup_steps=2,
        batch_size=2,
        train_overrides=("save_every=100000", "progress=false", "log_every=1"),
        model_overrides=SMOKE_MODEL,
        samples=1,
        steps=2,
        sampler="euler",
        sorting_demos=1,
        sorting_rollouts=1,
        forge_episodes=1,
        speed_predictions=2,
        overlays=1,
        workers=1,
    )


def _quick() -> BenchConfig:
    """<= 20 min on the 2-core CPU: every experiment, block and ball, 2 rollouts, a minute of training
    per run (a check that the whole benchmark runs, not a result; 15-demo rows only in ``full``)."""
    return BenchConfig(
        tasks=("block", "ball"),
        rollouts=2,
        demo_counts=(5,),
        human_videos=5,
        corpus_episodes=20,
        pretrain_steps=30,
        warmup_steps=15,
        robot_warmup_steps=90,
        train_overrides=("save_every=100000", "log_every=5"),
        samples=2,
        steps=10,
        sorting_demos=2,
        sorting_rollouts=1,
        forge_episodes=1,
        speed_predictions=5,
        overlays=1,
    )


def _full() -> BenchConfig:
    """The paper's counts where the machine allows: 4 tasks, 10 rollouts per task and condition, 5 and
    15 demos, 400 pretraining steps, 1200 end-effector warm-up steps on FR3 demonstrations and 300
    whole-loss steps on hand videos (the ``warmup`` preset's own). On a 2-core AVX2 CPU in fp32:
    pretraining 11-26 min per source, a 1200-step end-effector warm-up ~10-14 min, a 300-step whole-loss
    warm-up ~13 min, a model rollout 6-22 s, depending on the load (docs/bench.md)."""
    return BenchConfig()


BUDGETS: dict[str, Callable[[], BenchConfig]] = {"smoke": _smoke, "quick": _quick, "full": _full}


def resolve_config(budget: str = "quick", overrides: tuple[str, ...] | list[str] = ()) -> BenchConfig:
    """A budget (``smoke``, ``quick``, ``full``) or YAML file, then ``key=value`` overrides."""
    return resolve(BenchConfig, BUDGETS, budget, list(overrides))


__all__ = [
    "BUDGETS",
    "EVAL_TASKS",
    "EXPERIMENTS",
    "INITS",
    "OBJECTIVES",
    "PRETRAIN_SOURCES",
    "REFERENCES",
    "BenchConfig",
    "resolve_config",
]
