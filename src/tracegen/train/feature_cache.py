"""On-disk cache of the frozen encoders' outputs, so training runs only the trainable parts.

Entries are one safetensors file per (encoder id, input content):
``ROOT/<encoder id>/<k[:2]>/<k>.safetensors``,
holding the per-sample slices of ``model.encode_frozen(batch)``. The key hashes exactly the inputs the
frozen encoders depend on — found once by probing (:func:`probe_dependencies`): for the ``tiny`` preset only
the instruction (text encoder frozen, vision trained), for ``paper`` image, depth and instruction. So
augmentations of inputs the frozen part never sees cost nothing, and any other change is a new entry.

The encoder id (:func:`encoder_id`) fingerprints the model class, every frozen tensor (names, shapes and
values) and the frozen encoders' output on a fixed probe input, so new weights *or* new preprocessing
constants invalidate the cache. Writes are atomic; a damaged entry is reported by path and recomputed.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from tracegen.errors import InputError
from tracegen.io import atomic_path, atomic_write_text

PROBE_KEYS = ("image", "depth", "instruction")
_ID_LENGTH = 20


def frozen_named_tensors(model: torch.nn.Module) -> dict[str, torch.Tensor]:
    """Every parameter and buffer that is not among ``model.trainable_parameters()``."""
    trainable = {id(p) for p in model.trainable_parameters()}
    out = {name: p for name, p in model.named_parameters() if id(p) not in trainable}
    out.update({f"buffer:{name}": b for name, b in model.named_buffers()})
    return out


def _tensor_digest(h: Any, name: str, tensor: torch.Tensor) -> None:
    t = tensor.detach().to("cpu").contiguous()
    h.update(f"{name}|{tuple(t.shape)}|{t.dtype}".encode())
    flat = t.reshape(-1)
    if flat.numel() > (
        1 << 20
    ):  # large tensors: a strided sample plus moments (seconds, not minutes, for 0.6 B)
        step = flat.numel() // (1 << 16)
        flat = torch.cat(
            [flat[::step], flat.float().sum().reshape(1), flat.float().square().sum().reshape(1)]
        )
    if flat.dtype == torch.bfloat16:
        flat = flat.float()
    h.update(flat.numpy().tobytes())


def probe_batch(example: Mapping[str, Any]) -> dict[str, Any]:
    """A one-sample batch with fixed content shaped like ``example`` (a collated batch)."""
    image = example["image"][:1]
    generator = torch.Generator().manual_seed(1234)
    return {
        "image": torch.rand(image.shape, generator=generator),
        "depth": 0.5 + torch.rand(example["depth"][:1].shape, generator=generator),
        "has_depth": torch.ones(1, dtype=torch.bool),
        "instruction": ["pick up the red block and put it in the bowl"],
    }


def _to_device(batch: Mapping[str, Any], device: torch.device) -> dict[str, Any]:
    return {k: (v.to(device) if isinstance(v, torch.Tensor) else v) for k, v in batch.items()}


@torch.no_grad()
def _encode(model: torch.nn.Module, batch: Mapping[str, Any]) -> dict[str, torch.Tensor]:
    device = next(iter(model.parameters())).device
    return {k: v.float().cpu() for k, v in model.encode_frozen(_to_device(batch, device)).items()}


def _same(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> bool:
    return a.keys() == b.keys() and all(a[k].shape == b[k].shape and torch.allclose(a[k], b[k]) for k in a)


def probe_dependencies(model: torch.nn.Module, example: Mapping[str, Any]) -> tuple[str, ...]:
    """Which of image / depth / instruction change ``model.encode_frozen``'s output (in PROBE_KEYS order)."""
    base_batch = probe_batch(example)
    base = _encode(model, base_batch)
    if not base:
        return ()
    changed = {
        "image": {**base_batch, "image": 1.0 - base_batch["image"]},
        "depth": {**base_batch, "depth": base_batch["depth"] * 1.7 + 0.3},
        "instruction": {**base_batch, "instruction": ["open the top drawer of the cabinet slowly"]},
    }
    return tuple(key for key in PROBE_KEYS if not _same(base, _encode(model, changed[key])))


def encoder_id(model: torch.nn.Module, example: Mapping[str, Any]) -> str:
    """Fingerprint of the frozen part: class, frozen tensors, and outputs on the probe input."""
    if hasattr(model, "frozen_encoder_id"):
        return str(model.frozen_encoder_id())
    h = hashlib.blake2b(digest_size=16)
    h.update(f"{type(model).__module__}.{type(model).__qualname__}".encode())
    for name, tensor in sorted(frozen_named_tensors(model).items()):
        _tensor_digest(h, name, tensor)
    for key, value in sorted(_encode(model, probe_batch(example)).items()):
        h.update(key.encode())
        h.update(torch.round(value * 1e3).to(torch.int64).numpy().tobytes())  # robust to last-bit noise
    return h.hexdigest()[:_ID_LENGTH]


def content_keys(batch: Mapping[str, Any], depends_on: tuple[str, ...], encoder: str) -> list[str]:
    """One key per sample: a hash of the encoder id and the sample's inputs in ``depends_on``."""
    b = len(batch["instruction"])
    keys = []
    for i in range(b):
        h = hashlib.blake2b(digest_size=20)
        h.update(encoder.encode())
        for name in depends_on:
            if name == "instruction":
                h.update(b"text:" + batch["instruction"][i].encode())
            elif name == "depth":
                has = bool(batch["has_depth"][i])
                h.update(b"depth:" + (b"1" if has else b"0"))
                if has:
                    h.update(batch["depth"][i].detach().cpu().float().contiguous().numpy().tobytes())
            else:
                h.update(b"image:" + batch["image"][i].detach().cpu().float().contiguous().numpy().tobytes())
        keys.append(h.hexdigest())
    return keys


@dataclass
class CacheStats:
    hits: int = 0
    misses: int = 0
    damaged: int = 0

    @property
    def hit_rate(self) -> float:
        total = self.hits + self.misses
        return self.hits / total if total else 0.0


class FeatureCache:
    """Frozen features on disk for one encoder id.

    root: cache directory (shared between runs and models; entries of other encoders are left alone).
    encoder: the encoder id (:func:`encoder_id`). depends_on: inputs the features depend on.
    dtype: storage dtype ("float32" exact, "bfloat16" half the disk).
    """

    def __init__(
        self, root: str | Path, encoder: str, depends_on: tuple[str, ...] = PROBE_KEYS, dtype: str = "float32"
    ) -> None:
        if dtype not in ("float32", "bfloat16", "float16"):
            raise InputError(f"feature cache dtype: expected float32, bfloat16 or float16, got {dtype!r}")
        self.root = Path(root)
        self.encoder = encoder
        self.depends_on = tuple(depends_on)
        self.dtype = getattr(torch, dtype)
        self.dir = self.root / encoder
        self.stats = CacheStats()
        card = self.dir / "encoder.json"
        if not card.is_file():
            atomic_write_text(
                card, json.dumps({"encoder_id": encoder, "depends_on": list(self.depends_on)}) + "\n"
            )

    @classmethod
    def for_model(
        cls, root: str | Path, model: torch.nn.Module, example: Mapping[str, Any], dtype: str = "float32"
    ):
        """Probe ``model`` (id and dependencies) on a collated ``example`` batch."""
        return cls(root, encoder_id(model, example), probe_dependencies(model, example), dtype)

    def path(self, key: str) -> Path:
        return self.dir / key[:2] / f"{key}.safetensors"

    def _load(self, key: str) -> dict[str, torch.Tensor] | None:
        from safetensors import SafetensorError
        from safetensors.torch import load_file

        path = self.path(key)
        if not path.is_file():
            return None
        try:
            return load_file(path)
        except (SafetensorError, OSError, ValueError):
            self.stats.damaged += 1
            path.unlink(missing_ok=True)
            return None

    def _save(self, key: str, features: dict[str, torch.Tensor]) -> None:
        from safetensors.torch import save_file

        path = self.path(key)
        with atomic_path(path) as tmp:
            save_file({k: self._stored(v).contiguous() for k, v in features.items()}, str(tmp))

    def _stored(self, value: torch.Tensor) -> torch.Tensor:
        """Floating features in the storage dtype; masks and ids keep theirs."""
        value = value.detach().to("cpu")
        return value.to(self.dtype) if value.is_floating_point() else value

    def get_or_compute(self, model: torch.nn.Module, batch: Mapping[str, Any]) -> dict[str, torch.Tensor]:
        """``model.encode_frozen(batch)`` from disk where cached; the misses are encoded in one sub-batch."""
        device = next(iter(model.parameters())).device
        keys = content_keys(batch, self.depends_on, self.encoder)
        found: dict[int, dict[str, torch.Tensor]] = {}
        for i, key in enumerate(keys):
            entry = self._load(key)
            if entry is not None:
                found[i] = entry
        missing = [i for i in range(len(keys)) if i not in found]
        self.stats.hits += len(found)
        self.stats.misses += len(missing)
        if missing:
            sub = subset(batch, missing)
            with torch.no_grad():
                computed = model.encode_frozen(_to_device(sub, device))
            for j, i in enumerate(missing):
                entry = {k: v[j] for k, v in computed.items()}
                self._save(keys[i], entry)
                found[i] = {k: self._stored(v) for k, v in entry.items()}
        names = found[0].keys()
        out = {}
        for name in names:
            parts = [found[i][name] for i in range(len(keys))]
            if any(p.shape != parts[0].shape for p in parts):
                raise InputError(
                    f"feature cache: encode_frozen()[{name!r}] has a per-sample shape that varies"
                )
            out[name] = torch.stack(parts).to(device)
        return out


def subset(batch: Mapping[str, Any], indices: list[int]) -> dict[str, Any]:
    """Samples ``indices`` of a collated batch (tensors indexed, lists picked)."""
    index = torch.tensor(indices, dtype=torch.long)
    out: dict[str, Any] = {}
    for key, value in batch.items():
        if isinstance(value, torch.Tensor):
            out[key] = value[index.to(value.device)]
        else:
            out[key] = [value[i] for i in indices]
    return out
