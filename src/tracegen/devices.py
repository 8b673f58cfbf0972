"""Which torch device a command runs on: one rule for ``predict``, ``sim eval``, ``serve``, ``forge`` and
training (``--device auto|cpu|cuda|cuda:N``)."""

from __future__ import annotations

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


__all__ = ["pick_device"]
