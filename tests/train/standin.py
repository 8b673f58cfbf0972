"""A small stand-in for ``tracegen.model.TraceGen`` implementing the same contract, so trainer tests are fast
and do not depend on the real encoders. The 'frozen encoder' is a fixed text embedding (bag of characters
-> frozen Linear); the image is encoded by a trainable conv; the 'decoder' is a few Linear blocks."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import torch
from torch import nn

from tracegen.config import from_dict, to_dict
from tracegen.trace import TraceSpec, denormalize_increments, from_increments, normalize_increments

SPEC = TraceSpec(grid_size=8, horizon=8)


@dataclass(frozen=True)
class StandinConfig:
    trace: TraceSpec = field(default_factory=lambda: SPEC)
    width: int = 32
    blocks: int = 3
    frozen_sees_image: bool = False


class Standin(nn.Module):
    def __init__(self, config: StandinConfig | None = None) -> None:
        super().__init__()
        self.config = config or StandinConfig()
        c, w = self.config, self.config.width
        n, steps = c.trace.num_points, c.trace.horizon
        self.text_encoder = nn.Linear(64, 16)  # "pretrained": fixed weights, like an encoder loaded by id
        fixed = torch.Generator().manual_seed(1234)
        with torch.no_grad():
            self.text_encoder.weight.copy_(torch.randn(16, 64, generator=fixed) * 0.1)
            self.text_encoder.bias.zero_()
        self.text_encoder.requires_grad_(False)
        self.image_encoder = nn.Sequential(nn.Conv2d(4, 8, 4, 4), nn.AdaptiveAvgPool2d(2), nn.Flatten())
        self.fusion = nn.Linear(32 + 16 + 1, w)
        self.blocks = nn.ModuleList([nn.Linear(w + n * steps * 3, w) for _ in range(c.blocks)])
        self.head = nn.Linear(w, n * steps * 3)
        self.gain = nn.Parameter(torch.zeros(2))  # v = a x_t / t + b x_t: exact for points that do not move

    def trainable_parameters(self) -> list[nn.Parameter]:
        return [p for p in self.parameters() if p.requires_grad]

    def _text(self, instructions: list[str]) -> torch.Tensor:
        bag = torch.zeros(len(instructions), 64)
        for i, text in enumerate(instructions):
            for ch in text:
                bag[i, ord(ch) % 64] += 1.0
        return bag.to(self.head.weight.device)

    @torch.no_grad()
    def encode_frozen(self, batch) -> dict[str, torch.Tensor]:
        feats = self.text_encoder(self._text(list(batch["instruction"])))
        if self.config.frozen_sees_image:
            feats = feats + batch["image"].mean(dim=(1, 2, 3))[:, None]
        return {"text": feats.float()}

    def _cond(self, batch, frozen) -> torch.Tensor:
        frozen = frozen if frozen is not None else self.encode_frozen(batch)
        x = torch.cat([batch["image"], batch["depth"]], dim=1)
        return torch.cat(
            [self.image_encoder(x), frozen["text"].to(x.dtype), batch["has_depth"].float()[:, None]], 1
        )

    def _velocity(self, cond: torch.Tensor, xt: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        h = torch.tanh(self.fusion(cond)) * (1 + t[:, None])
        flat = xt.reshape(xt.shape[0], -1)
        for block in self.blocks:
            h = h + torch.tanh(block(torch.cat([h, flat], 1)))
        tt = t.reshape(-1, 1, 1, 1)
        return self.head(h).reshape(xt.shape) + self.gain[0] * xt / (tt + 0.05) + self.gain[1] * xt

    def _targets(self, batch):
        spec = self.config.trace
        inc = batch["uvz"][:, :, 1:] - batch["uvz"][:, :, :-1]
        x0 = normalize_increments(inc, spec.increment_scale, spec.increment_clip)
        step = batch["valid"][:, 1:] & batch["valid"][:, :-1]
        mask = step[:, None, :, None].expand_as(x0).clone()
        mask[..., 2] &= batch["has_depth"][:, None, None]
        return x0, mask

    def loss(self, batch, frozen=None, generator=None) -> dict[str, torch.Tensor]:
        x0, mask = self._targets(batch)
        b = x0.shape[0]
        t = torch.rand(b, device=x0.device, generator=generator)
        noise = torch.randn(x0.shape, device=x0.device, generator=generator)
        xt = (1 - t)[:, None, None, None] * x0 + t[:, None, None, None] * noise
        pred = self._velocity(self._cond(batch, frozen), xt, t).float()
        err = torch.where(mask, (pred - (noise - x0)) ** 2, torch.zeros(()))
        return {"loss": err.sum() / mask.sum().clamp_min(1)}

    def forward(self, batch, frozen=None):
        return self.loss(batch, frozen)

    @torch.no_grad()
    def sample(
        self, batch, num_samples=1, steps=10, solver="euler", guidance_scale=1.0, seed=None, frozen=None
    ):
        spec = self.config.trace
        b = batch["image"].shape[0]
        cond = self._cond(batch, frozen).repeat_interleave(num_samples, 0)
        gen = torch.Generator().manual_seed(int(seed)) if seed is not None else None
        x = torch.randn((b * num_samples, spec.num_points, spec.horizon, 3), generator=gen)
        for i in range(steps):
            t = torch.full((x.shape[0],), 1.0 - i / steps)
            x = x - self._velocity(cond, x, t).float() / steps
        inc = denormalize_increments(x, spec.increment_scale)
        start = batch["uvz"][:, :, 0].repeat_interleave(num_samples, 0).float()
        return from_increments(start, inc).reshape(b, num_samples, spec.num_points, spec.num_steps, 3)

    def save_pretrained(self, directory) -> Path:
        from safetensors.torch import save_file

        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        state = {
            k: v.detach().clone().contiguous()
            for k, v in self.state_dict().items()
            if not k.startswith("text_encoder.")
        }
        save_file(state, str(directory / "model.safetensors"))
        (directory / "config.json").write_text(json.dumps(to_dict(self.config)))
        return directory

    @classmethod
    def from_pretrained(cls, directory) -> Standin:
        from safetensors.torch import load_file

        directory = Path(directory)
        model = cls(from_dict(StandinConfig, json.loads((directory / "config.json").read_text())))
        missing, unexpected = model.load_state_dict(
            load_file(str(directory / "model.safetensors")), strict=False
        )
        assert not unexpected and all(k.startswith("text_encoder.") for k in missing)
        return model


def factory(config, init_from):
    """A model factory for ``tracegen.train.trainer.train``."""
    if init_from and init_from != "scratch":
        return Standin.from_pretrained(init_from)
    return Standin()
