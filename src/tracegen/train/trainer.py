"""The training loop: AdamW + warm-up/cosine, clipping, EMA, bf16 autocast, accumulation, DDP, exact resume.

``train(config, run_dir)`` is what ``tracegen train`` and ``tracegen warmup`` call. Under ``torchrun`` each
process trains one replica; gradients are all-reduced because the loss goes through the DDP wrapper's
``forward`` (the authors' code called ``.module`` and so never synchronised). Rank 0 alone writes
checkpoints and logs.

Determinism: the model's random draws (flow time, noise, condition dropout) are seeded per
(seed, step, micro-batch, rank), and each sample's instruction/augmentation per sampler draw, so resuming
from a checkpoint reproduces the uninterrupted run exactly.

Run directory::

    RUN/train_config.json  data_report.json  log.jsonl  train.csv  val.csv
    RUN/checkpoints/step-000500/   config.json, model.safetensors, training_state.safetensors,
                                   trainer_state.json
    RUN/best/                      the checkpoint with the lowest validation ``val.best_metric``
    RUN/final/                     the last step
"""

from __future__ import annotations

import contextlib
import dataclasses
import fnmatch
import json
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from tracegen.bench.baselines import BASELINES, TrainingSetBaselines
from tracegen.bench.heldout import ground_truth_change_px, prediction_change_px, swap_observations
from tracegen.bench.metrics import METRIC_KEYS, TraceErrorAccumulator
from tracegen.config import to_dict
from tracegen.devices import bf16_is_fast
from tracegen.errors import ConfigError, InputError
from tracegen.io import atomic_write_text
from tracegen.train import checkpoint as ckpt
from tracegen.train.config import END_EFFECTOR_PARAMETERS, TrainConfig
from tracegen.train.datasets import DataBundle, MixtureSampler, collate, draw_seed, open_datasets
from tracegen.train.distributed import (
    DistContext,
    all_reduce_sum,
    barrier,
    check_every_parameter_trains,
    finite_on_every_rank,
    init_from_env,
)
from tracegen.train.feature_cache import FeatureCache
from tracegen.train.run_log import RunLogger
from tracegen.train.schedule import EMA, make_scheduler
from tracegen.train.streaming import StreamBundle, open_streaming

BATCH_TENSOR_KEYS = ("image", "depth", "has_depth", "uvz", "valid", "visible", "K", "has_K", "image_wh")


class LossModule(nn.Module):
    """What DDP wraps: ``forward(batch, frozen)`` returns ``model.loss(batch, frozen=frozen)`` (with the
    run's ``objective`` unless it is the default ``trace``)."""

    def __init__(self, model: nn.Module, objective: str = "trace") -> None:
        super().__init__()
        self.model = model
        self.objective = objective

    def forward(self, batch: dict[str, Any], frozen: dict[str, torch.Tensor] | None = None) -> dict[str, Any]:
        if self.objective == "trace":
            return self.model.loss(batch, frozen=frozen)
        return self.model.loss(batch, frozen=frozen, objective=self.objective)


@dataclass
class TrainResult:
    """What a finished (or stopped) run produced."""

    run_dir: Path
    step: int
    final_dir: Path | None
    best_dir: Path | None
    best_metric: float | None
    last_val: dict[str, float] = field(default_factory=dict)
    history: list[dict[str, float]] = field(default_factory=list)
    train_loss: float | None = None
    samples_per_s: float | None = None


def longest_block_list(model: nn.Module) -> tuple[str, int]:
    """Name and length of the longest ``nn.ModuleList`` with trainable weights (the decoder's blocks;
    frozen encoders' layer lists are skipped)."""
    trainable = {id(p) for p in model.trainable_parameters()}
    best = ("", 0)
    for name, module in model.named_modules():
        if not name or not isinstance(module, nn.ModuleList) or len(module) < best[1]:
            continue
        if any(id(p) in trainable for p in module.parameters()):
            best = (name, len(module))
    return best


def select_trainable(
    model: nn.Module, train_only: tuple[str, ...], last_blocks: int, freeze: tuple[str, ...]
) -> dict[str, nn.Parameter]:
    """The parameters this run trains; every other parameter gets ``requires_grad = False``.

    Start from ``model.trainable_parameters()``; with ``train_only`` / ``last_blocks`` keep only names that
    match a glob or lie in the last ``last_blocks`` entries of the longest block list; then drop names
    matching a ``freeze`` glob.
    """
    base = {id(p) for p in model.trainable_parameters()}
    named = [(n, p) for n, p in model.named_parameters() if id(p) in base]
    chosen = dict(named)
    if train_only or last_blocks:
        prefixes: list[str] = []
        if last_blocks:
            blocks, count = longest_block_list(model)
            if count == 0:
                raise ConfigError("train_last_blocks: the model has no block list")
            prefixes = [f"{blocks}.{i}." for i in range(max(count - last_blocks, 0), count)]
        chosen = {
            n: p
            for n, p in named
            if any(fnmatch.fnmatchcase(n, pat) for pat in train_only)
            or any(n.startswith(x) for x in prefixes)
        }
    if freeze:
        chosen = {n: p for n, p in chosen.items() if not any(fnmatch.fnmatchcase(n, pat) for pat in freeze)}
    if not chosen:
        raise ConfigError(
            f"no parameter left to train (train_only={list(train_only)}, last_blocks={last_blocks}, "
            f"freeze={list(freeze)}); parameter names look like {[n for n, _ in named[:3]]}"
        )
    for _, p in named:
        p.requires_grad_(False)
    for p in chosen.values():
        p.requires_grad_(True)
    return chosen


def param_groups(
    trained: dict[str, nn.Parameter],
    weight_decay: float,
    lr: float,
    lr_scales: tuple[tuple[str, float], ...] = (),
) -> list[dict[str, Any]]:
    """Decay on matrices, none on biases / norms / tokens (tensors with < 2 dims or named *norm*/*token*).

    ``lr_scales``: (glob, factor) pairs; a parameter whose name matches a glob (the first that does)
    trains at ``factor x lr`` in groups of its own, after the unscaled groups (the schedule scales every
    group alike, so the factor holds all run long).
    """
    buckets: dict[float, tuple[list[nn.Parameter], list[nn.Parameter]]] = {1.0: ([], [])}
    for name, p in trained.items():
        scale = next((float(f) for pat, f in lr_scales if fnmatch.fnmatchcase(name, pat)), 1.0)
        decay, no_decay = buckets.setdefault(scale, ([], []))
        lowered = name.lower()
        if p.dim() < 2 or "norm" in lowered or "token" in lowered or "null_condition" in lowered:
            no_decay.append(p)
        else:
            decay.append(p)
    groups = []
    for scale, (decay, no_decay) in buckets.items():
        extra = {} if scale == 1.0 else {"lr": lr * scale}
        groups += [
            {"params": decay, "weight_decay": weight_decay, **extra},
            {"params": no_decay, "weight_decay": 0.0, **extra},
        ]
    return [g for g in groups if g["params"]]


def to_device(batch: dict[str, Any], device: torch.device) -> dict[str, Any]:
    return {
        k: (v.to(device, non_blocking=True) if isinstance(v, torch.Tensor) else v) for k, v in batch.items()
    }


def resolve_precision(precision: str, device: torch.device) -> str:
    """``bf16`` or ``fp32``: ``auto`` is bf16 where the device runs it natively
    (:func:`tracegen.devices.bf16_is_fast`), else fp32; the other two as given."""
    if precision == "auto":
        return "bf16" if bf16_is_fast(device) else "fp32"
    return precision


def autocast(device: torch.device, precision: str) -> contextlib.AbstractContextManager:
    """bf16 autocast for ``bf16`` (and ``auto`` where bf16 is native), nothing for ``fp32``."""
    if resolve_precision(precision, device) == "bf16":
        return torch.autocast(device.type, dtype=torch.bfloat16)
    return contextlib.nullcontext()


def default_model_factory(config: TrainConfig, init_from: str | None) -> nn.Module:
    """A ``TraceGen`` loaded from ``init_from`` (a checkpoint), else randomly initialised from
    ``config.model``: a preset name, a config file, or a checkpoint directory (its architecture only).
    ``config.model_overrides`` apply to the loaded config either way (on a checkpoint: settings that
    keep its tensors, e.g. ``fusion.goal_noise``)."""
    from tracegen.model import TraceGen, load_config

    overrides = list(config.model_overrides)
    if init_from and init_from != "scratch":
        return TraceGen.from_pretrained(init_from, overrides=overrides)
    if (Path(config.model) / "config.json").is_file():
        return TraceGen(TraceGen.from_pretrained(config.model, overrides=overrides).config)
    return TraceGen(load_config(config.model, overrides))


def resolve_image_size(config: TrainConfig, model: nn.Module) -> TrainConfig:
    """``data.image_size`` 0 means: the largest input size the model's image encoders use."""
    if config.data.image_size > 0:
        return config
    size = 256
    mcfg = getattr(model, "config", None)
    if mcfg is not None and hasattr(mcfg, "streams"):
        size = max(s.image_size for s in mcfg.streams().values())
    return dataclasses.replace(config, data=dataclasses.replace(config.data, image_size=int(size)))


def batch_images(batch: dict[str, Any]) -> dict[str, Any]:
    """The observation tensors of a batch on the CPU (what the baselines compare)."""
    return {k: batch[k].cpu() for k in ("image", "depth", "has_depth")}


def fit_normalization(dataset: Any, model_config: Any, max_samples: int) -> Any:
    """``model_config`` with ``trace.increment_scale`` fitted to the targets of up to ``max_samples``
    evenly spaced samples of ``dataset`` (:func:`tracegen.model.normalization.fit_target_scale`)."""
    from tracegen.model.normalization import fit_target_scale, raw_targets

    f = model_config.flow
    n = len(dataset)
    if n == 0:
        raise InputError("training data: no samples to fit the target normalisation on")
    picks = sorted({int(i) for i in np.linspace(0, n - 1, min(n, max_samples))})

    def pairs():
        for i in picks:
            item = dataset[i]
            yield raw_targets(
                item["uvz"][None].float(),
                item["valid"][None],
                item["visible"][None],
                item["has_depth"][None],
                f.target,
                f.mask_invisible,
                f.hold_end,
            )

    scale = fit_target_scale(pairs())
    return dataclasses.replace(
        model_config, trace=dataclasses.replace(model_config.trace, increment_scale=scale)
    )


@dataclass
class _LogWindow:
    """Loss and throughput since the last ``train`` log row: summed micro-batch losses, optimizer steps,
    samples, and the wall / CPU clocks (restarted after validation and checkpoints, which it excludes)."""

    loss: float = 0.0
    batches: int = 0
    steps: int = 0
    samples: int = 0
    grad_norm: torch.Tensor = field(default_factory=lambda: torch.zeros(()))
    start: float = field(default_factory=time.perf_counter)
    cpu_start: float = field(default_factory=time.process_time)

    def restart_clock(self) -> None:
        self.start, self.cpu_start = time.perf_counter(), time.process_time()


class Trainer:
    """One training run; see the module docstring. Use :func:`train` unless you need the pieces."""

    def __init__(
        self,
        config: TrainConfig,
        run_dir: str | Path,
        model: nn.Module | None = None,
        resume: str | Path | bool = False,
        ctx: DistContext | None = None,
        model_factory: Callable[[TrainConfig, str | None], nn.Module] | None = None,
        model_loader: Callable[[Path], nn.Module] | None = None,
        bundle: DataBundle | StreamBundle | None = None,
    ) -> None:
        self.ctx = ctx or init_from_env(config.device)
        self.run_dir = Path(run_dir)
        self.factory = model_factory or default_model_factory
        self.loader_fn = model_loader or (lambda path: self.factory(config, str(path)))
        self.resume_from: Path | None = None
        if resume:
            found = ckpt.latest_checkpoint(self.run_dir if resume is True else Path(resume))
            if found is None:
                raise InputError(
                    f"--resume: no checkpoint found in {self.run_dir if resume is True else resume}"
                )
            self.resume_from = found
        torch.manual_seed(config.seed)
        if self.resume_from is not None:
            model = self.loader_fn(self.resume_from)
        elif model is None:
            model = self.factory(config, config.init_from)
        self.model = model
        self.config = resolve_image_size(config, model)
        self.saved_model_config = getattr(model, "config", None)
        self.precision = resolve_precision(config.precision, self.ctx.device)
        if self.precision == "fp32" and getattr(self.saved_model_config, "autocast_bf16", False):
            # --precision fp32 means fp32 everywhere: also switch off the model's own bf16 autocast while
            # training (checkpoints keep the model's setting)
            model.config = dataclasses.replace(self.saved_model_config, autocast_bf16=False)
        self.log = RunLogger(
            self.run_dir,
            enabled=self.ctx.is_main,
            tensorboard=config.tensorboard,
            wandb=config.wandb,
            wandb_project=config.wandb_project,
            config=to_dict(self.config),
        )
        model.to(self.ctx.device)
        spec = model.config.trace
        self.bundle = bundle or self._open_data(spec)
        self.log.info(f"data: {self.bundle.summary()}")
        mcfg = getattr(model, "config", None)
        fresh = self.resume_from is None and config.init_from in (None, "", "scratch")
        if fresh and getattr(getattr(mcfg, "flow", None), "normalization", "fixed") == "data":
            n_fit = self.config.data.normalization_samples
            fitted = fit_normalization(self._fit_samples(n_fit), mcfg, n_fit)
            scale = fitted.trace.increment_scale
            model.config = fitted
            if self.saved_model_config is not None:
                self.saved_model_config = dataclasses.replace(self.saved_model_config, trace=fitted.trace)
            self.log.info(
                "target normalisation fitted on the training set: scale "
                + ", ".join(f"{v:.4g}" for v in scale)
                + f" (u/W, v/H, m; {mcfg.flow.target})"
            )
        self.cache: FeatureCache | None = None
        if self.config.feature_cache:
            example = collate([self._fit_samples(1)[0]])
            self.cache = FeatureCache.for_model(self.config.feature_cache, model, example)
            deps = ",".join(self.cache.depends_on) or "nothing"
            self.log.info(f"feature cache: {self.cache.dir} (frozen features depend on: {deps})")
            aug = self.config.data.augment
            if "image" in self.cache.depends_on and (aug.color_jitter or aug.shift_cells > 0):
                self.bundle.train.disable_image_augment = True
                self.log.info(
                    "feature cache: colour jitter and shifts off (the frozen image encoders would see them)"
                )
        # after the cache's encoder id, which fingerprints the model's own frozen part only
        train_only = config.train_only
        if config.objective == "end_effector" and not train_only and not config.train_last_blocks:
            train_only = END_EFFECTOR_PARAMETERS  # the only parameters its loss reaches
        self.trained = select_trainable(model, train_only, config.train_last_blocks, config.freeze)
        self.optimizer = torch.optim.AdamW(
            param_groups(self.trained, config.optim.weight_decay, config.optim.lr, config.optim.lr_scales),
            lr=config.optim.lr,
            betas=config.optim.betas,
            eps=config.optim.eps,
        )
        for pattern, factor in config.optim.lr_scales:
            count = sum(fnmatch.fnmatchcase(name, pattern) for name in self.trained)
            self.log.info(
                f"optim.lr_scales: {pattern!r} at {factor:g}x lr: {count} trained tensor(s)"
                + ("" if count else " (matches none: a misspelt name, or frozen by this run)")
            )
        self.scheduler = make_scheduler(self.optimizer, config.steps, config.schedule)
        self.ema = EMA(self.trained.items(), config.ema_decay) if config.ema_decay > 0 else None
        self.state = ckpt.TrainerState(world_size=self.ctx.world_size)
        if self.resume_from is not None:
            self._restore(self.resume_from)
        self.wrapped: nn.Module = LossModule(model, config.objective)
        if self.ctx.distributed and not config.find_unused_parameters:
            check_every_parameter_trains(self.trained, self._probe_backward, self.ctx)
        if self.ctx.distributed:
            from torch.nn.parallel import DistributedDataParallel

            self.wrapped = DistributedDataParallel(
                self.wrapped,
                device_ids=[self.ctx.device.index] if self.ctx.device.type == "cuda" else None,
                find_unused_parameters=config.find_unused_parameters,
            )
        n_train = sum(p.numel() for p in self.trained.values())
        n_all = sum(p.numel() for p in model.parameters())
        self.log.info(
            f"model: {n_all / 1e6:.2f} M parameters, "
            f"training {n_train / 1e6:.2f} M ({len(self.trained)} tensors); precision {self.precision}"
            + (
                " (auto: this device has no native bf16)"
                if config.precision == "auto" and self.precision == "fp32"
                else ""
            )
        )
        self.history: list[dict[str, float]] = []
        self.baselines: TrainingSetBaselines | None = None
        if self.bundle.val is not None and config.val.baselines:
            n_fit = config.val.baseline_samples
            self.baselines = TrainingSetBaselines.fit(self._fit_samples(n_fit), n_fit)

    # ------------------------------------------------------------------ state

    def _probe_backward(self) -> None:
        """One forward + backward of the first training items, outside DDP (the unused-parameter check)."""
        samples = self._fit_samples(self.config.batch_size)
        n = min(len(samples), self.config.batch_size)
        batch = to_device(collate([samples[i] for i in range(n)]), self.ctx.device)
        torch.manual_seed(draw_seed("ddp-check", self.config.seed, self.ctx.rank))
        with autocast(self.ctx.device, self.precision):
            loss = self.wrapped(batch, self._frozen(batch))["loss"]
        loss.float().backward()

    def _restore(self, directory: Path) -> None:
        loaded = ckpt.load_checkpoint(directory)
        streamed = isinstance(self.bundle, StreamBundle)
        if streamed and loaded.trainer.world_size != self.ctx.world_size and loaded.trainer.position:
            raise InputError(
                f"--resume: {directory} stopped mid-epoch on {loaded.trainer.world_size} process(es); with "
                f"data.streaming resume it on {loaded.trainer.world_size} (the epoch's spans depend on it)"
            )
        if loaded.trainer.world_size != self.ctx.world_size:
            # weights, optimizer and schedule are the same on every rank; only the epoch's split changes:
            # the draws the old ranks consumed are re-split (fewer than world_size repeated)
            consumed = loaded.trainer.position * loaded.trainer.world_size
            self.log.info(
                f"resuming a {loaded.trainer.world_size}-process checkpoint on {self.ctx.world_size} "
                f"process(es): the rest of epoch {loaded.trainer.epoch} is re-split"
            )
            loaded.trainer.position = consumed // self.ctx.world_size
            loaded.trainer.world_size = self.ctx.world_size
        with torch.no_grad():
            for name, p in self.trained.items():
                key = f"param.{name}"
                if key not in loaded.tensors:
                    raise InputError(f"--resume: {directory} lacks trained parameter {name!r}")
                p.copy_(loaded.tensors[key].to(p.device, p.dtype))
        optim = {k: v.to(self.ctx.device) for k, v in loaded.tensors.items() if k.startswith("optim.")}
        ckpt.load_optimizer(self.optimizer, optim, loaded.extra["optimizer_groups"])
        self.scheduler.load_state_dict(
            {**loaded.extra["scheduler"], "lr_lambdas": [None] * len(self.optimizer.param_groups)}
        )
        if self.ema is not None:
            self.ema.load_state_tensors(loaded.tensors, loaded.trainer.ema_updates)
        self.state = loaded.trainer
        self.log.info(f"resumed from {directory} at step {self.state.step}")

    def save(self, directory: Path, extra: dict[str, Any] | None = None) -> Path:
        if self.ema is not None:
            self.state.ema_updates = self.ema.updates
        running = getattr(self.model, "config", None)
        if self.saved_model_config is not None:
            self.model.config = self.saved_model_config
        try:
            return ckpt.save_checkpoint(
                directory,
                self.model,
                self.trained,
                self.optimizer,
                self.scheduler,
                self.ema,
                self.state,
                to_dict(self.config),
                extra,
            )
        finally:
            if running is not None:
                self.model.config = running

    # ------------------------------------------------------------------ data

    def _open_data(self, spec: Any) -> DataBundle | StreamBundle:
        """The in-memory datasets, or with ``data.streaming`` this rank's streamed share (enough checked for
        every rank to take at least one optimiser step per epoch)."""
        data = self.config.data
        if not data.streaming:
            return open_datasets(data, spec)
        bundle = open_streaming(data, spec, self.config.seed, self.ctx.rank, self.ctx.world_size)
        batches = bundle.train.batches_per_rank(self.config.batch_size, data.num_workers)
        if batches < self.config.grad_accum:
            raise InputError(
                f"data.streaming: {bundle.train.index.num_rows} usable samples give {batches} full "
                f"batch(es) of {self.config.batch_size} per process, fewer than grad_accum "
                f"{self.config.grad_accum}; lower batch_size or data.num_workers"
            )
        return bundle

    def _fit_samples(self, size: int) -> Any:
        """Training samples to fit on (normalisation, baselines, probes), indexed without augmentation: the
        in-memory set (the fits pick up to ``size`` of them), or the first ``size`` streamed ones."""
        if isinstance(self.bundle, StreamBundle):
            return self.bundle.first_draws(size)
        return self.bundle.train

    def _data_sizes(self) -> dict[str, Any]:
        """Sample and episode counts of the data report (a streamed set's episodes are not counted)."""
        val = self.bundle.val
        if isinstance(self.bundle, StreamBundle):
            train_samples, train_episodes = self.bundle.train.index.num_rows, None
        else:
            train_samples, train_episodes = len(self.bundle.train), len(self.bundle.train.episodes)
        return {
            "train_samples": train_samples,
            "val_samples": len(val) if val is not None else 0,
            "train_episodes": train_episodes,
            "val_episodes": len(val.episodes) if val is not None else 0,
            "streaming": isinstance(self.bundle, StreamBundle),
        }

    def _train_batches(self, loader: Any, sampler: MixtureSampler | None) -> Iterator[dict[str, Any]]:
        """This rank's batches of epoch ``state.epoch`` from ``state.position`` on (a resume skips the ones
        already consumed; a streamed epoch stops at the batch count every rank shares)."""
        if sampler is not None:
            sampler.set_epoch(self.state.epoch, skip=self.state.position)
            yield from loader
            return
        stream = self.bundle.train
        stream.set_epoch(self.state.epoch)
        count = stream.batches_per_rank(self.config.batch_size, self.config.data.num_workers)
        skip = self.state.position // self.config.batch_size
        for i, batch in enumerate(loader):
            if i >= count:
                return
            if i >= skip:  # a skipped batch is read and dropped: streamed draws cannot be jumped to
                yield batch

    def _loader(self, dataset, sampler, batch_size: int, drop_last: bool):
        from torch.utils.data import DataLoader

        return DataLoader(
            dataset,
            batch_size=batch_size,
            sampler=sampler,
            collate_fn=collate,
            num_workers=self.config.data.num_workers,
            drop_last=drop_last,
            generator=torch.Generator().manual_seed(self.config.seed),
            pin_memory=self.ctx.device.type == "cuda",
        )

    def _frozen(self, batch: dict[str, Any]) -> dict[str, torch.Tensor] | None:
        if self.cache is None:
            return None
        return self.cache.get_or_compute(self.model, batch)

    # ------------------------------------------------------------------ validation

    @torch.no_grad()
    def validate(self) -> dict[str, float]:
        """Validation loss and ADE/FDE (EMA weights) over this rank's share, combined over ranks."""
        vcfg = self.config.val
        dataset = self.bundle.val
        if dataset is None:
            return {}
        sampler = MixtureSampler(
            len(dataset),
            None,
            seed=self.config.seed,
            rank=self.ctx.rank,
            world_size=self.ctx.world_size,
            shuffle=False,
            pad=False,
        )
        loader = self._loader(dataset, sampler, vcfg.batch_size, drop_last=False)
        if self.ema is not None:
            self.ema.swap()
        was_training = self.model.training
        self.model.eval()
        acc = TraceErrorAccumulator(moving_threshold_px=vcfg.moving_threshold_px)
        kinds = BASELINES if self.baselines is not None else ("zero_motion",)
        bases = {k: TraceErrorAccumulator(moving_threshold_px=vcfg.moving_threshold_px) for k in kinds}
        fallback = TrainingSetBaselines()
        loss_sum = torch.zeros(2, dtype=torch.float64)
        sens = torch.zeros(3, dtype=torch.float64)  # model change, ground-truth change, samples
        keys = ("uvz", "valid", "visible", "has_depth", "K", "has_K", "image_wh")
        try:
            for i, batch in enumerate(loader):
                if vcfg.max_batches and i >= vcfg.max_batches:
                    break
                batch = to_device(batch, self.ctx.device)
                seed = draw_seed("val", self.config.seed, i, self.ctx.rank)
                torch.manual_seed(seed)
                sampling = {
                    "num_samples": vcfg.num_samples,
                    "steps": vcfg.steps,
                    "solver": vcfg.solver,
                    "guidance_scale": vcfg.guidance_scale,
                    "seed": seed,
                }
                with autocast(self.ctx.device, self.precision):
                    frozen = self._frozen(batch)
                    out = self.model.loss(batch, frozen=frozen)
                    pred = self.model.sample(batch, frozen=frozen, **sampling)
                    swapped = None
                    if vcfg.sensitivity and len(batch["sample_id"]) > 1:
                        swapped = self.model.sample(swap_observations(batch), **sampling)
                n = len(batch["sample_id"])
                loss_sum += torch.tensor([float(out["loss"]) * n, n], dtype=torch.float64)
                cpu = {k: batch[k].cpu() for k in keys}
                acc.update(pred.float().cpu(), *(cpu[k] for k in keys))
                for kind, base in bases.items():
                    base.update(
                        (self.baselines or fallback).predict(cpu | batch_images(batch), kind),
                        *(cpu[k] for k in keys),
                    )
                if swapped is not None:
                    sens += torch.tensor(
                        [
                            float(prediction_change_px(pred.cpu(), swapped.cpu()).sum()),
                            float(ground_truth_change_px(cpu["uvz"]).sum()),
                            n,
                        ],
                        dtype=torch.float64,
                    )
        finally:
            if self.ema is not None:
                self.ema.swap()
            self.model.train(was_training)
        table = torch.cat([acc.as_tensor(), *(b.as_tensor() for b in bases.values())], dim=1)
        all_reduce_sum(table, self.ctx)
        all_reduce_sum(loss_sum, self.ctx)
        all_reduce_sum(sens, self.ctx)
        width = acc.as_tensor().shape[1]
        acc.load_tensor(table[:, :width])
        for j, base in enumerate(bases.values()):
            base.load_tensor(table[:, (j + 1) * width : (j + 2) * width])
        metrics = {"loss": float(loss_sum[0] / max(loss_sum[1], 1))}
        values = acc.compute()
        for key in METRIC_KEYS:
            metrics[key] = values.get(key, math.nan)
            metrics[f"{key}_min"] = values.get(f"{key}_min", math.nan)
        for kind, base in bases.items():
            got = base.compute()
            for key in ("ade_px", "fde_px", "ade_px_moving", "fde_px_moving", "ade_cm", "fde_cm"):
                metrics[f"{kind}_{key}"] = got.get(key, math.nan)
        if sens[2] > 0:
            metrics["sensitivity_px"] = float(sens[0] / sens[2])
            metrics["gt_sensitivity_px"] = float(sens[1] / sens[2])
        return metrics

    def _maybe_best(self, metrics: dict[str, float]) -> None:
        name = self.config.val.best_metric
        value = metrics.get(name)
        if value is None or math.isnan(value):
            return
        if self.state.best_metric is None or value < self.state.best_metric:
            self.state.best_metric = float(value)
            self.state.best_step = self.state.step
            if self.ctx.is_main:
                self.save(self.run_dir / "best", extra={"val_metrics": metrics})
                self.log.info(f"best {name} {value:.4g} at step {self.state.step} -> {self.run_dir / 'best'}")

    # ------------------------------------------------------------------ loop

    def run(self, stop_at_step: int | None = None) -> TrainResult:
        """Train to ``config.steps`` (or stop at ``stop_at_step`` as if interrupted, with a checkpoint).

        On CPU with ``flush_denormal``, subnormal floats are flushed to zero while it runs (a process-wide
        setting, switched back off afterwards)."""
        flush = self.config.flush_denormal and self.ctx.device.type == "cpu"
        if flush:
            torch.set_flush_denormal(True)
        try:
            return self._run(stop_at_step)
        finally:
            if flush:
                torch.set_flush_denormal(False)

    def _run(self, stop_at_step: int | None) -> TrainResult:
        cfg = self.config
        end = cfg.steps if stop_at_step is None else min(stop_at_step, cfg.steps)
        if self.ctx.is_main:
            self._write_run_reports()
        per_step = cfg.batch_size * cfg.grad_accum * self.ctx.world_size
        sampler = self._mixture_sampler(per_step)
        loader = self._loader(self.bundle.train, sampler, cfg.batch_size, drop_last=True)
        self.model.train()
        self.optimizer.zero_grad(set_to_none=True)
        progress = self._progress_bar(end)
        window = _LogWindow()
        total_start, total_samples = time.perf_counter(), 0
        last_loss: float | None = None
        last_val: dict[str, float] = {}
        interrupted = False
        try:
            while self.state.step < end:
                self.optimizer.zero_grad(set_to_none=True)  # a partial accumulation never crosses epochs
                micro = 0
                for batch in self._train_batches(loader, sampler):
                    if self.state.step >= end:
                        break
                    sync = micro == cfg.grad_accum - 1
                    window.loss += self._forward_backward(batch, micro, sync)
                    window.batches += 1
                    micro += 1
                    if not sync:
                        continue
                    micro = 0
                    window.grad_norm = self._optimizer_step(per_step)
                    window.samples += per_step
                    window.steps += 1
                    total_samples += per_step
                    if progress is not None:
                        progress.update(1)
                    if self.state.step % cfg.log_every == 0 or self.state.step == end:
                        last_loss = self._log_window(window, progress)
                        window = _LogWindow(grad_norm=window.grad_norm)
                    if cfg.val.every and self.state.step % cfg.val.every == 0 and self.state.step < end:
                        last_val = self._validate_and_log()
                        window.restart_clock()
                    if cfg.save_every and self.state.step % cfg.save_every == 0 and self.state.step < end:
                        self._checkpoint()
                        window.restart_clock()
                else:
                    self.state.epoch += 1
                    self.state.position = 0
                    continue
                break
        except KeyboardInterrupt:
            interrupted = True
        finally:
            if progress is not None:
                progress.close()
        total_s = time.perf_counter() - total_start
        return self._finish(interrupted, last_val, last_loss, total_samples / total_s if total_s > 0 else 0.0)

    def _write_run_reports(self) -> None:
        """``train_config.json`` and ``data_report.json`` (data sizes, rejections, target normalisation)."""
        self.run_dir.mkdir(parents=True, exist_ok=True)
        atomic_write_text(
            self.run_dir / "train_config.json", json.dumps(to_dict(self.config), indent=2) + "\n"
        )
        report = {"train": self.bundle.report.to_json(), **self._data_sizes()}
        if self.bundle.val_report is not None:
            report["val"] = self.bundle.val_report.to_json()
        mcfg = self.saved_model_config
        if mcfg is not None and hasattr(mcfg, "flow") and hasattr(mcfg, "trace"):
            report["target_normalization"] = {
                "mode": mcfg.flow.normalization,
                "target": mcfg.flow.target,
                "scale": list(mcfg.trace.increment_scale),
                "clip": mcfg.trace.increment_clip,
            }
        atomic_write_text(self.run_dir / "data_report.json", json.dumps(report, indent=2) + "\n")

    def _mixture_sampler(self, per_step: int) -> MixtureSampler | None:
        """The seeded, resumable mixture sampler of an in-memory bundle (streams order themselves)."""
        if not isinstance(self.bundle, DataBundle):
            return None
        return MixtureSampler(
            len(self.bundle.train),
            self.bundle.probabilities,
            num_samples=max(len(self.bundle.train), per_step),
            seed=self.config.seed,
            rank=self.ctx.rank,
            world_size=self.ctx.world_size,
        )

    def _progress_bar(self, end: int) -> Any:
        if not (self.config.progress and self.ctx.is_main):
            return None
        from tqdm import tqdm

        return tqdm(total=end, initial=self.state.step, desc="train", unit="step", dynamic_ncols=True)

    def _forward_backward(self, batch: dict[str, Any], micro: int, sync: bool) -> float:
        """One micro-batch: seeded forward (frozen features, autocast), loss check on every rank,
        backward of loss / grad_accum (gradients synchronised only on the last micro-batch). -> the loss."""
        cfg = self.config
        batch = to_device(batch, self.ctx.device)
        torch.manual_seed(draw_seed("step", cfg.seed, self.state.step, micro, self.ctx.rank))
        no_sync = self.wrapped.no_sync if (self.ctx.distributed and not sync) else contextlib.nullcontext
        with no_sync():
            with autocast(self.ctx.device, self.precision):
                frozen = self._frozen(batch)
                out = self.wrapped(batch, frozen)
            loss = out["loss"]
            if not finite_on_every_rank(loss, self.ctx):  # every rank stops, none hangs
                raise InputError(
                    f"step {self.state.step}: the loss is {float(loss.detach())} on rank {self.ctx.rank} "
                    "and not finite on at least one rank (diverged); lower optim.lr"
                )
            (loss.float() / cfg.grad_accum).backward()
        return float(loss.detach())

    def _optimizer_step(self, per_step: int) -> torch.Tensor:
        """Clip, step the optimizer and the schedule, update the EMA and the resumable state.
        -> the gradient norm before clipping (0 when clipping is off)."""
        cfg = self.config
        grad_norm = torch.zeros(())
        if cfg.optim.grad_clip > 0:
            grad_norm = torch.nn.utils.clip_grad_norm_(list(self.trained.values()), cfg.optim.grad_clip)
        self.optimizer.step()
        self.scheduler.step()
        self.optimizer.zero_grad(set_to_none=True)
        if self.ema is not None:
            self.ema.update()
        self.state.step += 1
        self.state.position += cfg.batch_size * cfg.grad_accum
        self.state.samples_seen += per_step
        return grad_norm

    def _log_window(self, window: _LogWindow, progress: Any) -> float:
        """One ``train`` log row of the window (loss averaged over every rank) -> the mean loss."""
        stats = torch.tensor([window.loss, window.batches], dtype=torch.float64)
        all_reduce_sum(stats, self.ctx)
        elapsed = time.perf_counter() - window.start
        mean_loss = float(stats[0] / max(stats[1], 1))
        row = {
            "loss": mean_loss,
            "lr": self.scheduler.get_last_lr()[0],
            "grad_norm": float(window.grad_norm),
            "samples_per_s": window.samples / max(elapsed, 1e-9),
            "cpu_s_per_step": (time.process_time() - window.cpu_start) / max(window.steps, 1),
            "epoch": self.state.epoch,
        }
        if self.cache is not None:
            row["cache_hit_rate"] = self.cache.stats.hit_rate
        self.log.log("train", self.state.step, row, echo=progress is None)
        if progress is not None:
            progress.set_postfix(loss=f"{mean_loss:.4f}", lr=f"{row['lr']:.2e}")
        return mean_loss

    def _finish(
        self, interrupted: bool, last_val: dict[str, float], last_loss: float | None, samples_per_s: float
    ) -> TrainResult:
        """A resumable checkpoint at the last completed step (also after Ctrl-C, which is re-raised);
        at the end also the last validation and ``final/``."""
        cfg = self.config
        self.optimizer.zero_grad(set_to_none=True)
        finished = not interrupted and self.state.step >= cfg.steps
        if finished:
            last_val = self._validate_and_log() or last_val
        final_dir = self._checkpoint()
        if finished and self.ctx.is_main:
            self.save(self.run_dir / "final", extra={"val_metrics": last_val})
        barrier(self.ctx)
        best = self.run_dir / "best"
        self.log.close()
        if interrupted:
            raise KeyboardInterrupt
        return TrainResult(
            run_dir=self.run_dir,
            step=self.state.step,
            final_dir=(self.run_dir / "final") if self.state.step >= cfg.steps else final_dir,
            best_dir=best if best.is_dir() else None,
            best_metric=self.state.best_metric,
            last_val=last_val,
            history=self.history,
            train_loss=last_loss,
            samples_per_s=samples_per_s or None,
        )

    def _validate_and_log(self) -> dict[str, float]:
        metrics = self.validate()
        if metrics:
            self.history.append({"step": self.state.step, **metrics})
            self.log.log("val", self.state.step, metrics)
            self._maybe_best(metrics)
        return metrics

    def _checkpoint(self) -> Path:
        directory = self.run_dir / "checkpoints" / f"step-{self.state.step:06d}"
        if self.ctx.is_main:
            self.save(directory)
            ckpt.prune_checkpoints(self.run_dir, self.config.keep_last)
        barrier(self.ctx)
        return directory


def train(
    config: TrainConfig,
    run_dir: str | Path,
    model: nn.Module | None = None,
    resume: str | Path | bool = False,
    ctx: DistContext | None = None,
    stop_at_step: int | None = None,
    model_factory: Callable[[TrainConfig, str | None], nn.Module] | None = None,
    model_loader: Callable[[Path], nn.Module] | None = None,
) -> TrainResult:
    """Train (or resume) one run into ``run_dir``; see :class:`Trainer`."""
    trainer = Trainer(
        config,
        run_dir,
        model=model,
        resume=resume,
        ctx=ctx,
        model_factory=model_factory,
        model_loader=model_loader,
    )
    return trainer.run(stop_at_step=stop_at_step)


def evaluate_checkpoint(
    checkpoint: str | Path,
    data: tuple[str, ...],
    config: TrainConfig | None = None,
    model_factory: Callable[[TrainConfig, str | None], nn.Module] | None = None,
) -> dict[str, float]:
    """Validation loss and ADE/FDE of a saved checkpoint on ``data`` (every usable sample, no split)."""
    import tempfile

    from tracegen.train.config import load_train_config

    cfg = config or load_train_config("tiny")
    cfg = dataclasses.replace(
        cfg,
        init_from=str(checkpoint),
        data=dataclasses.replace(
            cfg.data, paths=tuple(data), val_paths=tuple(data), val_fraction=0.0, streaming=False
        ),
        ema_decay=0.0,
        feature_cache=None,
        # fitted on the evaluated data itself, retrieval would find every sample: only zero motion
        val=dataclasses.replace(cfg.val, baselines=False),
        tensorboard=False,
        wandb=False,
    )
    with tempfile.TemporaryDirectory() as tmp:
        trainer = Trainer(cfg, tmp, model_factory=model_factory)
        return trainer.validate()
