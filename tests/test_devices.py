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
