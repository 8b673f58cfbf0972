"""Which torch device a command runs on, and whether bf16 pays there.

One rule for ``predict``, ``sim eval``, ``serve``, ``forge`` and training (``--device auto|cpu|cuda|cuda:N``),
and :func:`bf16_is_fast`: bf16 autocast is several times faster than fp32 on CPUs with AMX or AVX512-BF16
and on GPUs with bf16 units, but emulated elsewhere (measured on an AVX2-only AMD EPYC: a (3904 x 256) @
(256 x 1024) matmul takes 3.4 s in bf16 against 0.056 s in fp32), so "auto" precisions use it only there.
"""

from __future__ import annotations

import functools

import torch

from tracegen.errors import ConfigError


def pick_device(name: str, local_rank: int = 0) -> torch.device:
    """``auto``: the local GPU if there is one, else CPU; ``cpu``, ``cuda``, ``cuda:1`` as given.

    ``cuda`` without an index means the ``local_rank``-th GPU (one per ``torchrun`` process). A device
    this machine lacks, or a name torch does not know, raises :class:`ConfigError` naming it.
    """
    if name == "auto":
        return torch.device("cuda", local_rank) if torch.cuda.is_available() else torch.device("cpu")
    try:
        device = torch.device(name)
    except (RuntimeError, TypeError):
        raise ConfigError(f"device {name!r}: not a torch device (cpu, cuda, cuda:1, auto)") from None
    if device.type not in ("cpu", "cuda"):
        raise ConfigError(f"device {name!r}: expected cpu, cuda, cuda:N or auto")
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"device {name!r}: no CUDA device is available to torch on this machine")
    if device.type == "cuda" and device.index is None:
        device = torch.device("cuda", local_rank)
    if device.type == "cuda" and device.index >= torch.cuda.device_count():
        raise ConfigError(f"device {name!r}: this machine has {torch.cuda.device_count()} GPU(s)")
    return device


def bf16_is_fast(device: torch.device | str) -> bool:
    """Whether ``device`` runs bf16 matmuls natively: a CUDA GPU with bf16 support, or a CPU with AMX
    tiles or AVX512-BF16 (other CPUs emulate bf16, tens of times slower than fp32)."""
    kind = torch.device(device).type
    if kind == "cuda":
        return bool(torch.cuda.is_available() and torch.cuda.is_bf16_supported())
    if kind == "cpu":
        return _cpu_has_bf16_units()
    return False


@functools.cache
def _cpu_has_bf16_units() -> bool:
    probes = ("_is_amx_tile_supported", "_is_avx512_bf16_supported")
    return any(bool(getattr(torch.cpu, name, lambda: False)()) for name in probes)


__all__ = ["bf16_is_fast", "pick_device"]
