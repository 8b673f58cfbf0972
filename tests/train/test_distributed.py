"""DDP under torchrun with 2 CPU processes (gloo): the replicas hold identical weights after training."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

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


def test_two_cpu_replicas_stay_equal(small_dataset: Path, tmp_path: Path):
    run = tmp_path / "run"
    run.mkdir()
    script = tmp_path / "ddp.py"
    script.write_text(SCRIPT.format(tests=str(Path(__file__).parent), data=str(small_dataset), run=str(run)))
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
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]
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
