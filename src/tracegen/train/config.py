"""Typed configs of training and warm-up, with named presets (``tiny``, ``paper``, ``warmup``, ...).

Every number the trainer uses lives here; the CLI only overrides fields (``optim.lr=1e-4``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar, Literal

from tracegen import config as config_lib
from tracegen.errors import ConfigError

DEFAULT_INSTRUCTION = "Move the robot gripper or the human hand to solve the task."


@dataclass(frozen=True)
class FilterConfig:
    """The paper's sample filtering, made explicit (every rejected sample is counted by reason).

    min_valid_steps: keep a sample only if it has at least this many valid steps (the authors' code keeps
        ``valid_steps > 3``).
    min_point_motion: keep it only if at least one point moves this much: summed |du| + |dv| + |dz| / z
        over the valid steps, in image fractions (the authors' ``movement_bool`` threshold, 0.1, counts
        u and v only, which drops windows whose motion is mostly in depth; see ``filter_reason``).
    """

    min_valid_steps: int = 4
    min_point_motion: float = 0.1


@dataclass(frozen=True)
class AugmentConfig:
    """Augmentations that keep the trace consistent with the image.

    hflip_prob: probability of a horizontal flip; the trace is mirrored (u -> (W-1)/W - u, grid columns
        reversed so step 0 stays the canonical query grid), K's principal point mirrored, and the words
        "left"/"right" swapped in the instruction when ``swap_left_right`` is set.
    shift_cells: largest shift of the image, in whole query-grid cells (about 1/19 of its side), drawn
        uniformly per axis from [-shift_cells, shift_cells]: the trace moves with it (grid point (r, c) takes
        the trace of (r - dy, c - dx), so step 0 stays the canonical grid; points coming in from the border
        are invisible), the end-effector track too, and K's principal point by the same pixels (an exact
        pinhole image of the same scene, with a border of repeated pixels and missing depth).
    brightness / contrast / saturation: colour-jitter strengths (factor drawn from [1-s, 1+s]); the trace is
        unchanged. Shifts and colour jitter are disabled automatically when a feature cache stores image
        features (each changed image would be a new cache entry).
    """

    hflip_prob: float = 0.0
    swap_left_right: bool = True
    shift_cells: int = 0
    brightness: float = 0.0
    contrast: float = 0.0
    saturation: float = 0.0

    @property
    def color_jitter(self) -> bool:
        return max(self.brightness, self.contrast, self.saturation) > 0


@dataclass(frozen=True)
class DataConfig:
    """Where samples come from and how they are prepared.

    paths: forged dataset directories (``dataset.json`` + Parquet shards) or roots of the authors' released
        layout (episode folders with ``images/``, ``samples/*.npz``, ``three_instructions.json``).
    weights: one mixing weight per path (empty: every usable sample equally likely).
    source_weights: extra weights by the ``source`` column of forged rows (``{"ssv2": 0.5}``), relative within
        a path.
    val_paths: separate validation datasets; when given, no split of ``paths`` is made.
    val_fraction: share of episodes held out for validation (split by a stable hash of the episode id).
    split_salt: changes which episodes land in validation.
    image_size: square side in pixels the image and depth are resized to (aspect not kept; traces are in
        image fractions so they are unaffected).
    on_corrupt: "error" stops at the first unreadable shard (named); "skip" reports it and goes on.
    normalization_samples: training samples (evenly spaced) that a model with ``flow.normalization =
        "data"`` fits its target scale on, once, before the first step of a run from scratch.
    streaming: train from :mod:`tracegen.train.streaming` (forged Parquet row groups read one at a time,
        split over ranks x loader workers, memory flat in the corpus size) instead of the in-memory reader;
        ``paths`` may then be filesystem URIs. Validation then needs ``val_paths`` or ``val_fraction = 0``
        (a streamed corpus is not split by episode); normalisation and baselines fit on the first streamed
        samples of a fixed unaugmented epoch.
    shuffle_buffer: rows each loader worker holds to shuffle within its share (with ``streaming``).
    """

    paths: tuple[str, ...] = ()
    weights: tuple[float, ...] = ()
    source_weights: dict[str, float] = field(default_factory=dict)
    val_paths: tuple[str, ...] = ()
    val_fraction: float = 0.05
    split_salt: str = "tracegen"
    image_size: int = 256
    default_instruction: str = DEFAULT_INSTRUCTION
    filter: FilterConfig = field(default_factory=FilterConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    num_workers: int = 0
    max_cached_shards: int = 8
    on_corrupt: Literal["error", "skip"] = "error"
    normalization_samples: int = 512
    streaming: bool = False
    shuffle_buffer: int = 256
    RANGES: ClassVar[dict[str, str]] = {"*": "nonnegative", "image_size": "positive"}  # checked at load


@dataclass(frozen=True)
class OptimConfig:
    """AdamW. Weight decay is not applied to biases, norms and embeddings-like 1-D tensors.

    lr_scales: (glob, factor) pairs: parameters whose names match train at ``factor x lr`` (the first
    matching glob counts), e.g. ``(("goal_net.*", 10.0),)`` in the warm-up preset.
    """

    lr: float = 2e-4
    weight_decay: float = 0.05
    betas: tuple[float, float] = (0.9, 0.999)
    eps: float = 1e-8
    grad_clip: float = 1.0
    lr_scales: tuple[tuple[str, float], ...] = ()
    RANGES: ClassVar[dict[str, str]] = {"*": "nonnegative", "lr": "positive", "betas": "fraction"}

    def __post_init__(self) -> None:
        for pair in self.lr_scales:
            ok = len(pair) == 2 and isinstance(pair[0], str) and isinstance(pair[1], (int, float))
            if not ok or not float(pair[1]) > 0:
                raise ConfigError(
                    f"optim.lr_scales: expected (glob, factor > 0) pairs, got {list(self.lr_scales)}"
                )


@dataclass(frozen=True)
class ScheduleConfig:
    """Linear warm-up from ``warmup_start`` x lr to lr, then cosine decay to ``final_ratio`` x lr."""

    warmup_steps: int = 100
    warmup_start: float = 0.1
    final_ratio: float = 0.01


@dataclass(frozen=True)
class ValConfig:
    """Periodic validation: flow-matching loss plus ADE/FDE of sampled absolute traces.

    every: steps between validations (0: only at the end). max_batches: 0 = the whole validation set.
    num_samples / steps / solver / guidance_scale: how traces are sampled for the metrics.
    best_metric: the metric whose minimum selects the ``best`` checkpoint.
    baselines: also score the mean-trace and nearest-neighbour baselines fitted on (up to
        ``baseline_samples`` of) the training set (``<baseline>_<metric>``; zero motion always).
    sensitivity: sample each batch a second time with the images swapped between samples and report
        the mean change (``sensitivity_px``) beside the ground truth's (``gt_sensitivity_px``).
    """

    every: int = 200
    max_batches: int = 0
    batch_size: int = 8
    num_samples: int = 1
    steps: int = 10
    solver: Literal["euler", "heun"] = "euler"
    guidance_scale: float = 1.0
    best_metric: str = "ade_px"
    moving_threshold_px: float = 5.0
    baselines: bool = True
    baseline_samples: int = 2000
    sensitivity: bool = True


END_EFFECTOR_PARAMETERS = ("text.*", "goal_net.*", "ee_head.*")
"""What ``objective="end_effector"`` trains by default: the trainable text head, the goal net and the
end-effector head (the only parameters its loss reaches)."""

END_EFFECTOR_WARMUP_MODEL = ("fusion.ee_end_at_goal=true", "fusion.goal_noise=0.0")
"""Model settings of an end-effector warm-up (``tracegen warmup --adapt end-effector``, the bench's FR3
warm-ups): the head's track ends on the goal place it is given, and it is taught on the demonstrations'
exact places (the teacher's noise was for the decoder, which this objective does not train; with it the
head stopped short and underfit its few windows: docs/training.md, "Twelfth round")."""

END_EFFECTOR_WARMUP_STEPS = 1200
"""Steps of an end-effector warm-up (~1/6 of the whole loss's CPU per step: 1200 of them cost less than
300 whole-loss steps and gave 60-65 % against 50 % on the bench's 5-demo data)."""


@dataclass(frozen=True)
class TrainConfig:
    """Everything one training (or warm-up) run needs.

    model: a model preset name or config file (used when training from scratch).
    model_overrides: ``key=value`` overrides of the model config.
    init_from: None / "scratch" (random init) or a checkpoint directory to start from (warm-up).
    steps: optimiser steps. batch_size: samples per process per micro-batch.
    grad_accum: micro-batches per optimiser step.
    precision: "auto" (bf16 autocast where the device runs bf16 natively: CPU AMX or AVX512-BF16, GPUs;
        fp32 elsewhere, where emulated bf16 is tens of times slower), "bf16" (always) or "fp32".
    ema_decay: EMA of trainable weights (0 disables); the EMA weights are what ``model.safetensors`` holds.
    train_only: glob patterns of parameter names to train (empty: all of ``model.trainable_parameters()``).
    train_last_blocks: also train the last K blocks of the model's longest block list (with ``train_only``).
    freeze: glob patterns of parameter names to freeze on top of that.
    objective: ``trace`` (the model's whole loss: the flow-matching trace plus every head) or
        ``end_effector`` (only the goal net's and the end-effector head's losses, without the visual
        streams or the decoder: what the controller follows, several times faster per step; the trace
        itself is left as it was). With ``end_effector`` and no ``train_only``, the run trains
        ``END_EFFECTOR_PARAMETERS``. Validation still reports the trace's loss and metrics, which this
        objective does not change: ``best`` is then no better than ``final``.
    feature_cache: directory of the on-disk frozen-feature cache (None: run the frozen encoders every step).
    find_unused_parameters: DDP's option; False (faster: no graph walk each step) needs every trained
        parameter to take part in the loss, checked once at the start (one clear error otherwise).
    flush_denormal: on CPU, flush subnormal floats to zero for the run (``torch.set_flush_denormal``):
        softmax maps over many cells (keypoints, end points) underflow into subnormals, and one step of
        ``tiny`` with the end-point head measured 5-7 s with them against 1.3-1.5 s without.
    """

    model: str = "tiny"
    model_overrides: tuple[str, ...] = ()
    init_from: str | None = None
    data: DataConfig = field(default_factory=DataConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    schedule: ScheduleConfig = field(default_factory=ScheduleConfig)
    val: ValConfig = field(default_factory=ValConfig)
    steps: int = 1000
    batch_size: int = 8
    grad_accum: int = 1
    precision: Literal["auto", "bf16", "fp32"] = "auto"
    ema_decay: float = 0.999
    seed: int = 0
    train_only: tuple[str, ...] = ()
    train_last_blocks: int = 0
    freeze: tuple[str, ...] = ()
    objective: Literal["trace", "end_effector"] = "trace"
    feature_cache: str | None = None
    flush_denormal: bool = True
    save_every: int = 500
    keep_last: int = 2
    log_every: int = 10
    progress: bool = True
    tensorboard: bool = False
    wandb: bool = False
    wandb_project: str = "tracegen"
    find_unused_parameters: bool = False
    device: str = "auto"
    RANGES: ClassVar[dict[str, str]] = {"*": "nonnegative", "steps": "positive", "batch_size": "positive"}

    def __post_init__(self) -> None:
        positive = {"steps": self.steps, "batch_size": self.batch_size, "grad_accum": self.grad_accum}
        for name, value in positive.items():
            if value < 1:
                raise ConfigError(f"train.{name}: expected >= 1, got {value}")
        if not 0 <= self.ema_decay < 1:
            raise ConfigError(f"train.ema_decay: expected in [0, 1), got {self.ema_decay}")
        if self.data.weights and len(self.data.weights) != len(self.data.paths):
            raise ConfigError(
                f"train.data.weights: {len(self.data.weights)} weight(s) for {len(self.data.paths)} path(s)"
            )
        if any(w < 0 for w in self.data.weights) or any(w < 0 for w in self.data.source_weights.values()):
            raise ConfigError("train.data: mixing weights must be >= 0")
        if not 0 <= self.data.val_fraction < 1:
            raise ConfigError(f"train.data.val_fraction: expected in [0, 1), got {self.data.val_fraction}")
        if self.schedule.warmup_steps < 0 or not 0 <= self.schedule.final_ratio <= 1:
            raise ConfigError("train.schedule: warmup_steps must be >= 0 and final_ratio in [0, 1]")
        if self.data.streaming:
            check_streaming(self.data)
        if self.objective not in ("trace", "end_effector"):
            raise ConfigError(f"train.objective: expected 'trace' or 'end_effector', got {self.objective!r}")


def check_streaming(data: DataConfig) -> None:
    """Refuse ``data.streaming`` combined with what the streaming reader cannot do (one line, keys named)."""
    if data.val_fraction > 0 and not data.val_paths:
        raise ConfigError(
            "train.data.streaming: a streamed corpus is not split by episode; give data.val_paths "
            f"(--val-data) or set data.val_fraction=0 (got {data.val_fraction})"
        )
    if data.on_corrupt != "error":
        raise ConfigError("train.data.streaming: data.on_corrupt=skip is not supported (use error)")


def _tiny() -> TrainConfig:
    """The offline ``tiny`` model at lr 1e-3 (what benchmarks/learning_ablation.py trains with)."""
    return TrainConfig(
        model="tiny", steps=2000, batch_size=8, optim=OptimConfig(lr=1e-3), val=ValConfig(every=250)
    )


def _paper() -> TrainConfig:
    """The authors' recipe with their bugs fixed: lr 1.5e-4 (README), batch 32, warm-up 100 + cosine."""
    return TrainConfig(
        model="paper",
        steps=200_000,
        batch_size=32,
        optim=OptimConfig(lr=1.5e-4),
        schedule=ScheduleConfig(warmup_steps=1000),
        data=DataConfig(image_size=384, val_fraction=0.01),
        val=ValConfig(every=5000, max_batches=50),
        save_every=5000,
    )


def _warmup() -> TrainConfig:
    """Few-shot warm-up: a short schedule, lower lr, light EMA, every sample trained on; horizontal flips
    (mirrored layouts double the few demonstrations) and the goal net and the end-effector head at 10x the
    lr (the goal net's heatmap loss alone trains it: at 1e-4 it stayed 21 px off on unseen layouts after
    100 steps, alone at 1e-3 9-12 px, ``benchmarks/goal_net_fit.py``; at 1e-4 the end-effector head's own
    track error on unseen layouts, given the true places, stayed at 14 px ADE, at 1e-3 8 px,
    ``benchmarks/goal_diagnostics.py``; docs/training.md)."""
    return TrainConfig(
        model="tiny",
        steps=300,
        batch_size=8,
        optim=OptimConfig(lr=1e-4, weight_decay=0.01, lr_scales=(("goal_net.*", 10.0), ("ee_head.*", 10.0))),
        schedule=ScheduleConfig(warmup_steps=20),
        ema_decay=0.99,
        data=DataConfig(
            val_fraction=0.0,
            augment=AugmentConfig(hflip_prob=0.5, brightness=0.2, contrast=0.2, saturation=0.2),
        ),
        val=ValConfig(every=100),
        save_every=100,
        keep_last=1,
        log_every=10,
    )


PRESETS = {"tiny": _tiny, "paper": _paper, "warmup": _warmup}


def resolve_config(
    name_or_path: str | Path = "tiny", overrides: tuple[str, ...] | list[str] = ()
) -> TrainConfig:
    """A training preset (``tiny``, ``paper``, ``warmup``) or a YAML file, then ``key=value`` overrides."""
    return config_lib.resolve(TrainConfig, PRESETS, name_or_path, list(overrides))


load_train_config = resolve_config
"""The older name of :func:`resolve_config` (every part's preset resolver has that one name)."""
