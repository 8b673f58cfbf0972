"""``pick_device``: the one rule every ``--device`` follows (predict, sim eval, serve, forge, train)."""

from __future__ import annotations

import pytest
import torch

from tracegen.devices import pick_device
from tracegen.errors import ConfigError


def test_cpu_and_auto_without_a_gpu_give_the_cpu(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert pick_device("cpu") == torch.device("cpu")
    assert pick_device("auto") == torch.device("cpu")


def test_auto_and_bare_cuda_take_the_local_rank_gpu(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 4)
    assert pick_device("auto", local_rank=2) == torch.device("cuda", 2)
    assert pick_device("cuda", local_rank=3) == torch.device("cuda", 3)
    assert pick_device("cuda:1", local_rank=3) == torch.device("cuda", 1)


@pytest.mark.parametrize(
    ("name", "available", "needle"),
    [
        ("cuda", False, "no CUDA device"),
        ("cuda:4", True, "4 GPU(s)"),
        ("tpu", True, "not a torch device"),
        ("meta", True, "expected cpu, cuda"),
    ],
)
def test_devices_this_machine_lacks_fail_in_one_line_naming_them(monkeypatch, name, available, needle):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: available)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 4 if available else 0)
    with pytest.raises(ConfigError) as err:
        pick_device(name)
    message = str(err.value)
    assert f"device {name!r}" in message and needle in message and "\n" not in message


def test_bf16_counts_as_fast_only_where_the_hardware_has_it(monkeypatch):
    """CPUs without AMX / AVX512-BF16 emulate bf16 (measured 60x slower than fp32 on an AVX2 EPYC)."""
    from tracegen import devices

    for amx, avx512bf16, expected in [(False, False, False), (True, False, True), (False, True, True)]:
        devices._cpu_has_bf16_units.cache_clear()
        monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda v=amx: v, raising=False)
        monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda v=avx512bf16: v, raising=False)
        assert devices.bf16_is_fast("cpu") is expected
    devices._cpu_has_bf16_units.cache_clear()
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert devices.bf16_is_fast("cuda") is False


def test_auto_precision_follows_the_hardware_and_explicit_ones_win(monkeypatch):
    from tracegen.train import trainer

    cpu = torch.device("cpu")
    monkeypatch.setattr(trainer, "bf16_is_fast", lambda device: False)
    assert trainer.resolve_precision("auto", cpu) == "fp32"
    assert trainer.resolve_precision("bf16", cpu) == "bf16"
    with trainer.autocast(cpu, "auto"):
        assert not torch.is_autocast_enabled("cpu")
    monkeypatch.setattr(trainer, "bf16_is_fast", lambda device: True)
    assert trainer.resolve_precision("auto", cpu) == "bf16"
    assert trainer.resolve_precision("fp32", cpu) == "fp32"
    with trainer.autocast(cpu, "auto"):
        assert torch.is_autocast_enabled("cpu")
