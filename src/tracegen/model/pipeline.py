"""Inference pipeline, diffusers style: the :class:`~tracegen.model.TraceGen` module holds the networks and
the loss; :class:`TraceGenPipeline` runs a prediction with a swappable sampler object:

    preprocess -> encode once -> sampler (NFE decoder calls) -> de-normalise -> :class:`~tracegen.trace.Trace`

What runs once per prediction, not once per decoder call: the encoders, the fusion, the local condition,
the classifier-free-guidance batch layout, the start points, and (``text_cache``) the instruction's text
tokens across predictions with the same instruction (a robot re-planning on one task). Device and weight
dtype are set once with :meth:`TraceGenPipeline.to`; ``dtype=torch.bfloat16`` runs a bf16 copy of the decoder
(no per-call autocast weight casts; measured in ``docs/performance.md``); everything else keeps the model's
own precision.

    pipe = TraceGenPipeline.from_pretrained("run/best", sampler="euler").to("cpu", torch.bfloat16)
    traces = pipe.predict(rgb, depth, "put the cup on the plate", steps=1)

``predict(..., track_only=True)`` (a model with ``fusion.ee_track``) runs only what the end-effector's own
track needs (:meth:`~tracegen.model.TraceGen.locate_end_effector`: the text head, the goal net, the table
plane and the head; no visual streams, fusion or decoder) and returns one trace that carries that track and
no sampled grid (:func:`track_only_trace`): what the controller follows, at robot rate.
"""

from __future__ import annotations

import contextlib
import copy
from collections import OrderedDict
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from tracegen.errors import ConfigError, InputError
from tracegen.model import flow
from tracegen.model.batch import check_observation
from tracegen.model.decoder import pack, unpack
from tracegen.model.normalization import to_absolute
from tracegen.model.samplers import Sampler, get_sampler
from tracegen.model.tracegen import Conditions
from tracegen.trace import Trace, TraceMeta, denormalize_increments

TEXT_CACHE_SIZE = 64
"""Instructions whose frozen text-encoder tokens a pipeline keeps (least recently used dropped first)."""
NOT_SAMPLED = "not sampled"
"""``meta.extra["trace"]`` of a track-only prediction (:func:`track_only_trace`): no grid was predicted."""


def observation_batch(
    rgb: np.ndarray, depth: np.ndarray | None, instruction: str, K: np.ndarray | None = None
) -> dict[str, Any]:
    """One RGB(-D) observation -> a batch of one (the model's batch dict; see ``docs/model.md``).

    rgb: (H, W, 3) uint8 or float in [0, 1]; depth: (H, W) metres, 0 or NaN = missing, or None (2D);
    K: (3, 3) intrinsics in pixels of this image, or None (then ``has_K`` is False).
    """
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[-1] != 3:
        raise InputError(f"rgb: expected shape (H, W, 3), got {rgb.shape}")
    h, w = rgb.shape[:2]
    image = torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1)[None]
    image = image.float() / 255.0 if rgb.dtype == np.uint8 else image.float()
    if depth is None:
        depth_t = torch.zeros(1, 1, h, w)
        has_depth = False
    else:
        d = np.asarray(depth, dtype=np.float32)
        if d.shape != (h, w):
            raise InputError(f"depth: expected shape {(h, w)} to match rgb, got {d.shape}")
        if np.isinf(d).any() or (np.nan_to_num(d) < 0).any():
            raise InputError("depth: inf or negative values (metres expected; 0 or NaN = missing)")
        d = np.nan_to_num(d, nan=0.0)
        if not (d > 0).any():
            raise InputError("depth: no valid pixel; pass depth=None for a 2D prediction")
        depth_t = torch.from_numpy(d)[None, None]
        has_depth = True
    if not isinstance(instruction, str):
        raise InputError(f"instruction: expected a string, got {type(instruction).__name__}")
    return {
        "image": image,
        "depth": depth_t,
        "has_depth": torch.tensor([has_depth]),
        "instruction": [instruction],
        **intrinsics_entries([K], (w, h)),
    }


def intrinsics_entries(Ks: Sequence[np.ndarray | None], image_wh: tuple[int, int]) -> dict[str, Any]:
    """The batch's ``K`` (B, 3, 3), ``has_K`` (B,) and ``image_wh`` (B, 2) entries for images of one size
    (pixels); an identity where an image has no intrinsics."""
    eye = np.eye(3)
    mats = [eye if k is None else np.asarray(k, dtype=np.float64).reshape(3, 3) for k in Ks]
    return {
        "K": torch.from_numpy(np.stack(mats)),
        "has_K": torch.tensor([k is not None for k in Ks]),
        "image_wh": torch.tensor([list(image_wh)] * len(Ks), dtype=torch.float64),
    }


class TraceGenPipeline:
    """A :class:`~tracegen.model.TraceGen` + a :class:`~tracegen.model.samplers.Sampler` -> traces.

    ``sampler``: a name of :data:`~tracegen.model.samplers.SAMPLERS`, an instance, or None (the checkpoint's
    ``flow.solver``). ``text_cache``: keep frozen text tokens per instruction (see :data:`TEXT_CACHE_SIZE`).
    """

    def __init__(self, model: Any, sampler: str | Sampler | None = None, text_cache: bool = True) -> None:
        self.model = model
        self.sampler = sampler
        self.text_cache = text_cache
        self._text: OrderedDict[str, tuple[torch.Tensor, torch.Tensor]] = OrderedDict()
        self.decoder_dtype: torch.dtype | None = None
        self._low_decoder: torch.nn.Module | None = None

    @classmethod
    def from_pretrained(
        cls,
        directory: str | Path,
        sampler: str | Sampler | None = None,
        device: str | torch.device = "cpu",
        dtype: torch.dtype | None = None,
        **kwargs: Any,
    ) -> TraceGenPipeline:
        """:meth:`TraceGen.from_pretrained` (``kwargs`` go there) + :meth:`to`."""
        from tracegen.model.tracegen import TraceGen

        model = TraceGen.from_pretrained(directory, **kwargs).eval()
        return cls(model, sampler).to(device, dtype)

    @property
    def device(self) -> torch.device:
        return self.model.device

    def to(
        self, device: str | torch.device | None = None, dtype: torch.dtype | None = None
    ) -> TraceGenPipeline:
        """Move the model to ``device``; ``dtype`` (float32 or bfloat16) is the decoder's weight dtype.

        bfloat16 runs a bf16 copy of the decoder made now (the model itself keeps its float32 weights, so
        ``model.sample`` and training are unaffected; call ``to(dtype=torch.bfloat16)`` again after changing
        the weights); float32 drops the copy.
        """
        if dtype is not None and dtype not in (torch.float32, torch.bfloat16):
            raise InputError(f"dtype: expected torch.float32 or torch.bfloat16, got {dtype}")
        if device is not None:
            self.model.to(device)
            self._text.clear()
            if self._low_decoder is not None:
                self._low_decoder.to(device)
        if dtype == torch.bfloat16:
            self._low_decoder = copy.deepcopy(self.model.decoder).to(dtype).eval()
            self.decoder_dtype = dtype
        elif dtype == torch.float32:
            self._low_decoder, self.decoder_dtype = None, None
        return self

    @property
    def decoder(self) -> torch.nn.Module:
        """The decoder the sampler calls (the model's, or its bf16 copy)."""
        return self._low_decoder if self._low_decoder is not None else self.model.decoder

    def get_sampler(self, solver: str | Sampler | None = None) -> Sampler:
        """The sampler a call uses: ``solver``, else the pipeline's, else the checkpoint's default."""
        f = self.model.config.flow
        chosen = solver if solver is not None else self.sampler if self.sampler is not None else f.solver
        return get_sampler(chosen, euler_last_step=f.prediction == "sample")

    # ------------------------------------------------------------------ stages

    def _frozen_text(self, batch: Mapping[str, Any], frozen: Mapping[str, torch.Tensor] | None):
        """``frozen`` plus cached text tokens for the batch's instructions (frozen text encoders only)."""
        model = self.model
        if not self.text_cache or not model.text.cacheable or (frozen is not None and "text" in frozen):
            return frozen
        tokens, masks = [], []
        for instruction in batch["instruction"]:
            hit = self._text.get(instruction)
            if hit is None:
                with torch.no_grad(), model._autocast():
                    tok, mask = model.text.backbone_tokens([instruction], model.device)
                hit = (tok.float(), mask)
                self._text[instruction] = hit
                while len(self._text) > TEXT_CACHE_SIZE:
                    self._text.popitem(last=False)
            self._text.move_to_end(instruction)
            tokens.append(hit[0])
            masks.append(hit[1])
        return {**(frozen or {}), "text": torch.cat(tokens), "text_mask": torch.cat(masks)}

    def encode(
        self,
        batch: Mapping[str, Any],
        num_samples: int = 1,
        guided: bool = False,
        frozen: Mapping[str, torch.Tensor] | None = None,
    ) -> Conditions:
        """Encoders + fusion once: (cond (B K [x2], S, width), mask, local or None, the lead prior packed
        as the decoder's output (B K [x2], F, C, G, G) or None), repeated for the K samples of each
        observation, then (``guided``) the null-condition branch appended (its prior zero)."""
        model = self.model
        cond, cmask, local, prior, gain = model.conditions(batch, self._frozen_text(batch, frozen))
        k = num_samples
        cond, cmask = cond.repeat_interleave(k, 0), cmask.repeat_interleave(k, 0)
        if local is not None:
            local = local.repeat_interleave(k, 0)
        offset = None
        if prior is not None:  # added to the decoder's clean-trace output, in its packed layout
            g, s = model.config.trace.grid_size, model.decoder.steps_per_frame
            offset = pack(prior.float(), g, s).repeat_interleave(k, 0)
        scale = None
        if gain is not None:  # multiplies that output (after the prior), in the same layout
            g, s = model.config.trace.grid_size, model.decoder.steps_per_frame
            horizon = model.config.trace.horizon
            full = gain.float()[:, :, None, None].expand(-1, -1, horizon, 3)
            scale = pack(full, g, s).repeat_interleave(k, 0)
        if guided:
            cond = torch.cat([cond, model.null_condition[None].expand_as(cond).float()])
            cmask = torch.cat([cmask, torch.ones_like(cmask)])
            if local is not None:
                local = torch.cat([local, torch.zeros_like(local)])
            if offset is not None:
                offset = torch.cat([offset, torch.zeros_like(offset)])
            if scale is not None:
                scale = torch.cat([scale, torch.ones_like(scale)])
        if self.decoder_dtype is not None:
            cond = cond.to(self.decoder_dtype)
            local = None if local is None else local.to(self.decoder_dtype)
        return Conditions(cond, cmask, local, offset, scale)

    def initial_noise(self, b: int, k: int, seed: int | Sequence[int] | None) -> torch.Tensor:
        """x1 (B K, F, C, G, G): one int seeds the whole batch; B ints seed each observation's K rows."""
        model, device = self.model, self.model.device
        g = model.config.trace.grid_size
        shape = (b * k, model.decoder.num_frames, model.decoder.channels, g, g)
        if seed is None:
            return torch.randn(shape, device=device)
        if isinstance(seed, int | np.integer):
            gen = torch.Generator(device=device).manual_seed(int(seed))
            return torch.randn(shape, device=device, generator=gen)
        if len(seed) != b:
            raise InputError(f"seed: expected one seed per observation ({b}), got {len(seed)}")
        gens = [torch.Generator(device=device).manual_seed(int(s)) for s in seed]
        return torch.cat([torch.randn((k, *shape[1:]), device=device, generator=g_) for g_ in gens])

    def velocity_fn(
        self,
        cond: torch.Tensor,
        cmask: torch.Tensor,
        local: torch.Tensor | None,
        scale: float,
        offset: torch.Tensor | None = None,
        gain: torch.Tensor | None = None,
    ):
        """v(x, t) for the sampler: one decoder call per evaluation (both CFG branches batched);
        ``offset`` (the lead prior, packed) is added to the network's clean-trace output, which ``gain``
        (the motion gate, packed) then multiplies."""
        model = self.model
        f = model.config.flow
        guided = scale != 1.0
        dtype, decoder = self.decoder_dtype, self.decoder
        # bf16 weights run without autocast; otherwise the model's own autocast setting applies
        precision = contextlib.nullcontext if dtype is not None else model._autocast

        def network(x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
            if guided:  # conditional and null branches in one decoder call
                x, t = torch.cat([x, x]), torch.cat([t, t])
            xin = x if dtype is None else x.to(dtype)
            out = decoder(xin, t, cond, cmask, local).float()
            if offset is not None:
                out = out + offset
            if gain is not None:
                out = out * gain
            if f.prediction == "sample":
                out = flow.velocity_from_sample(x, out, t, f.min_sample_time)
            return out

        def velocity(x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
            with precision():
                v = network(x, t)
            if not guided:
                return v
            v_cond, v_null = v.chunk(2)
            return v_null + scale * (v_cond - v_null)

        return velocity

    def decode(self, x0: torch.Tensor, batch: Mapping[str, Any], k: int) -> torch.Tensor:
        """Sampled video x0 (B K, F, C, G, G) -> absolute traces (B, K, N, L+1, 3) (z = 0 without depth)."""
        model = self.model
        spec = model.config.trace
        b = x0.shape[0] // k
        inc = denormalize_increments(unpack(x0, model.decoder.steps_per_frame), spec.increment_scale)
        has_depth = batch["has_depth"].to(model.device).repeat_interleave(k)
        inc[..., 2] = torch.where(has_depth[:, None, None], inc[..., 2], torch.zeros_like(inc[..., 2]))
        start = model.start_points(batch).repeat_interleave(k, 0)
        uvz = to_absolute(start, inc, model.config.flow.target)
        return uvz.reshape(b, k, spec.num_points, spec.num_steps, 3)

    # ------------------------------------------------------------------ entry points

    @torch.no_grad()
    def sample(
        self,
        batch: Mapping[str, Any],
        num_samples: int = 1,
        steps: int | None = None,
        solver: str | Sampler | None = None,
        guidance_scale: float | None = None,
        seed: int | Sequence[int] | None = None,
        frozen: Mapping[str, torch.Tensor] | None = None,
    ) -> torch.Tensor:
        """Absolute traces (B, num_samples, N, L+1, 3); the contract of :meth:`TraceGen.sample`."""
        f = self.model.config.flow
        steps = f.steps if steps is None else int(steps)
        scale = f.guidance_scale if guidance_scale is None else float(guidance_scale)
        if num_samples < 1:
            raise InputError(f"num_samples: expected >= 1, got {num_samples}")
        if steps < 1:
            raise InputError(f"steps: expected >= 1, got {steps}")
        sampler = self.get_sampler(solver)
        b = check_observation(batch)
        cond, cmask, local, offset, gain = self.encode(batch, num_samples, scale != 1.0, frozen)
        x1 = self.initial_noise(b, num_samples, seed)
        x0 = sampler(self.velocity_fn(cond, cmask, local, scale, offset, gain), x1, steps, f.time_shift)
        return self.decode(x0, batch, num_samples)

    @torch.no_grad()
    def predict(
        self,
        rgb: np.ndarray,
        depth: np.ndarray | None,
        instruction: str,
        K: np.ndarray | None = None,
        num_samples: int = 1,
        steps: int | None = None,
        sampler: str | None = None,
        guidance: float | None = None,
        seed: int | None = None,
        track_only: bool = False,
    ) -> list[Trace]:
        """One observation -> ``num_samples`` :class:`Trace` objects (the contract of
        :meth:`TraceGen.predict`).

        ``track_only``: only the end-effector's own track (a model with ``fusion.ee_track``, else
        :class:`ConfigError`), as one :func:`track_only_trace`; the decoder is not run, so ``steps``,
        ``sampler``, ``guidance`` and ``seed`` do not apply and ``num_samples`` must be 1 (the head is
        deterministic)."""
        model = self.model
        if track_only:
            if getattr(model, "ee_head", None) is None:
                raise ConfigError(
                    "track_only: the model has no end-effector head (fusion.ee_track); predict the full trace"
                )
            if num_samples != 1:
                raise InputError(
                    f"track_only: one deterministic track; num_samples must be 1, got {num_samples}"
                )
            batch = observation_batch(rgb, depth, instruction, K)
            tracks = end_effector_tracks(model, batch, self._frozen_text(batch, None))
            assert tracks is not None  # the head exists (checked above)
            return [track_only_trace(model, batch, tracks[0], instruction, K)]
        batch = observation_batch(rgb, depth, instruction, K)
        has_depth = bool(batch["has_depth"][0])
        h, w = batch["image"].shape[-2:]
        f = model.config.flow
        steps = f.steps if steps is None else steps
        sampler_name = self.get_sampler(sampler).name
        guidance = f.guidance_scale if guidance is None else guidance
        uvz = self.sample(batch, num_samples, steps, sampler_name, guidance, seed)[0].cpu().numpy()
        if has_depth:
            uvz[..., 2] = np.maximum(uvz[..., 2], model.config.min_predicted_depth)
        tracks = end_effector_tracks(model, batch, self._frozen_text(batch, None))
        ee_uvz = None if tracks is None else tracks[0]
        spec = model.config.trace
        traces = []
        for i in range(num_samples):
            meta = prediction_meta(
                (int(w), int(h)),
                K,
                {
                    "instruction": instruction,
                    "sampler": sampler_name,
                    "steps": int(steps),
                    "guidance": float(guidance),
                    "seed": seed,
                    "sample_index": i,
                    **({} if ee_uvz is None else {"ee_uvz": ee_uvz.tolist()}),
                },
            )
            traces.append(
                Trace(
                    uvz[i],
                    np.ones(spec.num_steps, bool),
                    np.ones((spec.num_points, spec.num_steps), bool),
                    has_depth,
                    meta,
                )
            )
        return traces

    __call__ = predict


def end_effector_tracks(
    model: Any, batch: Mapping[str, Any], frozen: Mapping[str, torch.Tensor] | None = None
) -> np.ndarray | None:
    """The end-effector tracks a model with ``fusion.ee_track`` predicts for a batch of observations:
    (B, L+1, 3) u/W, v/H, z (z at least ``min_predicted_depth``; 0 without depth), or None without the head.
    What predicted traces carry as ``meta.extra["ee_uvz"]``.

    Runs :meth:`~tracegen.model.TraceGen.locate_end_effector` (the same track as :meth:`locate` gives, without
    the visual streams, fusion or decoder); ``frozen``: cached frozen text tokens, as for :meth:`sample`."""
    if getattr(model, "ee_head", None) is None:
        return None
    with torch.no_grad():
        tracks = model.locate_end_effector(batch, frozen).ee_track.float().cpu().numpy()
    has_depth = np.asarray(batch["has_depth"], dtype=bool)
    tracks[..., 2] = np.where(
        has_depth[:, None], np.maximum(tracks[..., 2], model.config.min_predicted_depth), 0.0
    )
    return tracks


def prediction_meta(image_size: tuple[int, int], K: np.ndarray | None, extra: dict[str, Any]) -> TraceMeta:
    """The metadata of a predicted trace: image size (W, H), intrinsics (3, 3) pixels or None, ``extra``."""
    return TraceMeta(
        image_size=image_size,
        K=None if K is None else np.asarray(K, dtype=np.float64),
        source="tracegen.predict",
        extra=extra,
    )


def track_only_trace(
    model: Any,
    batch: Mapping[str, Any],
    ee_uvz: np.ndarray,
    instruction: str,
    K: np.ndarray | None = None,
) -> Trace:
    """The trace of a track-only prediction of a batch of one: ``meta.extra["ee_uvz"]`` is the end-effector's
    track (L+1, 3) and ``meta.extra["trace"]`` is :data:`NOT_SAMPLED`. Its grid was not predicted, so it
    claims no motion: every point is held at its start point (step 0 exactly as a full prediction's: the query
    grid and the input depth there, at least ``min_predicted_depth``) and is ``visible`` at step 0 only.
    ``valid`` covers every step (the track's). A consumer of the grid (point selection, overlays, ADE) has
    nothing to read after step 0; the controller follows the track (``selection.use_ee_track``), and depth
    rescaling reads step 0, so the plan is the one of a full prediction with the same track."""
    spec = model.config.trace
    has_depth = bool(batch["has_depth"][0])
    h, w = batch["image"].shape[-2:]
    with torch.no_grad():
        start = model.start_points(batch)[0].float().cpu().numpy()  # (N, 3)
    if has_depth:
        start[:, 2] = np.maximum(start[:, 2], model.config.min_predicted_depth)
    uvz = np.repeat(start[:, None], spec.num_steps, axis=1)
    visible = np.zeros((spec.num_points, spec.num_steps), bool)
    visible[:, 0] = True
    meta = prediction_meta(
        (int(w), int(h)),
        K,
        {
            "instruction": instruction,
            "trace": NOT_SAMPLED,
            "sample_index": 0,
            "ee_uvz": np.asarray(ee_uvz, dtype=np.float64).tolist(),
        },
    )
    return Trace(uvz, np.ones(spec.num_steps, bool), visible, has_depth, meta)


__all__ = [
    "NOT_SAMPLED",
    "TEXT_CACHE_SIZE",
    "TraceGenPipeline",
    "end_effector_tracks",
    "intrinsics_entries",
    "observation_batch",
    "track_only_trace",
]
