"""The trace decoder: diffusers' ``CogVideoXTransformer3DModel`` over the trace "video".

The L per-step increments of the G x G grid, (B, N = G², L, 3), are laid out as a video of
L / s frames with 3 s channels (s = ``steps_per_frame`` consecutive steps packed into channels; the
paper uses s = 2 -> 6 channels x 16 frames) on a G x G "image", cut into p x p spatial patches.
Condition tokens are joined by CogVideoX's joint attention (prepended to the trace tokens, separate
AdaLN modulation per stream, shared QKV/FFN), the time enters through AdaLN.

What the wrapper adds around the diffusers model, and why:
- packing/unpacking between the trace layout and diffusers' (B, F, C, H, W) video layout;
- a continuous time t in [0, 1] scaled by ``timestep_scale`` (diffusers embeds a timestep number);
- a key-padding mask for the instruction's padding tokens, passed as ``attention_mask`` through
  ``attention_kwargs`` (the CogVideoX attention processor applies it; the transformer itself has no
  mask argument);
- larger temporal patches are expressed by packing more steps into channels with ``patch_size_t = 1``:
  diffusers' fixed 3D sin-cos table counts frames *before* temporal patching, so ``patch_size_t > 1``
  only works with RoPE, which the paper does not use. A Linear over s steps x p x p points is the same
  patch embedding either way;
- ``sample_frames``/``sample_height``/``sample_width`` are set to the trace video's size so diffusers
  uses its cached position table instead of recomputing it every call;
- an optional per-point condition (``local_condition_dim`` channels per grid point) is concatenated to
  the input channels of every frame, as image-conditioned diffusion models concatenate their condition
  (inpainting, super-resolution): each trace token then sees the image under its own query points.
"""

from __future__ import annotations

import torch
from torch import nn

from tracegen.model.config import DecoderConfig
from tracegen.trace import TraceSpec


def pack(steps: torch.Tensor, grid_size: int, steps_per_frame: int) -> torch.Tensor:
    """Increments (B, G², L, 3) -> video (B, L / s, 3 s, G, G); channel index = 3 * (step in frame) + axis."""
    b, _, length, c = steps.shape
    frames = length // steps_per_frame
    x = steps.reshape(b, grid_size, grid_size, frames, steps_per_frame, c)
    return x.permute(0, 3, 4, 5, 1, 2).reshape(b, frames, steps_per_frame * c, grid_size, grid_size)


def unpack(video: torch.Tensor, steps_per_frame: int) -> torch.Tensor:
    """Inverse of :func:`pack`: (B, F, 3 s, G, G) -> (B, G², F s, 3)."""
    b, frames, ch, g, _ = video.shape
    c = ch // steps_per_frame
    x = video.reshape(b, frames, steps_per_frame, c, g, g)
    return x.permute(0, 4, 5, 1, 2, 3).reshape(b, g * g, frames * steps_per_frame, c)


class TraceDecoder(nn.Module):
    """Velocity network v(x_t, t, condition) on packed trace videos."""

    def __init__(self, cfg: DecoderConfig, spec: TraceSpec, cond_width: int, num_cond_tokens: int) -> None:
        super().__init__()
        from diffusers import CogVideoXTransformer3DModel

        self.cfg = cfg
        self.spec = spec
        self.steps_per_frame = cfg.frame_steps(spec.horizon)
        self.num_frames = spec.horizon // self.steps_per_frame
        self.channels = 3 * self.steps_per_frame
        self.local_channels = cfg.local_condition_dim
        self.num_cond_tokens = num_cond_tokens
        self.transformer = CogVideoXTransformer3DModel(
            num_attention_heads=cfg.num_heads,
            attention_head_dim=cfg.head_dim,
            in_channels=self.channels + self.local_channels,
            out_channels=self.channels,
            time_embed_dim=cfg.time_embed_dim,
            text_embed_dim=cond_width,
            num_layers=cfg.num_layers,
            dropout=cfg.dropout,
            sample_width=spec.grid_size,
            sample_height=spec.grid_size,
            sample_frames=self.num_frames,
            patch_size=cfg.patch_size,
            patch_size_t=1,
            temporal_compression_ratio=1,
            max_text_seq_length=num_cond_tokens,
            spatial_interpolation_scale=cfg.spatial_interpolation_scale,
            use_rotary_positional_embeddings=False,
        )

    @property
    def num_trace_tokens(self) -> int:
        return self.num_frames * (self.spec.grid_size // self.cfg.patch_size) ** 2

    def forward(
        self,
        x: torch.Tensor,
        t: torch.Tensor,
        cond: torch.Tensor,
        cond_mask: torch.Tensor | None = None,
        local: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """x (B, F, C, G, G) at time t (B,) in [0, 1]; cond (B, S, width); cond_mask (B, S) bool;
        local (B, G², local_condition_dim) when configured -> v (B, F, C, G, G)."""
        b = x.shape[0]
        if self.local_channels:
            if local is None:
                raise ValueError("TraceDecoder: local_condition_dim > 0 needs the local condition")
            g = self.spec.grid_size
            planes = local.to(x.dtype).transpose(1, 2).reshape(b, 1, self.local_channels, g, g)
            x = torch.cat([x, planes.expand(b, x.shape[1], -1, -1, -1)], dim=2)
        attention_kwargs = None
        if cond_mask is not None and self.cfg.mask_text_padding and not bool(cond_mask.all()):
            keys = torch.cat([cond_mask, cond_mask.new_ones(b, self.num_trace_tokens)], dim=1)
            attention_kwargs = {"attention_mask": keys[:, None, :]}
        out = self.transformer(
            hidden_states=x,
            encoder_hidden_states=cond,
            timestep=t * self.cfg.timestep_scale,
            attention_kwargs=attention_kwargs,
            return_dict=False,
        )[0]
        return out
