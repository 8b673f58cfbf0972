"""The training dataset: one or more sources, filtered, split by episode, augmented, mixed by weight.

``open_datasets(data_config, spec)`` returns a :class:`DataBundle` with the train and validation
:class:`TraceDataset` views, the per-sample mixing probabilities and the filtering reports. Items are dicts
in the model's batch layout (after :func:`collate`):

- ``image`` (3, S, S) float [0, 1] and ``depth`` (1, S, S) metres (0 = missing), S = ``image_size``;
- ``has_depth`` () bool; ``instruction`` str (drawn at random among the sample's instructions);
- ``uvz`` (N, L+1, 3), ``valid`` (L+1,), ``visible`` (N, L+1);
- ``ee_uvz`` (L+1, 3) the end-effector's track where the recording logged it (zeros otherwise), ``has_ee`` ();
- ``K`` (3, 3) float64 of the original image, ``has_K`` () bool, ``image_wh`` (2,) original size in pixels;
- ``sample_id``, ``episode_id``, ``source`` str.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset, Sampler

from tracegen.errors import InputError
from tracegen.trace import TraceSpec
from tracegen.train import augment
from tracegen.train.config import DataConfig
from tracegen.train.sources import FilterReport, SampleRef, mixture_probabilities, open_source, split_episodes


def draw_seed(*parts: int | str) -> int:
    """A 63-bit seed derived from its parts (stable across processes and Python versions)."""
    digest = hashlib.blake2b("\0".join(str(p) for p in parts).encode(), digest_size=8).digest()
    return int.from_bytes(digest, "big") >> 1


class TraceDataset(Dataset):
    """A view over the usable samples of several sources.

    ``dataset[i]`` gives sample i with no randomness (first instruction, no augmentation);
    ``dataset[(i, seed)]`` draws the instruction and augmentation from ``seed`` (what :class:`MixtureSampler`
    yields), so a sample's randomness is a pure function of the sampler's seed and a resumed run is exact.
    """

    def __init__(
        self, sources: list[Any], refs: list[SampleRef], spec: TraceSpec, config: DataConfig, train: bool
    ) -> None:
        self.sources = sources
        self.refs = refs
        self.spec = spec
        self.config = config
        self.train = train
        self.disable_image_augment = False

    def __len__(self) -> int:
        return len(self.refs)

    @property
    def episodes(self) -> list[str]:
        return sorted({f"{r.source}/{r.episode_id}" for r in self.refs})

    def __getitem__(self, item: int | tuple[int, int]) -> dict[str, Any]:
        index, seed = (item, None) if isinstance(item, int) else (int(item[0]), int(item[1]))
        ref = self.refs[index]
        raw = self.sources[ref.source_index].load(ref)
        return prepare_sample(raw, self.config, self.train, seed, self.disable_image_augment)


def prepare_sample(
    raw: Any, config: DataConfig, train: bool, seed: int | None, disable_image_augment: bool = False
) -> dict[str, Any]:
    """One :class:`~tracegen.train.sources.RawSample` as a model item (module docstring): resized, and with
    ``seed`` its instruction drawn and (``train``) augmented; without it the first instruction, as is."""
    generator = torch.Generator().manual_seed(seed) if seed is not None else None
    size = config.image_size
    height, width = raw.image.shape[:2]

    image = torch.from_numpy(np.array(raw.image, copy=True)).permute(2, 0, 1).float().div_(255.0)
    image = resize_image(image, size)
    if raw.depth is not None:
        depth = resize_depth(torch.from_numpy(np.array(raw.depth, dtype=np.float32, copy=True))[None], size)
    else:
        depth = torch.zeros(1, size, size)
    has_depth = bool(raw.has_depth and raw.depth is not None)
    if not has_depth:
        depth = torch.zeros(1, size, size)
    uvz = torch.from_numpy(raw.uvz).float()
    visible = torch.from_numpy(raw.visible)
    has_ee = raw.ee_uvz is not None
    ee_uvz = torch.from_numpy(raw.ee_uvz).float() if has_ee else torch.zeros(uvz.shape[1], 3)
    K = torch.from_numpy(raw.K) if raw.K is not None else torch.eye(3, dtype=torch.float64)

    instructions = raw.instructions or [config.default_instruction]
    if generator is None:
        instruction = instructions[0]
    else:
        instruction = instructions[int(torch.randint(len(instructions), (), generator=generator))]

    aug = config.augment
    if train and generator is not None:
        if aug.hflip_prob > 0 and float(torch.rand((), generator=generator)) < aug.hflip_prob:
            image, depth = image.flip(-1), depth.flip(-1)
            uvz, visible = augment.mirror_trace(uvz, visible, width)
            if has_ee:
                ee_uvz = augment.mirror_points(ee_uvz, width)
            if raw.K is not None:
                K = augment.mirror_intrinsics(K, width)
            if aug.swap_left_right:
                instruction = augment.swap_left_right(instruction)
        if aug.color_jitter and not disable_image_augment:
            image = augment.color_jitter(image, aug.brightness, aug.contrast, aug.saturation, generator)
        if aug.shift_cells > 0 and not disable_image_augment:
            limit = aug.shift_cells
            kx, ky = (int(c) for c in torch.randint(-limit, limit + 1, (2,), generator=generator))
            if kx or ky:
                cell_u, cell_v = augment.cell_fractions(width, height, math.isqrt(uvz.shape[0]))
                du, dv = kx * cell_u, ky * cell_v
                image = augment.shift_image(image, du, dv, "border")
                depth = augment.shift_image(depth, du, dv, "zeros")
                uvz, visible = augment.shift_trace(uvz, visible, (kx, ky), cell_u, cell_v)
                if has_ee:
                    ee_uvz = augment.shift_points(ee_uvz, du, dv)
                if raw.K is not None:
                    K = augment.shift_intrinsics(K, du, dv, width, height)

    return {
        "image": image.contiguous(),
        "depth": depth.contiguous(),
        "has_depth": torch.tensor(has_depth),
        "instruction": instruction,
        "uvz": uvz,
        "valid": torch.from_numpy(raw.valid),
        "visible": visible,
        "ee_uvz": ee_uvz,
        "has_ee": torch.tensor(has_ee),
        "K": K.to(torch.float64),
        "has_K": torch.tensor(raw.K is not None),
        "image_wh": torch.tensor([width, height], dtype=torch.float64),
        "sample_id": raw.sample_id,
        "episode_id": raw.episode_id,
        "source": raw.source,
    }


def resize_image(image: torch.Tensor, size: int) -> torch.Tensor:
    """(3, H, W) float -> (3, size, size), bilinear with antialiasing (aspect not kept)."""
    if image.shape[-2:] == (size, size):
        return image
    out = torch.nn.functional.interpolate(
        image[None], (size, size), mode="bilinear", antialias=True, align_corners=False
    )
    return out[0].clamp_(0.0, 1.0)


def resize_depth(depth: torch.Tensor, size: int) -> torch.Tensor:
    """(1, H, W) metres -> (1, size, size), nearest neighbour: missing pixels (0) never blend with others."""
    if depth.shape[-2:] == (size, size):
        return depth.float()
    return torch.nn.functional.interpolate(depth[None].float(), (size, size), mode="nearest-exact")[0]


def collate(items: list[dict[str, Any]]) -> dict[str, Any]:
    """Stack tensors along a new batch dim; strings become lists."""
    if not items:
        raise InputError("collate: empty batch")
    out: dict[str, Any] = {}
    for key, value in items[0].items():
        if isinstance(value, torch.Tensor):
            out[key] = torch.stack([it[key] for it in items])
        else:
            out[key] = [it[key] for it in items]
    return out


class MixtureSampler(Sampler):
    """Draws an epoch of ``(index, seed)`` pairs, by mixing weight or as a permutation, split across ranks.

    Every rank builds the same global draw list from (seed, epoch), pads it to a multiple of
    ``world_size`` and keeps every ``world_size``-th entry from ``rank`` (a distributed sampler).
    ``skip`` drops the first draws of this rank (exact mid-epoch resume). ``pad=False`` (validation) leaves
    the ranks' shares uneven instead of repeating samples.
    """

    def __init__(
        self,
        size: int,
        probabilities: np.ndarray | None = None,
        num_samples: int | None = None,
        seed: int = 0,
        rank: int = 0,
        world_size: int = 1,
        shuffle: bool = True,
        pad: bool = True,
    ) -> None:
        if size < 1:
            raise InputError("sampler: the dataset is empty")
        self.size = size
        self.probabilities = (
            None if probabilities is None else torch.as_tensor(probabilities, dtype=torch.float64)
        )
        self.num_samples = num_samples or size
        self.seed = seed
        self.rank = rank
        self.world_size = world_size
        self.shuffle = shuffle
        self.pad = pad
        self.epoch = 0
        self.skip = 0

    def set_epoch(self, epoch: int, skip: int = 0) -> None:
        self.epoch = epoch
        self.skip = skip

    @property
    def per_rank(self) -> int:
        if self.pad:
            return math.ceil(self.num_samples / self.world_size)
        return len(range(self.rank, self.num_samples, self.world_size))

    def _global(self) -> tuple[torch.Tensor, torch.Tensor]:
        generator = torch.Generator().manual_seed(draw_seed("sampler", self.seed, self.epoch))
        if not self.shuffle:
            order = torch.arange(self.num_samples) % self.size
        elif self.probabilities is not None:
            order = torch.multinomial(
                self.probabilities, self.num_samples, replacement=True, generator=generator
            )
        else:
            reps = math.ceil(self.num_samples / self.size)
            order = torch.cat([torch.randperm(self.size, generator=generator) for _ in range(reps)])[
                : self.num_samples
            ]
        seeds = torch.randint(0, 2**62, (self.num_samples,), generator=generator)
        total = math.ceil(self.num_samples / self.world_size) * self.world_size
        if self.pad and total > self.num_samples:  # pad by wrapping, as torch's DistributedSampler does
            extra = total - self.num_samples
            order = torch.cat([order, order[:extra]])
            seeds = torch.cat([seeds, seeds[:extra]])
        return order, seeds

    def __iter__(self) -> Iterator[tuple[int, int]]:
        order, seeds = self._global()
        mine = range(self.rank, len(order), self.world_size)
        for position, i in enumerate(mine):
            if position >= self.skip:
                yield int(order[i]), int(seeds[i])

    def __len__(self) -> int:
        return max(self.per_rank - self.skip, 0)


@dataclass
class DataBundle:
    """What :func:`open_datasets` returns."""

    train: TraceDataset
    val: TraceDataset | None
    probabilities: np.ndarray | None
    report: FilterReport
    val_report: FilterReport | None

    def summary(self) -> str:
        text = f"train: {len(self.train)} samples from {len(self.train.episodes)} episodes"
        text += f" ({self.report.summary()})"
        if self.val is not None:
            text += f"; val: {len(self.val)} samples from {len(self.val.episodes)} episodes"
        return text


def _index(
    paths: tuple[str, ...], spec: TraceSpec, config: DataConfig
) -> tuple[list[Any], list[SampleRef], FilterReport]:
    sources, refs = [], []
    report = FilterReport()
    for i, path in enumerate(paths):
        source = open_source(path, spec, config.filter, config.on_corrupt)
        if hasattr(source, "max_cached_shards"):
            source.max_cached_shards = config.max_cached_shards
        sources.append(source)
        # by sample id, so training does not depend on the order a forge's workers wrote the rows in
        refs.extend(sorted(source.index(i, report), key=lambda ref: ref.sample_id))
    return sources, refs, report


def open_val_paths(config: DataConfig, spec: TraceSpec) -> tuple[TraceDataset | None, FilterReport | None]:
    """The in-memory validation set of ``config.val_paths`` and its filter report (None, None without)."""
    if not config.val_paths:
        return None, None
    sources, refs, report = _index(config.val_paths, spec, config)
    return (TraceDataset(sources, refs, spec, config, train=False) if refs else None), report


def open_datasets(config: DataConfig, spec: TraceSpec) -> DataBundle:
    """Index, filter and split the configured data; raises :class:`InputError` if nothing is usable."""
    if not config.paths:
        raise InputError("data.paths: no dataset given (pass --data DIR)")
    sources, refs, report = _index(config.paths, spec, config)
    if not refs:
        raise InputError(f"no usable training samples in {', '.join(config.paths)}: {report.summary()}")
    val: TraceDataset | None = None
    val_report: FilterReport | None = None
    if config.val_paths:
        val_sources, val_refs, val_report = _index(config.val_paths, spec, config)
        if val_refs:
            val = TraceDataset(val_sources, val_refs, spec, config, train=False)
        train_refs = refs
    else:
        held_out = split_episodes(
            [f"{r.source}/{r.episode_id}" for r in refs], config.val_fraction, config.split_salt
        )
        train_refs = [r for r in refs if f"{r.source}/{r.episode_id}" not in held_out]
        val_refs = [r for r in refs if f"{r.source}/{r.episode_id}" in held_out]
        if val_refs:
            val = TraceDataset(sources, val_refs, spec, config, train=False)
    train = TraceDataset(sources, train_refs, spec, config, train=True)
    probs = mixture_probabilities(train_refs, config.weights, config.source_weights)
    return DataBundle(train, val, probs, report, val_report)
