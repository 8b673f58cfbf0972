"""Process-group set-up for ``torchrun`` (gloo on CPU, NCCL on GPU) and the few collectives training needs."""

from __future__ import annotations

import gc
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import torch
import torch.distributed as dist

from tracegen.devices import pick_device
from tracegen.errors import ConfigError


@dataclass(frozen=True)
class DistContext:
    """Who this process is. ``world_size`` 1 means no process group."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    device: torch.device = field(default_factory=lambda: torch.device("cpu"))

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1


def init_from_env(device: str = "auto") -> DistContext:
    """Join the process group ``torchrun`` describes (``RANK``, ``WORLD_SIZE``, ...); alone otherwise."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local = int(os.environ.get("LOCAL_RANK", "0"))
    dev = pick_device(device, local)
    if world > 1 and not dist.is_initialized():
        backend = "nccl" if dev.type == "cuda" else "gloo"
        if dev.type == "cuda":
            torch.cuda.set_device(dev)
        dist.init_process_group(backend=backend)
    return DistContext(rank=rank, world_size=world, local_rank=local, device=dev)


def shutdown() -> None:
    """Leave the process group. Objects that still hold it (a failed run's DDP wrapper, kept alive by the
    exception's traceback cycle) are collected first: freed later, at interpreter exit, gloo's worker
    threads abort the process ("terminate called without an active exception", 5 of 90 runs here)."""
    if dist.is_initialized():
        gc.collect()
        dist.destroy_process_group()


def all_reduce_sum(tensor: torch.Tensor, ctx: DistContext) -> torch.Tensor:
    """Sum over ranks (in place, returned); a no-op alone. Gloo needs CPU tensors, NCCL device tensors."""
    if not ctx.distributed:
        return tensor
    target = tensor.to(ctx.device) if ctx.device.type == "cuda" else tensor.cpu()
    dist.all_reduce(target, op=dist.ReduceOp.SUM)
    tensor.copy_(target.to(tensor.device))
    return tensor


def barrier(ctx: DistContext) -> None:
    if ctx.distributed:
        if ctx.device.type == "cuda":
            dist.barrier(device_ids=[ctx.device.index or 0])
        else:
            dist.barrier()


def finite_on_every_rank(value: torch.Tensor, ctx: DistContext) -> bool:
    """True if the scalar ``value`` (the loss) is finite on every rank. All ranks get the same answer, so a
    rank whose loss diverged stops every rank, instead of leaving the others waiting in the next
    all-reduce. One 8-byte all-reduce per micro-batch; alone, just ``isfinite``."""
    bad = torch.tensor([0.0 if bool(torch.isfinite(value.detach())) else 1.0], dtype=torch.float64)
    return float(all_reduce_sum(bad, ctx)[0]) == 0.0


def unused_parameters(
    params: dict[str, torch.nn.Parameter], run_backward: Callable[[], Any], ctx: DistContext
) -> list[str]:
    """Names of ``params`` that one ``run_backward()`` (forward + backward, not wrapped in DDP) leaves
    without a gradient on at least one rank; gradients are cleared before and after."""
    for p in params.values():
        p.grad = None
    run_backward()
    used = torch.tensor([float(p.grad is not None) for p in params.values()], dtype=torch.float64)
    for p in params.values():
        p.grad = None
    all_reduce_sum(used, ctx)
    return [name for name, u in zip(params, used.tolist(), strict=True) if u < ctx.world_size]


def check_every_parameter_trains(
    params: dict[str, torch.nn.Parameter], run_backward: Callable[[], Any], ctx: DistContext
) -> None:
    """What ``find_unused_parameters=False`` needs: every trained parameter takes part in the loss (checked
    once, on one batch); otherwise one :class:`ConfigError` naming them, the same on every rank."""
    unused = unused_parameters(params, run_backward, ctx)
    if unused:
        shown = ", ".join(unused[:3]) + (f" and {len(unused) - 3} more" if len(unused) > 3 else "")
        raise ConfigError(
            f"find_unused_parameters=false: {len(unused)} trained parameter(s) take no part in the loss "
            f"({shown}); freeze them (--freeze GLOB) or --set find_unused_parameters=true"
        )
