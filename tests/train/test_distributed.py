"""DDP under torchrun with 2 CPU processes (gloo): the replicas hold identical weights after training."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

SCRIPT = """
import sys
sys.path.insert(0, {tests!r})
import torch
from safetensors.torch import save_file
from standin import Standin, factory
from tracegen.train.config import DataConfig, OptimConfig, TrainConfig, ValConfig
from tracegen.train.datasets import MixtureSampler
from tracegen.train.distributed import init_from_env, shutdown
from tracegen.train.trainer import Trainer

torch.set_num_threads(1)
ctx = init_from_env("cpu")
data = DataConfig(paths=({data!r},), image_size=32, val_fraction=0.25)
val = ValConfig(every=0, batch_size=4, steps=2)
cfg = TrainConfig(model="standin", data=data, optim=OptimConfig(lr=1e-2), val=val, steps=3, batch_size=2,
                  ema_decay=0.0, save_every=0, progress=False, device="cpu")
trainer = Trainer(cfg, {run!r}, ctx=ctx, model_factory=factory, model_loader=Standin.from_pretrained)
sampler = MixtureSampler(len(trainer.bundle.train), seed=0, rank=ctx.rank, world_size=ctx.world_size)
first = next(iter(trainer._loader(trainer.bundle.train, sampler, 2, True)))["sample_id"]
trainer.run()
state = {{k: v.contiguous() for k, v in trainer.model.state_dict().items()}}
path = {run!r} + f"/rank{{ctx.rank}}.safetensors"
save_file(state, path, metadata={{"first": ",".join(first)}})
shutdown()
"""


@pytest.fixture(scope="module")
def ddp_run(small_dataset: Path, tmp_path_factory) -> Path:
    """A 3-step run of 2 CPU processes under torchrun (gloo); each rank saves its final weights."""
    tmp = tmp_path_factory.mktemp("ddp")
    run = tmp / "run"
    run.mkdir()
    script = tmp / "ddp.py"
    script.write_text(SCRIPT.format(tests=str(Path(__file__).parent), data=str(small_dataset), run=str(run)))
    proc = _torchrun(script, timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return run


def test_two_cpu_replicas_stay_equal(ddp_run: Path):
    run = ddp_run
    from safetensors import safe_open

    a, b = load_file(str(run / "rank0.safetensors")), load_file(str(run / "rank1.safetensors"))
    for key in a:
        assert torch.equal(a[key], b[key]), key
    with (
        safe_open(str(run / "rank0.safetensors"), "pt") as f0,
        safe_open(str(run / "rank1.safetensors"), "pt") as f1,
    ):
        assert f0.metadata()["first"] != f1.metadata()["first"]  # the ranks trained on different samples
    sys.path.insert(0, str(Path(__file__).parent))
    from standin import Standin

    torch.manual_seed(0)
    init = Standin().state_dict()
    assert not torch.equal(a["head.weight"], init["head.weight"])
    assert (run / "final" / "model.safetensors").is_file()  # rank 0 wrote the checkpoint


FAILURES = """
import json, os, sys
sys.path.insert(0, {tests!r})
import torch
from torch import nn
from standin import Standin
from tracegen.errors import TracegenError
from tracegen.train.config import DataConfig, OptimConfig, TrainConfig, ValConfig
from tracegen.train.distributed import init_from_env, shutdown
from tracegen.train.trainer import Trainer

torch.set_num_threads(1)
ctx = init_from_env("cpu")


class Spare(Standin):
    def __init__(self):
        super().__init__()
        self.spare = nn.Linear(2, 2)  # trainable, never used by the loss


class Diverges(Standin):
    calls = 0

    def loss(self, batch, frozen=None, generator=None):
        out = super().loss(batch, frozen, generator)
        Diverges.calls += 1
        if ctx.rank == 1 and Diverges.calls >= 3:  # rank 1 alone, after the check and one good step
            out["loss"] = out["loss"] * float("nan")
        return out


data = DataConfig(paths=({data!r},), image_size=32, val_fraction=0.0)
cfg = TrainConfig(model="standin", data=data, optim=OptimConfig(lr=1e-2), val=ValConfig(every=0), steps=4,
                  batch_size=2, ema_decay=0.0, save_every=0, progress=False, device="cpu")
errors = {{}}
for name, model in (("unused", Spare), ("diverged", Diverges)):
    try:
        Trainer(cfg, {run!r} + "/" + name, ctx=ctx, model_factory=lambda c, i: model()).run()
        errors[name] = None
    except TracegenError as err:
        errors[name] = str(err)
with open({run!r} + f"/errors{{ctx.rank}}.json", "w") as f:
    json.dump(errors, f)
shutdown()
"""


def _torchrun(script: Path, timeout: float) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--standalone",
        "--nproc_per_node",
        "2",
        str(script),
    ]
    return subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)


def test_an_unused_parameter_and_a_one_rank_nan_stop_every_rank_with_one_error(small_dataset, tmp_path):
    """find_unused_parameters=False is checked once (one error naming the parameter, on every rank), and
    a loss that is NaN on rank 1 only stops both ranks at the same step instead of hanging rank 0."""
    run = tmp_path / "run"
    run.mkdir()
    script = tmp_path / "failures.py"
    script.write_text(
        FAILURES.format(tests=str(Path(__file__).parent), data=str(small_dataset), run=str(run))
    )
    proc = _torchrun(script, timeout=180)  # a hang would end here, as a timeout
    assert proc.returncode == 0, proc.stderr[-3000:]
    for rank in (0, 1):
        errors = json.loads((run / f"errors{rank}.json").read_text())
        assert errors["unused"] and errors["diverged"], (errors, proc.stderr[-3000:])
        assert errors["unused"].startswith(
            "find_unused_parameters=false: 2 trained parameter(s) take no part"
        )
        assert "spare.weight, spare.bias" in errors["unused"] and "\n" not in errors["unused"]
        assert (
            "step 1: the loss is" in errors["diverged"]
            and "not finite on at least one rank" in errors["diverged"]
        )


def test_a_two_process_checkpoint_resumes_on_one_process(ddp_run: Path, small_dataset: Path, tmp_path: Path):
    """Rank 0 alone writes checkpoints; one written by 2 processes resumes (and loads) on 1."""
    run = tmp_path / "run"
    shutil.copytree(ddp_run, run)
    sys.path.insert(0, str(Path(__file__).parent))
    from standin import Standin, factory

    from tracegen.train.config import DataConfig, OptimConfig, TrainConfig, ValConfig
    from tracegen.train.trainer import train

    saved = sorted((run / "checkpoints").iterdir())
    assert [p.name for p in saved] == ["step-000003"]  # one copy, from rank 0
    data = DataConfig(paths=(str(small_dataset),), image_size=32, val_fraction=0.25)
    cfg = TrainConfig(
        model="standin",
        data=data,
        optim=OptimConfig(lr=1e-2),
        val=ValConfig(every=0, steps=2),
        steps=5,
        batch_size=2,
        ema_decay=0.0,
        save_every=0,
        progress=False,
        device="cpu",
    )
    result = train(cfg, run, resume=True, model_factory=factory, model_loader=Standin.from_pretrained)
    assert result.step == 5
    state = json.loads((run / "checkpoints" / "step-000005" / "trainer_state.json").read_text())
    assert state["state"]["world_size"] == 1
    Standin.from_pretrained(run / "final")  # the final weights load in any process
